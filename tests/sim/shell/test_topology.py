"""Edge topology: unique sorted edges, faces on either side, vertices across, boundaries of a crack,
carried edge dofs and vertex normals, each against a literal per-face loop (the oracle)."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.geometry import vertex_normals
from pipeline.sim.shell.topology import TopologyError, carry_edge_dofs, shell_topology
from tests.sim.shell.cases import mesh_of


@pytest.mark.parametrize("kind", ["grid", "jittered"])
def test_topology_matches_a_literal_loop(kind):
    mesh = mesh_of(kind, 0.1, 0.05, 6, seed=2)
    top = shell_topology(mesh.tris, len(mesh.rest))
    assert np.all(top.edges[:, 0] < top.edges[:, 1])
    assert np.all(np.lexsort(top.edges.T[::-1]) == np.arange(top.n_edges))
    index = {tuple(e): k for k, e in enumerate(top.edges)}
    faces_of = {}
    for f, tri in enumerate(mesh.tris):  # the oracle: one face at a time
        for i in range(3):
            a, b = tri[(i + 1) % 3], tri[(i + 2) % 3]
            e = index[(min(a, b), max(a, b))]
            assert top.face_edges[f, i] == e
            side = 0 if a < b else 1
            assert top.face_side[f, i] == side and top.edge_faces[e, side] == f
            assert top.edge_opposite[e, side] == tri[i]
            faces_of.setdefault(e, []).append((f, tri[i]))
    for e, fs in faces_of.items():
        assert top.boundary[e] == (len(fs) == 1)
        if len(fs) == 2:
            (f0, v0), (f1, v1) = fs
            i0 = list(top.face_edges[f0]).index(e)
            i1 = list(top.face_edges[f1]).index(e)
            assert top.opposite[f0, i0] == v1 and top.opposite[f1, i1] == v0
    assert np.all((top.opposite < 0) == top.boundary[top.face_edges])


def test_grid_boundary_count_is_the_perimeter():
    mesh = mesh_of("grid", 0.2, 0.1, 8)
    top = shell_topology(mesh.tris, len(mesh.rest))
    assert top.boundary.sum() == 2 * (8 + 4)


def test_crack_by_duplicated_vertices_gives_boundary_on_both_sides():
    # two triangles sharing edge (1, 2); the crack duplicates vertices 1, 2 as 4, 5 for the second
    tris = np.array([[0, 1, 2], [2, 1, 3]])
    top = shell_topology(tris, 4)
    assert top.boundary.sum() == 4
    cracked = shell_topology(np.array([[0, 1, 2], [5, 4, 3]]), 6)
    assert cracked.boundary.all() and cracked.n_edges == 6


def test_inconsistent_orientation_is_an_error():
    with pytest.raises(TopologyError, match="same way"):
        shell_topology(np.array([[0, 1, 2], [1, 2, 3]]), 4)


def test_carry_edge_dofs_matches_vertex_pairs_and_zeroes_new_edges():
    tris = np.array([[0, 1, 2], [2, 1, 3]])
    old = shell_topology(tris, 4)
    theta = np.arange(1.0, old.n_edges + 1.0)
    new = shell_topology(np.array([[0, 1, 2], [5, 4, 3]]), 6)
    carried = carry_edge_dofs(old, theta, new)
    old_of = {tuple(e): t for e, t in zip(old.edges, theta)}
    for e, t in zip(new.edges, carried):
        assert t == old_of.get(tuple(e), 0.0)
    assert np.count_nonzero(carried) == 3  # (0,1), (0,2), (1,2) survive; the second face's are new
    shift = np.full((old.n_edges, 2), 10.0)
    shifted = carry_edge_dofs(old, theta, new, shift)
    k = next(i for i, e in enumerate(new.edges) if tuple(e) == (1, 2))  # was interior, now boundary
    assert shifted[k] == carried[k] + 10.0
    assert np.count_nonzero(shifted - carried) == 1


def test_vertex_normals_are_unit_area_weighted_and_default_up():
    x = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [5, 5, 5]])
    tris = np.array([[0, 1, 2], [0, 3, 1]])  # normals +z (area 1/2) and +y (area 1/2)
    n = vertex_normals(x, tris)
    np.testing.assert_allclose(n[0], np.array([0, 1, 1]) / np.sqrt(2), atol=1e-15)
    np.testing.assert_allclose(n[2], [0, 0, 1])
    np.testing.assert_allclose(n[4], [0, 0, 1])  # isolated
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0)
