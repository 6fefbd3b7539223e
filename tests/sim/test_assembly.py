"""The node-ordered lower-triangle assembly equals the lower triangle of the permuted global K,
for both element models, any elimination order and prescribed nodes."""
from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from pipeline.sim.assembly import lower_matrix, lower_pattern, natural_positions
from pipeline.sim.fem import element_matrices, stiffness_matrix
from pipeline.sim.mesh import jittered_mesh
from tests.conftest import E, NU, T


@pytest.mark.parametrize("model", ["cst", "truss"])
@pytest.mark.parametrize("seed", [0, 1])
def test_lower_assembly_is_the_lower_triangle_of_the_permuted_stiffness(model, seed):
    rng = np.random.default_rng(seed)
    mesh = jittered_mesh(0.3, 0.2, 9, 0.3, rng)
    n = mesh.n_nodes
    free_nodes = rng.random(n) > 0.15
    position = np.full(n, -1)
    position[np.flatnonzero(free_nodes)] = rng.permutation(int(free_nodes.sum()))
    Ke, dofs = element_matrices(mesh.pos, mesh.tris, model, E, NU, T)
    pattern = lower_pattern(dofs[:, 0::2] // 2, position)
    low = lower_matrix(pattern, Ke)
    assert low.has_sorted_indices
    order = np.argsort(np.where(free_nodes, position, n))[: free_nodes.sum()]  # nodes by position
    dof_order = np.stack([2 * order, 2 * order + 1], axis=-1).ravel()
    K = stiffness_matrix(mesh.pos, mesh.tris, model, E, NU, T).tocsr()
    ref = sp.csc_matrix(sp.tril(K[dof_order][:, dof_order]))
    ref.sort_indices()
    np.testing.assert_allclose(low.toarray(), ref.toarray(), rtol=0, atol=1e-13 * np.abs(ref.data).max())
    # the same structure as the summed COO assembly (its explicit zeros included), every entry once
    assert np.array_equal(low.indptr, ref.indptr) and np.array_equal(low.indices, ref.indices)


def test_a_free_node_outside_every_element_is_an_error():
    mesh = jittered_mesh(0.3, 0.2, 4, 0.0, np.random.default_rng(0))
    corners = mesh.tris[~(mesh.tris == 0).any(axis=1)]  # drop the corner node's triangles
    assert 0 not in corners
    with pytest.raises(ValueError, match="belong to no element"):
        lower_pattern(corners, natural_positions(np.ones(mesh.n_nodes, dtype=bool)))


@pytest.mark.parametrize("model", ["cst", "truss"])
def test_pattern_updated_across_breaks_assembles_the_same_matrix(model):
    """A pattern carried across breaks (append-only update) gives the matrix of a fresh build: the
    same values, on a superset of its structure (removed couplings stay as explicit zeros)."""
    from pipeline.sim.assembly import update_pattern
    from pipeline.sim.remesh import break_node

    rng = np.random.default_rng(3)
    mesh = jittered_mesh(0.3, 0.2, 12, 0.3, rng)
    free_nodes = np.ones(mesh.n_nodes, dtype=bool)
    free_nodes[:3] = False
    position = np.full(mesh.n_nodes, -1)
    position[free_nodes] = rng.permutation(int(free_nodes.sum()))
    Ke, dofs = element_matrices(mesh.pos, mesh.tris, model, E, NU, T)
    pattern = lower_pattern(dofs[:, 0::2] // 2, position)
    updated = 0
    for node, direction in [(40, (0.0, 1.0)), (41, (0.0, 1.0)), (90, (1.0, 0.3))]:
        mesh = break_node(mesh, node, np.array(direction)).mesh
        grown = mesh.n_nodes - len(position)
        position = np.concatenate([position, position.max() + 1 + np.arange(grown)])
        Ke, dofs = element_matrices(mesh.pos, mesh.tris, model, E, NU, T)
        corners = dofs[:, 0::2] // 2
        carried = update_pattern(pattern, corners, position)
        assert carried is not None
        updated += 1
        fresh = lower_pattern(corners, position)
        a, b = lower_matrix(carried, Ke), lower_matrix(fresh, Ke)
        np.testing.assert_array_equal(a.toarray(), b.toarray())
        assert a.has_sorted_indices and a.nnz >= b.nnz
        dense = a.toarray()
        assert np.count_nonzero(dense) == np.count_nonzero(b.toarray())
        pattern = carried
    assert updated == 3
    # an unchanged topology keeps the very same pattern
    assert update_pattern(pattern, pattern.corners.copy(), position.copy()) is pattern
    # a node that becomes prescribed is not an append-only change
    held = position.copy()
    held[5] = -1
    assert update_pattern(pattern, pattern.corners, held) is None
