"""Local remeshing when a node breaks (paper §3.3, Fig. 6–7; recipe in shared PAPER.md, step 8).

A break at node n with crack direction d cuts the star of n along one or two half-lines:
two (±d) when n is interior, one when n lies on the boundary — the outer edge, a crack side or a
crack tip — namely the one of ±d that lies deepest inside n's open fan (at a tip that is the
forward direction). Each half-line leaves its star triangle through the opposite edge (a, b); near
a vertex it goes through the vertex (no slivers), otherwise a new vertex m splits that triangle and
the neighbour across (a, b), so no quad is left. Finally every vertex on the cut is split into one
copy per fan of triangles that the cut separates, whatever its valence: that duplicates n, and also
the far end when the cut reached the boundary or another crack (a piece may separate).

The work is local: it touches the stars of the cut's vertices and appends new vertices and
triangles at the end, so existing vertex indices stay valid.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .mesh import Mesh
from .tolerances import TOL


@dataclass(frozen=True)
class Cut:
    """One crack edge made by a break, directed away from the broken node (vertex indices of the
    mesh after the break; `start` is the original broken node)."""

    start: int
    end: int
    end_split: bool  # the far end was duplicated too: the cut reached the boundary or a crack


@dataclass(frozen=True, eq=False)
class BreakResult:
    """The remeshed sheet, its new crack edges, and where every appended vertex came from:
    new vertex k (index n_old + k) = (1 − w[k]) · parent_a[k] + w[k] · parent_b[k]."""

    mesh: Mesh
    cuts: tuple[Cut, ...]
    parent_a: np.ndarray
    parent_b: np.ndarray
    weight: np.ndarray


def _cross(a: np.ndarray, b: np.ndarray) -> float:
    return float(a[0] * b[1] - a[1] * b[0])


class _Editor:
    """Mutable working copy of a mesh for the few local edits of one break."""

    def __init__(self, mesh: Mesh):
        self.rest = [mesh.rest]
        self.pos = [mesh.pos]
        self.tris = mesh.tris.copy()
        self.origin = [mesh.origin]
        self.n = mesh.n_nodes
        self.n0 = mesh.n_nodes
        self.parents: list[tuple[int, int, float]] = []
        self._rest_cache: np.ndarray | None = None

    # vertex data -------------------------------------------------------------------------------
    def _flat(self) -> None:
        if len(self.pos) > 1:
            self.rest = [np.concatenate(self.rest)]
            self.pos = [np.concatenate(self.pos)]
            self.origin = [np.concatenate(self.origin)]

    def P(self, v: int) -> np.ndarray:
        self._flat()
        return self.pos[0][v]

    def add_vertex(self, a: int, b: int, w: float, same_origin: bool) -> int:
        self._flat()
        rest = (1.0 - w) * self.rest[0][a] + w * self.rest[0][b]
        pos = (1.0 - w) * self.pos[0][a] + w * self.pos[0][b]
        if w == 0.0:  # exact copies keep bit-identical coordinates
            rest, pos = self.rest[0][a].copy(), self.pos[0][a].copy()
        v = self.n
        self.rest.append(rest[None])
        self.pos.append(pos[None])
        self.origin.append(np.array([self.origin[0][a] if same_origin else v], dtype=np.int64))
        self.parents.append((a, b, w))
        self.n += 1
        return v

    # topology ------------------------------------------------------------------------------------
    def star(self, v: int) -> np.ndarray:
        return np.flatnonzero((self.tris == v).any(axis=1))

    def rotated(self, t: int, v: int) -> tuple[int, int, int]:
        """Triangle t as (v, a, b), counter-clockwise."""
        tri = self.tris[t]
        k = int(np.flatnonzero(tri == v)[0])
        return int(tri[k]), int(tri[(k + 1) % 3]), int(tri[(k + 2) % 3])

    def triangle_with_half_edge(self, a: int, b: int) -> int | None:
        """The triangle holding directed edge a→b, or None (a→b is then on the boundary... or absent)."""
        t = self.tris
        hit = ((t[:, 0] == a) & (t[:, 1] == b)) | ((t[:, 1] == a) & (t[:, 2] == b)) | ((t[:, 2] == a) & (t[:, 0] == b))
        idx = np.flatnonzero(hit)
        return int(idx[0]) if len(idx) else None

    def is_boundary_edge(self, a: int, b: int) -> bool:
        return self.triangle_with_half_edge(a, b) is None or self.triangle_with_half_edge(b, a) is None

    def is_crack_edge(self, a: int, b: int) -> bool:
        """A boundary edge whose twin (same rest points, opposite side) is in the mesh too."""
        self._flat()
        o = self.origin[0]
        ga, gb = o[a], o[b]
        t = self.tris
        for i, j in ((0, 1), (1, 2), (2, 0)):
            twin = (o[t[:, i]] == gb) & (o[t[:, j]] == ga) & ~((t[:, i] == b) & (t[:, j] == a))
            if twin.any():
                return True
        return False

    def replace_tri(self, t: int, tri: tuple[int, int, int]) -> None:
        self.tris[t] = tri

    def append_tri(self, tri: tuple[int, int, int]) -> None:
        self.tris = np.concatenate([self.tris, np.array([tri], dtype=np.int64)])

    def split_edge(self, a: int, b: int, w: float) -> int:
        """Insert a vertex on edge (a, b) at parameter w, splitting both triangles that hold it."""
        m = self.add_vertex(a, b, w, same_origin=False)
        for x, y in ((a, b), (b, a)):
            t = self.triangle_with_half_edge(x, y)
            if t is None:
                continue
            _, _, c = self.rotated(t, x)  # triangle (x, y, c)
            self.replace_tri(t, (x, m, c))
            self.append_tri((m, y, c))
        return m

    # fans ----------------------------------------------------------------------------------------
    def fans(self, v: int, cut: set[frozenset]) -> list[list[int]]:
        """Triangles around v grouped into fans: connected through edges (v, w) that both hold and
        that are not cut. Fans are sorted by their lowest triangle index."""
        star = [int(t) for t in self.star(v)]
        parent = {t: t for t in star}

        def find(t: int) -> int:
            while parent[t] != t:
                parent[t] = parent[parent[t]]
                t = parent[t]
            return t

        by_edge: dict[int, list[int]] = {}
        for t in star:
            _, a, b = self.rotated(t, v)
            for w in (a, b):
                if frozenset((v, w)) not in cut:
                    by_edge.setdefault(w, []).append(t)
        for ts in by_edge.values():
            for t in ts[1:]:
                parent[find(t)] = find(ts[0])
        groups: dict[int, list[int]] = {}
        for t in star:
            groups.setdefault(find(t), []).append(t)
        return sorted((sorted(g) for g in groups.values()), key=lambda g: g[0])

    def split_vertex(self, v: int, cut: set[frozenset]) -> bool:
        """Give every fan of v but the first its own copy of v. True if v was split."""
        fans = self.fans(v, cut)
        for fan in fans[1:]:
            copy = self.add_vertex(v, v, 0.0, same_origin=True)
            for t in fan:
                self.tris[t] = np.where(self.tris[t] == v, copy, self.tris[t])
        return len(fans) > 1

    def result(self) -> tuple[Mesh, np.ndarray, np.ndarray, np.ndarray]:
        self._flat()
        mesh = Mesh(rest=self.rest[0], pos=self.pos[0], tris=self.tris, origin=self.origin[0])
        if self.parents:
            pa, pb, w = (np.array(c) for c in zip(*self.parents))
        else:
            pa = pb = np.zeros(0, dtype=np.int64)
            w = np.zeros(0)
        return mesh, pa.astype(np.int64), pb.astype(np.int64), w.astype(np.float64)


def _boundary_rays(ed: _Editor, v: int, star: np.ndarray) -> list[tuple[int, int]]:
    """Boundary edges (v, w) of v's star, each with the star triangle it bounds."""
    rays = []
    for t in star:
        _, a, b = ed.rotated(int(t), v)
        if ed.triangle_with_half_edge(a, v) is None:  # nothing on the other side of v→a
            rays.append((a, int(t)))
        if ed.triangle_with_half_edge(v, b) is None:
            rays.append((b, int(t)))
    return rays


def _sector(ed: _Editor, v: int, star: np.ndarray, d: np.ndarray) -> tuple[int, int, int] | None:
    """The star triangle (t, a, b) whose angle at v contains direction d, or None."""
    pv = ed.P(v)
    best, best_score = None, -np.inf
    for t in star:
        _, a, b = ed.rotated(int(t), v)
        ea, eb = ed.P(a) - pv, ed.P(b) - pv
        ea, eb = ea / np.linalg.norm(ea), eb / np.linalg.norm(eb)
        score = min(_cross(ea, d), _cross(d, eb))
        if _cross(ea, eb) > 0 and score > best_score:
            best, best_score = (int(t), a, b), score
    return best if best_score >= -1e-12 else None


def _angle_margin(ed: _Editor, v: int, d: np.ndarray, rays: list[tuple[int, int]]) -> float:
    pv = ed.P(v)
    margins = []
    for w, _ in rays:
        e = ed.P(w) - pv
        e = e / np.linalg.norm(e)
        margins.append(np.arccos(np.clip(float(e @ d), -1.0, 1.0)))
    return min(margins) if margins else np.pi


def _half_lines(ed: _Editor, v: int, d: np.ndarray) -> list[np.ndarray]:
    """Directions the crack runs from v: ±d inside the sheet at an interior node; at a boundary
    node (outer edge, crack side or tip) the one of ±d deepest inside the open fan."""
    star = ed.star(v)
    rays = _boundary_rays(ed, v, star)
    if not rays:
        return [d, -d]
    candidates = [c for c in (d, -d) if _sector(ed, v, star, c) is not None]
    if candidates:
        best = max(candidates, key=lambda c: _angle_margin(ed, v, c, rays))
        if _angle_margin(ed, v, best, rays) >= TOL.fan_margin:
            return [best]
    # ±d both (nearly) outside the fan: turn the nearer boundary ray into the fan by the margin.
    pv = ed.P(v)
    w, t = max(rays, key=lambda r: max(abs(float((ed.P(r[0]) - pv) @ c)) for c in (d,)))
    _, a, b = ed.rotated(t, v)
    other = b if w == a else a
    e1 = (ed.P(w) - pv) / np.linalg.norm(ed.P(w) - pv)
    e2 = (ed.P(other) - pv) / np.linalg.norm(ed.P(other) - pv)
    inside = e1 + 0.5 * (e2 - e1)
    return [inside / np.linalg.norm(inside)]


def _cut_half_line(ed: _Editor, v: int, d: np.ndarray) -> int | None:
    """Cut from v along direction d to the opposite edge of the star triangle it enters; returns
    the far vertex (existing or new), or None if d enters no triangle."""
    star = ed.star(v)
    hit = _sector(ed, v, star, d)
    if hit is None:
        return None
    t, a, b = hit
    pv, pa, pb = ed.P(v), ed.P(a), ed.P(b)
    denom = _cross(pb - pa, d)
    w = float(np.clip(_cross(pv - pa, d) / denom, 0.0, 1.0)) if denom != 0.0 else 0.5
    snap = TOL.snap_fraction
    # Going through a or b along an edge that is already boundary would cut nothing.
    a_ok = not ed.is_boundary_edge(v, a)
    b_ok = not ed.is_boundary_edge(v, b)
    if ed.is_boundary_edge(a, b) and ed.is_crack_edge(a, b):
        # Meeting another crack: join it at its nearer vertex instead of splitting its side.
        order = (a, b) if w <= 0.5 else (b, a)
        for x in order:
            if (x == a and a_ok) or (x == b and b_ok):
                return x
        return None
    if w < snap and a_ok:
        return a
    if w > 1.0 - snap and b_ok:
        return b
    w = min(max(w, snap), 1.0 - snap)
    return ed.split_edge(a, b, w)


def break_node(mesh: Mesh, node: int, direction: np.ndarray) -> BreakResult | None:
    """Break `node` along unit `direction` (2,), current coordinates. None if no cut is possible
    (a degenerate star); otherwise the remeshed mesh and its new crack edges."""
    ed = _Editor(mesh)
    d = np.asarray(direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    ends = []
    for h in _half_lines(ed, node, d):
        end = _cut_half_line(ed, node, h)
        if end is not None and end not in ends:
            ends.append(end)
    if not ends:
        return None
    cut = {frozenset((node, e)) for e in ends}
    if not ed.split_vertex(node, cut):
        return None  # the cut separated nothing (it ran along existing boundary)
    split_ends = [ed.split_vertex(e, cut) for e in ends]
    m, pa, pb, w = ed.result()
    cuts = tuple(Cut(start=node, end=e, end_split=s) for e, s in zip(ends, split_ends))
    return BreakResult(mesh=m, cuts=cuts, parent_a=pa, parent_b=pb, weight=w)


def extend_by_parents(values: np.ndarray, result: BreakResult) -> np.ndarray:
    """Per-vertex `values` (n_old, ...) extended to the vertices a break appended, each interpolated
    from its parents in order (a parent may itself be new). Booleans take the AND of the parents."""
    out = list(values)
    for a, b, w in zip(result.parent_a, result.parent_b, result.weight):
        if values.dtype == bool:
            out.append(out[a] and out[b])
        else:
            out.append((1.0 - w) * out[a] + w * out[b])
    return np.array(out, dtype=values.dtype).reshape((len(out),) + values.shape[1:])


def extend_labels(labels: np.ndarray, result: BreakResult, none: int = -1) -> np.ndarray:
    """Per-vertex integer `labels` (n_old,) extended to the appended vertices: a vertex whose two
    parents carry the same label keeps it (a copy of a labelled node), any other gets `none`."""
    out = list(labels)
    for a, b in zip(result.parent_a, result.parent_b):
        out.append(out[a] if out[a] == out[b] else none)
    return np.array(out, dtype=labels.dtype)
