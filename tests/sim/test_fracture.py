"""Fracture criterion (paper eq. 3–8): stress split, nodal forces, separation tensor, break choice."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.sim.fem import element_stress, stiffness_matrix
from pipeline.sim.fracture import (barycentric_matrices, nodal_forces, outer_over_norm, principal_max,
                               select_break, separation_tensor, split_stress)
from pipeline.sim.mesh import boundary_half_edges, jittered_mesh, signed_areas
from pipeline.sim.solver import solve_static
from tests.conftest import E, NU, T


def _random_triangles(rng, m):
    pts = rng.uniform(0, 1, size=(3 * m, 2))
    tris = np.arange(3 * m).reshape(m, 3)
    area = signed_areas(pts, tris)
    tris = np.where((area < 0)[:, None], tris[:, [0, 2, 1]], tris)
    return pts, tris


def _random_symmetric(rng, m):
    a = rng.normal(size=(m, 2, 2)) * 1e6
    return 0.5 * (a + np.transpose(a, (0, 2, 1)))


def test_split_stress_sums_to_stress_with_signed_parts():
    rng = np.random.default_rng(0)
    sigma = _random_symmetric(rng, 200)
    plus, minus = split_stress(sigma)
    np.testing.assert_allclose(plus + minus, sigma, atol=1e-6)
    assert (np.linalg.eigvalsh(plus) >= -1e-6).all()
    assert (np.linalg.eigvalsh(minus) <= 1e-6).all()


def test_m_of_zero_vector_is_zero_and_m_has_the_1_over_norm():
    m = outer_over_norm(np.array([[0.0, 0.0], [3.0, 4.0]]))
    assert np.all(m[0] == 0.0)
    np.testing.assert_allclose(m[1], np.outer([3.0, 4.0], [3.0, 4.0]) / 5.0)


def test_vectorized_eq6_equals_literal_triple_loop():
    rng = np.random.default_rng(1)
    ref, tris = _random_triangles(rng, 12)
    cur = ref + rng.normal(scale=0.01, size=ref.shape)
    sigma = _random_symmetric(rng, len(tris))
    volume = np.abs(signed_areas(ref, tris)) * T
    fast = nodal_forces(ref, cur, tris, sigma, volume)
    beta = barycentric_matrices(ref, tris)
    slow = np.zeros((len(tris), 3, 2))
    for e in range(len(tris)):
        p = cur[tris[e]]
        for i in range(3):
            acc = np.zeros(2)
            for j in range(3):
                for k in range(2):
                    for l in range(2):
                        acc += p[j] * beta[e, j, l] * beta[e, i, k] * sigma[e, k, l]
            slow[e, i] = -0.5 * volume[e] * acc
    np.testing.assert_allclose(fast, slow, rtol=1e-10, atol=1e-12 * np.abs(slow).max())


def test_vectorized_eq8_equals_per_node_loop():
    rng = np.random.default_rng(2)
    mesh = jittered_mesh(1.0, 1.0, 5, 0.3, rng)
    fp = rng.normal(size=(mesh.n_tris, 3, 2))
    fm = rng.normal(size=(mesh.n_tris, 3, 2))
    fast = separation_tensor(mesh.tris, fp, fm, mesh.n_nodes)
    for v in range(mesh.n_nodes):
        Fp, Fm, Sp, Sm = np.zeros(2), np.zeros(2), np.zeros((2, 2)), np.zeros((2, 2))
        for e, tri in enumerate(mesh.tris):
            for i in range(3):
                if tri[i] == v:
                    Fp += fp[e, i]
                    Fm += fm[e, i]
                    Sp += outer_over_norm(fp[e, i])
                    Sm += outer_over_norm(fm[e, i])
        zeta = 0.5 * (-outer_over_norm(Fp) + Sp + outer_over_norm(Fm) - Sm)
        np.testing.assert_allclose(fast[v], zeta, atol=1e-12)


def _uniform_stress_zeta(sxx, syy):
    """ζ of a jittered patch under the exact uniform stress (sxx, syy) (Pa)."""
    mesh = jittered_mesh(0.2, 0.2, 10, 0.3, np.random.default_rng(4))
    p, t = mesh.rest, mesh.tris
    # Displacement of the uniform plane-stress state, applied as Dirichlet data everywhere on the boundary.
    exx = (sxx - NU * syy) / E
    eyy = (syy - NU * sxx) / E
    u_exact = np.column_stack([exx * p[:, 0], eyy * p[:, 1]])
    boundary = np.unique(boundary_half_edges(t))
    prescribed = np.zeros(2 * len(p), dtype=bool)
    prescribed[2 * boundary] = prescribed[2 * boundary + 1] = True
    K = stiffness_matrix(p, t, "cst", E, NU, T)
    u = solve_static(K, np.zeros(2 * len(p)), prescribed, u_exact.ravel()).reshape(-1, 2)
    sigma = element_stress(p, t, u, E, NU)
    plus, minus = split_stress(sigma)
    vol = signed_areas(p, t) * T
    zeta = separation_tensor(t, nodal_forces(p, p + u, t, plus, vol), nodal_forces(p, p + u, t, minus, vol), len(p))
    interior = np.setdiff1d(np.arange(len(p)), boundary)
    return zeta, interior


def test_uniaxial_tension_eigenvector_is_along_the_tension_axis():
    zeta, interior = _uniform_stress_zeta(3.0e6, 0.0)
    lam, vec = principal_max(zeta[interior])
    assert (lam > 0).all()
    assert np.abs(vec[:, 0]).min() > 0.99  # eigenvector along x
    brk = select_break(zeta, 0.5 * lam.max(), eligible=np.isin(np.arange(len(zeta)), interior))
    assert brk is not None and abs(brk.direction[1]) > 0.99  # the crack runs across the tension axis


def test_pure_compression_breaks_nothing():
    zeta, interior = _uniform_stress_zeta(-3.0e6, -1.0e6)
    lam, _ = principal_max(zeta[interior])
    scale = 3.0e6 * 0.02 * 0.02 * T  # typical |f| of one element
    assert lam.max() <= 1e-9 * scale
    assert select_break(zeta[interior], 1e-6 * scale) is None


def test_select_break_takes_the_largest_eigenvalue_above_tau():
    zeta = np.zeros((4, 2, 2))
    zeta[1] = np.diag([2.0, 0.5])
    zeta[3] = np.diag([0.1, 3.0])
    brk = select_break(zeta, 1.0)
    assert brk.node == 3 and brk.eigenvalue == pytest.approx(3.0)
    np.testing.assert_allclose(np.abs(brk.direction), [1.0, 0.0], atol=1e-12)  # ⊥ eigenvector (0, 1)
    assert select_break(zeta, 3.0) is None


def test_stacked_stresses_give_the_forces_of_each():
    rng = np.random.default_rng(5)
    ref, tris = _random_triangles(rng, 20)
    cur = ref + rng.normal(scale=0.01, size=ref.shape)
    s1, s2 = _random_symmetric(rng, 20), _random_symmetric(rng, 20)
    vol = np.abs(signed_areas(ref, tris)) * T
    both = nodal_forces(ref, cur, tris, np.stack([s1, s2]), vol)
    np.testing.assert_allclose(both[0], nodal_forces(ref, cur, tris, s1, vol), rtol=1e-12)
    np.testing.assert_allclose(both[1], nodal_forces(ref, cur, tris, s2, vol), rtol=1e-12)
