"""Edge topology of a shell's triangle mesh: the unique edges, the faces on either side of each,
the vertices across them, and carrying per-edge dofs from one topology to the next (after a remesh).

Conventions (all arrays int64, built vectorized from the triangles):
- edge e is the sorted vertex pair (a, b), a < b; the rows of `edges` are lexicographically sorted;
- edge i of a face is the edge opposite its corner i: it runs v[i+1] → v[i+2] in the face's
  counter-clockwise order;
- `edge_faces[e, 0]` is the face in which e runs a → b, `edge_faces[e, 1]` the face in which it runs
  b → a (−1 where there is none); `edge_opposite[e, s]` is that face's vertex off the edge;
- a crack is cut by duplicating vertices, so both crack sides are edges with one face (boundary).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np



class TopologyError(ValueError):
    """The triangles do not form an oriented manifold mesh (an edge in more than two faces, or two
    faces that run an edge the same way)."""


@dataclass(frozen=True, eq=False)
class ShellTopology:
    """Edges of an oriented triangle mesh (see the module docstring for the conventions).

    edges:         (e, 2) int64 vertex pairs, each sorted (a < b), rows lexicographically sorted.
    face_edges:    (m, 3) int64 edge index opposite corner i of each face.
    edge_faces:    (e, 2) int64 faces in which the edge runs a → b / b → a, −1 where none.
    opposite:      (m, 3) int64 vertex across edge i of face f (−1 on a boundary edge).
    boundary:      (e,) bool edges with one face.
    face_side:     (m, 3) int64 side of face f in edge i: 0 if the edge runs a → b in f, else 1.
    edge_opposite: (e, 2) int64 vertex of edge_faces[e, s] off the edge (−1 where no face).
    n_vertices:    int.
    """

    edges: np.ndarray
    face_edges: np.ndarray
    edge_faces: np.ndarray
    opposite: np.ndarray
    boundary: np.ndarray
    face_side: np.ndarray
    edge_opposite: np.ndarray
    n_vertices: int

    @property
    def n_edges(self) -> int:
        return len(self.edges)

    def edge_keys(self) -> np.ndarray:
        """(e,) int64 key a·n + b of every edge (sorted, since the rows are)."""
        return self.edges[:, 0] * self.n_vertices + self.edges[:, 1]

    def boundary_edges_where(self, rest: np.ndarray, predicate) -> np.ndarray:
        """(e,) bool boundary edges whose two ends both satisfy `predicate((k, 2) rest points) → (k,)
        bool` (e.g. `lambda p: p[:, 0] < 1e-9` for the edge x = 0 of a sheet)."""
        ok = np.asarray(predicate(np.asarray(rest)), dtype=bool)
        return self.boundary & ok[self.edges[:, 0]] & ok[self.edges[:, 1]]


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def shell_topology(tris: np.ndarray, n_vertices: int) -> ShellTopology:
    """Edge topology of (m, 3) counter-clockwise triangles over `n_vertices` vertices. Raises
    TopologyError for a non-manifold or inconsistently oriented mesh."""
    tris = np.asarray(tris, dtype=np.int64)
    m = len(tris)
    start = np.roll(tris, -1, axis=1)  # v[i+1]: edge i runs start → end
    end = np.roll(tris, -2, axis=1)    # v[i+2]
    lo, hi = np.minimum(start, end), np.maximum(start, end)
    keys = (lo * n_vertices + hi).ravel()
    unique, inverse = np.unique(keys, return_inverse=True)
    inverse = inverse.reshape(m, 3).astype(np.int64)
    n_edges = len(unique)
    edges = np.column_stack([unique // n_vertices, unique % n_vertices]).astype(np.int64)
    side = (start > end).astype(np.int64)  # 0: runs a → b
    slot = (inverse * 2 + side).ravel()
    count = np.bincount(slot, minlength=2 * n_edges)
    if np.any(count > 1):
        e = int(np.flatnonzero(count > 1)[0]) // 2
        raise TopologyError(f"edge {tuple(edges[e])} is run the same way by two faces (non-manifold "
                            "or inconsistently oriented mesh)")
    faces = np.repeat(np.arange(m, dtype=np.int64), 3)
    edge_faces = np.full(2 * n_edges, -1, dtype=np.int64)
    edge_faces[slot] = faces
    edge_opposite = np.full(2 * n_edges, -1, dtype=np.int64)
    edge_opposite[slot] = tris.ravel()
    edge_faces, edge_opposite = edge_faces.reshape(n_edges, 2), edge_opposite.reshape(n_edges, 2)
    opposite = edge_opposite[inverse, 1 - side]
    boundary = (edge_faces < 0).any(axis=1)
    return ShellTopology(edges=_readonly(edges), face_edges=_readonly(inverse), edge_faces=_readonly(edge_faces),
                         opposite=_readonly(opposite), boundary=_readonly(boundary), face_side=_readonly(side),
                         edge_opposite=_readonly(edge_opposite), n_vertices=int(n_vertices))


def carry_edge_dofs(old_topology: ShellTopology, old_theta: np.ndarray, new_topology: ShellTopology,
                    shift: np.ndarray | None = None) -> np.ndarray:
    """(e_new,) edge dofs for `new_topology`: each edge that exists in both (same sorted vertex
    pair) keeps its value from (e_old,) `old_theta`, new edges get 0. Vertex indices must mean the
    same vertices in both topologies (a remesh that appends vertices keeps them).

    shift: optional (e_old, 2) rad added when the edge keeps only the face of side s (the value from
    `pipeline.sim.shell.bending.director_shift`), so that an interior edge that becomes a boundary
    edge keeps the director of its remaining face instead of snapping to it."""
    old_keys = old_topology.edges[:, 0] * old_topology.n_vertices + old_topology.edges[:, 1]
    n = new_topology.n_vertices
    if old_topology.n_vertices != n:
        old_keys = old_topology.edges[:, 0] * n + old_topology.edges[:, 1]
    new_keys = new_topology.edges[:, 0] * n + new_topology.edges[:, 1]
    pos = np.searchsorted(old_keys, new_keys)
    pos = np.minimum(pos, max(len(old_keys) - 1, 0))
    found = (len(old_keys) > 0) & (old_keys[pos] == new_keys) if len(old_keys) else np.zeros(len(new_keys), bool)
    theta = np.zeros(len(new_keys))
    theta[found] = np.asarray(old_theta)[pos[found]]
    if shift is not None:
        old_interior = ~old_topology.boundary[pos]
        for s in (0, 1):
            kept = found & old_interior & (new_topology.edge_faces[:, s] >= 0) & (new_topology.edge_faces[:, 1 - s] < 0)
            theta[kept] += shift[pos[kept], s]
    return theta
