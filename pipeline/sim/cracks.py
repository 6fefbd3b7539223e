"""Crack bookkeeping: which rest points each crack passes through, their arc length, and its sides.

A crack is a polyline of rest points (identified by the mesh's `origin` groups, which are stable
under remeshing) with a rest-space arc length s per point. s is fixed when a point joins the crack
and never changes: a crack born at an interior node has s = 0 there, one end grows towards
negative s and the other towards positive s. The two sides (which vertex copy faces which) are not
stored but derived from the mesh topology whenever they are needed: side 0 is the copy on the left
of the polyline walked in increasing s, side 1 the copy on the right. An end is a tip, free to
grow, while its two sides are still one vertex.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from pipeline.sim.mesh import Mesh, half_edges
from pipeline.sim.remesh import Cut


@dataclass(frozen=True)
class Crack:
    """id, birth step, the (k,) origin groups along the polyline and their rest arc length s (m)."""

    id: int
    birth_step: int
    groups: tuple[int, ...]
    s: tuple[float, ...]


@dataclass(frozen=True)
class CrackSides:
    """Sides of a crack in one mesh: (k,) vertex indices left and right of the polyline, and the
    (k − 1, 2) vertex pairs of each crack edge on either side, in increasing s. The pairs are the
    exact mesh edges; the per-point lists take the copy of the following edge, and differ from the
    pairs only where another crack has split a point of this one into two copies."""

    left: np.ndarray
    right: np.ndarray
    left_edges: np.ndarray
    right_edges: np.ndarray

    def tips(self) -> tuple[bool, bool]:
        return bool(self.left[0] == self.right[0]), bool(self.left[-1] == self.right[-1])


def total_length(cracks: tuple[Crack, ...]) -> float:
    """Rest-space length (m) of all cracks: the sum of their arc-length spans."""
    return float(sum(c.s[-1] - c.s[0] for c in cracks))


def _rest_distance(mesh: Mesh, g0: int, g1: int) -> float:
    d = mesh.rest_of(g1) - mesh.rest_of(g0)
    return float(np.hypot(d[0], d[1]))


def grow(cracks: tuple[Crack, ...], mesh: Mesh, cuts: tuple[Cut, ...], step: int
         ) -> tuple[tuple[Crack, ...], int]:
    """Record the cuts of one break. A cut that starts at a crack tip extends that crack; two cuts
    from one node start a crack through it; one cut from a boundary node starts a crack there.
    Returns the new crack tuple and the id of the crack that grew or was born."""
    start = mesh.origin_of(cuts[0].start)
    for c in cracks:
        for at_end, g in ((False, c.groups[0]), (True, c.groups[-1])):
            if g == start and len(cuts) == 1 and mesh.group_size(g) == 2:
                # The node was a one-vertex tip before the break: the cut continues the crack.
                g_new = mesh.origin_of(cuts[0].end)
                ds = _rest_distance(mesh, g, g_new)
                if at_end:
                    grown = replace(c, groups=c.groups + (g_new,), s=c.s + (c.s[-1] + ds,))
                else:
                    grown = replace(c, groups=(g_new,) + c.groups, s=(c.s[0] - ds,) + c.s)
                return tuple(grown if x is c else x for x in cracks), c.id
    new_id = max((c.id for c in cracks), default=-1) + 1
    ends = [mesh.origin_of(cut.end) for cut in cuts]
    if len(ends) == 2:
        groups = (ends[0], start, ends[1])
        s = (-_rest_distance(mesh, start, ends[0]), 0.0, _rest_distance(mesh, start, ends[1]))
    else:
        groups = (start, ends[0])
        s = (0.0, _rest_distance(mesh, start, ends[0]))
    return cracks + (Crack(id=new_id, birth_step=step, groups=groups, s=s),), new_id


@dataclass(frozen=True, eq=False)
class EdgeIndex:
    """The mesh's directed half-edges sorted by their (origin group, origin group) key, to look up
    the vertex copies along any crack: (3m, 2) half-edges, their sort order and sorted keys."""

    half_edges: np.ndarray
    order: np.ndarray
    sorted_keys: np.ndarray
    groups: int


def edge_index(mesh: Mesh) -> EdgeIndex:
    """Build the half-edge lookup of `mesh` (one sort, shared by all cracks of a step)."""
    he, _ = half_edges(mesh.tris)
    o = mesh.origin
    n = int(o.max()) + 1
    keys = o[he[:, 0]] * n + o[he[:, 1]]
    order = np.argsort(keys, kind="stable")
    return EdgeIndex(half_edges=he, order=order, sorted_keys=keys[order], groups=n)


def sides(crack: Crack, mesh: Mesh, index: EdgeIndex | None = None) -> CrackSides:
    """Left and right vertex copies along the crack, from the mesh's directed half-edges;
    index: `edge_index(mesh)` when the caller has it already."""
    ix = edge_index(mesh) if index is None else index
    he, order, sorted_keys, n = ix.half_edges, ix.order, ix.sorted_keys, ix.groups
    g = np.asarray(crack.groups, dtype=np.int64)

    def lookup(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        k = a * n + b
        i = np.searchsorted(sorted_keys, k)
        if np.any(i >= len(sorted_keys)) or np.any(sorted_keys[np.minimum(i, len(sorted_keys) - 1)] != k):
            raise ValueError(f"crack {crack.id}: an edge of its polyline is missing from the mesh")
        return he[order[i]]

    fwd = lookup(g[:-1], g[1:])  # left side: triangles traverse the edge in increasing s
    bwd = lookup(g[1:], g[:-1])  # right side
    left = np.concatenate([fwd[:, 0], fwd[-1:, 1]])
    right = np.concatenate([bwd[:, 1], bwd[-1:, 0]])
    return CrackSides(left=left, right=right, left_edges=fwd.copy(), right_edges=bwd[:, ::-1].copy())


def crack_record(crack: Crack, mesh: Mesh, index: EdgeIndex | None = None) -> dict:
    """The crack as written to step_NNNN.cracks.json (see DESIGN.md); index: `edge_index(mesh)`."""
    sd = sides(crack, mesh, index)
    tips = sd.tips()
    return {
        "id": crack.id,
        "birth_step": crack.birth_step,
        "s": [float(x) for x in crack.s],
        "rest": [[float(x), float(y)] for x, y in mesh.rest[list(crack.groups)]],
        "sides": [[int(v) for v in sd.left], [int(v) for v in sd.right]],
        "side_edges": [sd.left_edges.tolist(), sd.right_edges.tolist()],
        "tips": [tips[0], tips[1]],
    }
