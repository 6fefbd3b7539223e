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

No break without new separation (issue 12): when ±d both run (within TOL.fan_margin) along a
crack that the node already sits on, the sheet is separated there and the node does not break
(turning the cut into the fan, as at the sheet's outline, would chip a wedge off the crack's flank,
at every step: a node next to an anchor was chipped 30 times, down to rest triangles of zero
area). And no break may leave a rest triangle at or below TOL.min_area_fraction of the mean rest
area: such a break is refused (`break_node` returns None).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pipeline.sim.mesh import Mesh
from pipeline.sim.rows import Rows
from pipeline.tolerances import TOL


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
    """Mutable working copy of the neighbourhood of one break: the triangles touching the broken
    node's one-ring (the cut never reaches further, found through the mesh's vertex incidence),
    edited locally and merged back with `Mesh.edited`, so the cost of a break does not grow with
    the sheet. Vertex data is read row by row from the mesh; new vertices go into short lists."""

    def __init__(self, mesh: Mesh, node: int, bounds: tuple[np.ndarray, np.ndarray] | None = None):
        self.mesh = mesh
        self.n0 = mesh.n_nodes
        self.n = mesh.n_nodes
        self.new_rest: list[np.ndarray] = []
        self.new_pos: list[np.ndarray] = []
        self.new_origin: list[int] = []
        self.parents: list[tuple[int, int, float]] = []
        ring = {v for t in mesh.triangles_at(node) for v in mesh.triangle(t).tolist()}
        self.local = sorted({t for v in ring for t in mesh.triangles_at(v)})  # the edited triangles
        # a few dozen triangles: Python lists beat numpy's per-call overhead here
        self.tris: list[list[int]] = [mesh.triangle(t).tolist() for t in self.local]
        if bounds is None:
            bounds = (np.array([mesh.rest[:, 0].min(), mesh.rest[:, 1].min()]),
                      np.array([mesh.rest[:, 0].max(), mesh.rest[:, 1].max()]))
        lo, hi = (np.asarray(b, dtype=np.float64) for b in bounds)
        self.sheet_bounds = (lo, hi, TOL.same_point * float(np.linalg.norm(hi - lo)))

    # vertex data -------------------------------------------------------------------------------
    def P(self, v: int) -> np.ndarray:
        return self.mesh.pos_of(v) if v < self.n0 else self.new_pos[v - self.n0]

    def R(self, v: int) -> np.ndarray:
        return self.mesh.rest_of(v) if v < self.n0 else self.new_rest[v - self.n0]

    def origin(self, v: int) -> int:
        return self.mesh.origin_of(v) if v < self.n0 else self.new_origin[v - self.n0]

    def add_vertex(self, a: int, b: int, w: float, same_origin: bool) -> int:
        if w == 0.0:  # exact copies keep bit-identical coordinates
            rest, pos = self.R(a).copy(), self.P(a).copy()
        else:
            rest = (1.0 - w) * self.R(a) + w * self.R(b)
            pos = (1.0 - w) * self.P(a) + w * self.P(b)
        v = self.n
        self.new_rest.append(rest)
        self.new_pos.append(pos)
        self.new_origin.append(self.origin(a) if same_origin else v)
        self.parents.append((a, b, w))
        self.n += 1
        return v

    # topology ------------------------------------------------------------------------------------
    def star(self, v: int) -> list[int]:
        return [t for t, tri in enumerate(self.tris) if v in tri]

    def rotated(self, t: int, v: int) -> tuple[int, int, int]:
        """Triangle t as (v, a, b), counter-clockwise."""
        tri = self.tris[t]
        k = tri.index(v)
        return tri[k], tri[(k + 1) % 3], tri[(k + 2) % 3]

    def triangle_with_half_edge(self, a: int, b: int) -> int | None:
        """The (local) triangle holding directed edge a→b, or None."""
        for t, (x, y, z) in enumerate(self.tris):
            if (x == a and y == b) or (y == a and z == b) or (z == a and x == b):
                return t
        return None

    def is_boundary_edge(self, a: int, b: int) -> bool:
        return self.triangle_with_half_edge(a, b) is None or self.triangle_with_half_edge(b, a) is None

    def is_crack_edge(self, a: int, b: int) -> bool:
        """A boundary edge that is not on the sheet's outline: both rest ends on one side of the
        sheet's rectangle means outline (an interior edge cannot join two points of one side)."""
        lo, hi, eps = self.sheet_bounds
        ra, rb = self.R(a), self.R(b)
        for axis in (0, 1):
            for bound in (lo[axis], hi[axis]):
                if abs(ra[axis] - bound) <= eps and abs(rb[axis] - bound) <= eps:
                    return False
        return True

    def replace_tri(self, t: int, tri: tuple[int, int, int]) -> None:
        self.tris[t] = list(tri)

    def append_tri(self, tri: tuple[int, int, int]) -> None:
        self.tris.append(list(tri))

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
                self.tris[t] = [copy if x == v else x for x in self.tris[t]]
        return len(fans) > 1

    def smallest_new_rest_area(self) -> float:
        """The smallest signed rest area (m²) of the triangles the break made (each holds a new
        vertex; the others are as they were)."""
        best = math.inf
        for a, b, c in self.tris:  # the break's few dozen triangles
            if a < self.n0 and b < self.n0 and c < self.n0:
                continue
            (ax, ay), (bx, by), (cx, cy) = (self.R(v).tolist() for v in (a, b, c))
            best = min(best, 0.5 * ((bx - ax) * (cy - ay) - (by - ay) * (cx - ax)))
        return best

    def mean_rest_area(self) -> float:
        """The sheet's mean rest triangle area (m²): its rest rectangle over the triangle count (the
        rest mesh tiles it; remeshing splits triangles, never removes any)."""
        lo, hi, _ = self.sheet_bounds
        return float((hi[0] - lo[0]) * (hi[1] - lo[1])) / max(self.mesh.n_tris, 1)

    def result(self) -> tuple[Mesh, np.ndarray, np.ndarray, np.ndarray]:
        k = len(self.local)
        local = np.array(self.tris, dtype=np.int64).reshape(-1, 3)
        mesh = self.mesh.edited(np.array(self.local, dtype=np.int64), local[:k], local[k:],
                                np.array(self.new_rest).reshape(-1, 2), np.array(self.new_pos).reshape(-1, 2),
                                np.array(self.new_origin, dtype=np.int64))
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


def _unit_from(ed: _Editor, v: int, w: int) -> tuple[float, float]:
    """Unit vector from vertex v to w (current positions), as plain floats."""
    pv, pw = ed.P(v), ed.P(w)
    x, y = float(pw[0] - pv[0]), float(pw[1] - pv[1])
    r = math.hypot(x, y)
    return x / r, y / r


def _sector(ed: _Editor, v: int, star: list[int], d: np.ndarray) -> tuple[int, int, int] | None:
    """The star triangle (t, a, b) whose angle at v contains direction d, or None."""
    dx, dy = float(d[0]), float(d[1])
    best, best_score = None, -math.inf
    for t in star:
        _, a, b = ed.rotated(int(t), v)
        (ax, ay), (bx, by) = _unit_from(ed, v, a), _unit_from(ed, v, b)
        score = min(ax * dy - ay * dx, dx * by - dy * bx)
        if ax * by - ay * bx > 0 and score > best_score:
            best, best_score = (int(t), a, b), score
    return best if best_score >= -1e-12 else None


def _angle_margin(ed: _Editor, v: int, d: np.ndarray, rays: list[tuple[int, int]]) -> float:
    dx, dy = float(d[0]), float(d[1])
    margins = []
    for w, _ in rays:
        ex, ey = _unit_from(ed, v, w)
        margins.append(math.acos(min(1.0, max(-1.0, ex * dx + ey * dy))))
    return min(margins) if margins else math.pi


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
    if ed.is_crack_edge(v, w):
        # d runs along a crack that v already sits on: the sheet is separated there, and turning
        # the cut into the fan would only chip a wedge off the crack's flank, again at every step
        # (a node next to an anchor chipped 30 times, down to rest triangles of zero area).
        return []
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


def break_node(mesh: Mesh, node: int, direction: np.ndarray,
               bounds: tuple[np.ndarray, np.ndarray] | None = None) -> BreakResult | None:
    """Break `node` along unit `direction` (2,), current coordinates. None if no cut is possible
    (a degenerate star); otherwise the remeshed mesh and its new crack edges. bounds: the sheet's
    rest rectangle (lower-left, upper-right corners, m), taken from the mesh when None."""
    ed = _Editor(mesh, node, bounds)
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
    if ed.smallest_new_rest_area() <= TOL.min_area_fraction * ed.mean_rest_area():
        return None  # a safety net: no break may leave a rest triangle below tolerance
    m, pa, pb, w = ed.result()
    cuts = tuple(Cut(start=node, end=e, end_split=s) for e, s in zip(ends, split_ends))
    return BreakResult(mesh=m, cuts=cuts, parent_a=pa, parent_b=pb, weight=w)


def _extended(values, result: BreakResult, combine) -> Rows:
    """Per-vertex `values` (a Rows, or an array) with the break's appended vertices added, each
    `combine(value of parent a, value of parent b, w)` (a parent may itself be new)."""
    values = Rows.of(values)
    n, new = len(values), []

    def value(i: int):
        return new[i - n] if i >= n else values.row(i)

    for a, b, w in zip(result.parent_a.tolist(), result.parent_b.tolist(), result.weight.tolist()):
        new.append(combine(value(a), value(b), w))  # loops over the break's few new vertices
    return values.appended(np.array(new, dtype=values.dtype))


def extend_by_parents(values, result: BreakResult) -> Rows:
    """Per-vertex `values` (n_old, ...) extended to the vertices a break appended, each interpolated
    from its parents in order. Booleans take the AND of the parents. Returns a `Rows` that shares
    the old rows (it costs the new vertices only)."""
    if values.dtype == bool:
        return _extended(values, result, lambda x, y, w: x & y)
    return _extended(values, result, lambda x, y, w: (1.0 - w) * x + w * y)


def extend_labels(labels, result: BreakResult, none: int = -1) -> Rows:
    """Per-vertex integer `labels` (n_old,) extended to the appended vertices: a vertex whose two
    parents carry the same label keeps it (a copy of a labelled node), any other gets `none`."""
    return _extended(labels, result, lambda x, y, w: x if x == y else none)


class Breaking:
    """The breaks of one step on one sheet, with per-vertex arrays carried through them: the only
    user of the persistent-row storage outside the mesh (pipeline.sim.rows), which it hides. Plain
    (n, ...) arrays go in, plain read-only arrays of the final sheet come out of `finish`.

    values: per-vertex arrays extended by interpolation (booleans by AND) at every break;
    labels: per-vertex integer labels kept where both parents agree, else −1 (extend_labels).
    `drop(key)` forgets a value (a derived mask the caller will recompute)."""

    def __init__(self, mesh: Mesh, values: dict[str, np.ndarray], labels: dict[str, np.ndarray] | None = None):
        self._mesh = mesh
        self._values = {k: Rows.of(v) for k, v in values.items()}
        self._labels = {k: Rows.of(v) for k, v in (labels or {}).items()}

    @property
    def mesh(self) -> Mesh:
        """The sheet after the breaks so far."""
        return self._mesh

    def break_node(self, node: int, direction: np.ndarray,
                   bounds: tuple[np.ndarray, np.ndarray] | None = None) -> BreakResult | None:
        """`break_node` on the current sheet; on success the sheet and every carried array move on."""
        result = break_node(self._mesh, node, direction, bounds)
        if result is not None:
            self._values = {k: extend_by_parents(v, result) for k, v in self._values.items()}
            self._labels = {k: extend_labels(v, result) for k, v in self._labels.items()}
            self._mesh = result.mesh
        return result

    def drop(self, key: str) -> None:
        self._values.pop(key, None)
        self._labels.pop(key, None)

    def finish(self) -> tuple[Mesh, dict[str, np.ndarray]]:
        """The final sheet with its arrays assembled, and every carried array (dropped ones absent)."""
        arrays = {k: v.array() for k, v in {**self._values, **self._labels}.items()}
        return self._mesh.assembled(), arrays
