"""FEM: patch tests (uniform tension is exact for CST, a bar is EA/l for the truss) and force balance."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.sim.fem import (assemble, bar_stiffness, element_stress, stiffness_matrix,
                          truss_stiffness)
from pipeline.sim.mesh import grid_mesh, jittered_mesh
from pipeline.sim.solver import solve_static
from tests.conftest import E, NU, T, tension_loads


@pytest.mark.parametrize("mesh_kind", ["grid", "jittered"])
def test_patch_uniform_tension_is_exact(mesh_kind):
    L, H, s = 0.2, 0.1, 2.0e6
    mesh = grid_mesh(L, H, 10) if mesh_kind == "grid" else jittered_mesh(L, H, 10, 0.3, np.random.default_rng(3))
    p, t = mesh.rest, mesh.tris
    K = stiffness_matrix(p, t, "cst", E, NU, T)
    f = tension_loads(p, t, L, s, T)
    prescribed = np.zeros(2 * len(p), dtype=bool)
    prescribed[0::2] = np.isclose(p[:, 0], 0.0)  # u_x = 0 on the left edge
    corner = int(np.flatnonzero(np.isclose(p[:, 0], 0.0) & np.isclose(p[:, 1], 0.0))[0])
    prescribed[2 * corner + 1] = True  # u_y = 0 at the lower-left corner: Poisson contraction is free
    u = solve_static(K, f, prescribed).reshape(-1, 2)
    np.testing.assert_allclose(u[:, 0], s * p[:, 0] / E, rtol=0, atol=1e-12)
    np.testing.assert_allclose(u[:, 1], -NU * s * p[:, 1] / E, rtol=0, atol=1e-12)
    sigma = element_stress(p, t, u, E, NU)
    np.testing.assert_allclose(sigma[:, 0, 0], s, rtol=1e-8)
    np.testing.assert_allclose(sigma[:, 1, 1], 0.0, atol=1e-8 * s)
    np.testing.assert_allclose(sigma[:, 0, 1], 0.0, atol=1e-8 * s)


def test_single_bar_stretches_by_F_l_over_EA():
    length, EA, F = 0.5, 3.0e5, 7.0
    K = assemble(4, bar_stiffness(np.array([[0.1, 0.2]]), np.array([[0.1 + length, 0.2]]), np.array([EA])),
                 np.array([[0, 1, 2, 3]]))
    u = solve_static(K, np.array([0.0, 0.0, F, 0.0]), np.array([True, True, False, True]))
    assert u[2] == pytest.approx(F * length / EA, rel=1e-12)


def test_rotated_bar_is_stiff_only_along_its_axis():
    a, b = np.array([[0.1, 0.2]]), np.array([[0.4, 0.6]])  # length 0.5 along n = (0.6, 0.8)
    EA = 3.0e5
    Kb = bar_stiffness(a, b, np.array([EA]))[0][2:, 2:]
    n, perp = np.array([0.6, 0.8]), np.array([-0.8, 0.6])
    np.testing.assert_allclose(Kb @ n, EA / 0.5 * n, rtol=1e-12)
    np.testing.assert_allclose(Kb @ perp, 0.0, atol=1e-9)


def test_truss_edge_stiffness_is_E_t_area_over_length_squared():
    pts = np.array([[0.0, 0.0], [0.04, 0.0], [0.01, 0.03]])
    tris = np.array([[0, 1, 2]])
    Ke, dofs = truss_stiffness(pts, tris, E, T)
    area = 0.5 * 0.04 * 0.03
    for k, (i, j) in enumerate([(0, 1), (1, 2), (2, 0)]):
        d = pts[j] - pts[i]
        l2 = d @ d
        n = d / np.sqrt(l2)
        axial = n @ Ke[k][2:, 2:] @ n  # stiffness along the bar
        assert axial == pytest.approx(E * T * area / l2, rel=1e-12)  # k = E A / l with A = t·area/l
        assert list(dofs[k]) == [2 * i, 2 * i + 1, 2 * j, 2 * j + 1]


@pytest.mark.parametrize("model", ["cst", "truss"])
def test_reactions_cancel_applied_loads(model):
    mesh = jittered_mesh(0.3, 0.2, 12, 0.3, np.random.default_rng(5))
    p, t = mesh.rest, mesh.tris
    K = stiffness_matrix(p, t, model, E, NU, T)
    rng = np.random.default_rng(1)
    f = np.zeros(2 * len(p))
    loaded = rng.choice(len(p), 6, replace=False)
    f[2 * loaded] = rng.normal(size=6)
    f[2 * loaded + 1] = rng.normal(size=6)
    fixed_nodes = np.flatnonzero(np.isclose(p[:, 1], 0.0))[:3]
    f[2 * fixed_nodes] = f[2 * fixed_nodes + 1] = 0.0
    prescribed = np.zeros(2 * len(p), dtype=bool)
    prescribed[2 * fixed_nodes] = prescribed[2 * fixed_nodes + 1] = True
    u = solve_static(K, f, prescribed)
    r = (K @ u - f).reshape(-1, 2)
    free = ~np.repeat(np.isin(np.arange(len(p)), fixed_nodes)[:, None], 2, axis=1)
    assert np.abs(r[free]).max() < 1e-9 * np.abs(f).max()  # equilibrium at free nodes
    total = r[fixed_nodes].sum(axis=0) + f.reshape(-1, 2).sum(axis=0)
    assert np.allclose(total, 0.0, atol=1e-9)
    def cross(a, b):
        return a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    moment = cross(p[fixed_nodes], r[fixed_nodes]).sum() + cross(p, f.reshape(-1, 2)).sum()
    assert abs(moment) < 1e-9


def test_free_system_equals_the_sliced_global_matrix():
    from pipeline.sim.fem import cst_stiffness, free_system

    mesh = jittered_mesh(0.3, 0.2, 8, 0.3, np.random.default_rng(2))
    Ke, dofs = cst_stiffness(mesh.rest, mesh.tris, E, NU, T)
    n = 2 * mesh.n_nodes
    K = assemble(n, Ke, dofs)
    rng = np.random.default_rng(3)
    free = rng.uniform(size=n) > 0.2
    f = rng.normal(size=n)
    values = np.where(free, 0.0, rng.normal(scale=1e-4, size=n))
    Kff, rhs = free_system(n, Ke, dofs, free, f, values)
    np.testing.assert_allclose(Kff.toarray(), K[free][:, free].toarray(), rtol=1e-12, atol=1e-6)
    np.testing.assert_allclose(rhs, f[free] - K[free][:, ~free] @ values[~free], rtol=1e-10, atol=1e-9)


def test_cst_stiffness_equals_bt_d_b_t_area_and_stress_equals_d_b_u():
    """The component-wise kernels equal the matrix definitions Kₑ = Bᵀ D B t A and σ = D B uₑ,
    for an orthotropic law with a stiffness factor per element."""
    from pipeline.sim.fem import cst_stiffness, element_stress, shape_gradients, strain_displacement
    from pipeline.sim.material import orthotropic_law
    from pipeline.scene import Material

    rng = np.random.default_rng(4)
    points = rng.random((12, 2))
    tris = np.array([[0, 1, 2], [3, 4, 5], [6, 7, 8], [9, 10, 11], [2, 5, 8]])
    law = orthotropic_law(Material(youngs_modulus=3e9, poisson_ratio=0.3, stiffness_ratio=2.0, fibre_angle=25.0))
    scale = rng.uniform(0.5, 1.5, len(tris))
    Ke, dofs = cst_stiffness(points, tris, 3e9, 0.3, 1e-4, law, scale)
    grad, area = shape_gradients(points, tris)
    B = strain_displacement(grad)
    D = law.matrix()
    ref = np.einsum("kia,ij,kjb->kab", B, D, B) * (1e-4 * area * scale)[:, None, None]
    np.testing.assert_allclose(Ke, ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())
    u = rng.normal(size=(12, 2)) * 1e-4
    sigma = element_stress(points, tris, u, 3e9, 0.3, law, scale)
    s = np.einsum("ij,kjb,kb->ki", D, B, u[tris].reshape(len(tris), 6)) * scale[:, None]
    np.testing.assert_allclose(sigma[:, 0, 0], s[:, 0], rtol=1e-12)
    np.testing.assert_allclose(sigma[:, 1, 1], s[:, 1], rtol=1e-12)
    np.testing.assert_allclose(sigma[:, 0, 1], s[:, 2], rtol=1e-12)
    np.testing.assert_array_equal(sigma[:, 0, 1], sigma[:, 1, 0])
