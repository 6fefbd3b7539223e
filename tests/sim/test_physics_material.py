"""Orthotropic plane stress (pipeline.sim.material): patch tests against the analytic compliance, the
isotropic limit bit for bit, and the truss model's directional modulus."""
from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.sim.fem import element_stress, plane_stress_matrix, stiffness_matrix, truss_stiffness
from pipeline.sim.material import Orthotropic, orthotropic_law
from pipeline.sim.mesh import grid_mesh, jittered_mesh
from pipeline.scene import Material
from pipeline.sim.solver import solve_static
from tests.conftest import E, NU, T, tension_loads


def _law(ratio: float, angle_deg: float) -> Orthotropic:
    return orthotropic_law(Material(youngs_modulus=E, poisson_ratio=NU, stiffness_ratio=ratio, fibre_angle=angle_deg))


def _analytic_strain(law: Orthotropic, sigma: np.ndarray) -> np.ndarray:
    """(2, 2) strain tensor of (2, 2) stress: rotate σ into the fibre frame as a tensor, apply the
    fibre-frame compliance (ε₁₁ = σ₁₁/E₁ − ν₂₁σ₂₂/E₂, ε₂₂ = σ₂₂/E₂ − ν₁₂σ₁₁/E₁, ε₁₂ = σ₁₂/(2G₁₂)), rotate back."""
    R = np.array([[math.cos(law.angle), -math.sin(law.angle)], [math.sin(law.angle), math.cos(law.angle)]])
    sf = R.T @ sigma @ R
    e11 = sf[0, 0] / law.E1 - law.nu21 * sf[1, 1] / law.E2
    e22 = sf[1, 1] / law.E2 - law.nu12 * sf[0, 0] / law.E1
    e12 = sf[0, 1] / (2 * law.G12)
    return R @ np.array([[e11, e12], [e12, e22]]) @ R.T


def test_law_keeps_geometric_means_and_maxwell_symmetry():
    law = _law(3.0, 0.0)
    assert math.sqrt(law.E1 * law.E2) == pytest.approx(E)
    assert math.sqrt(law.nu12 * law.nu21) == pytest.approx(NU)
    assert law.nu12 / law.E1 == pytest.approx(law.nu21 / law.E2)
    assert law.G12 == pytest.approx(math.sqrt(law.E1 * law.E2) / (2 * (1 + math.sqrt(law.nu12 * law.nu21))))
    D = law.matrix()
    np.testing.assert_allclose(D, D.T, rtol=1e-12)
    assert np.linalg.eigvalsh(D).min() > 0


def test_stiffness_ratio_one_is_the_isotropic_path():
    assert orthotropic_law(Material(stiffness_ratio=1.0, fibre_angle=30.0)) is None
    # and a rotated isotropic law equals the isotropic D
    iso = Orthotropic(E, E, NU, NU, E / (2 * (1 + NU)), math.radians(37.0))
    np.testing.assert_allclose(iso.matrix(), plane_stress_matrix(E, NU), rtol=0, atol=1e-12 * E)


@pytest.mark.parametrize("angle", [0.0, 90.0, 30.0])  # along, across and rotated fibres
@pytest.mark.parametrize("mesh_kind", ["grid", "jittered"])
def test_orthotropic_patch_uniform_tension_gives_analytic_strains(angle, mesh_kind):
    L, H, s = 0.2, 0.1, 2.0e6
    mesh = grid_mesh(L, H, 10) if mesh_kind == "grid" else jittered_mesh(L, H, 10, 0.3, np.random.default_rng(3))
    p, t = mesh.rest, mesh.tris
    law = _law(2.5, angle)
    K = stiffness_matrix(p, t, "cst", E, NU, T, law)
    f = tension_loads(p, t, L, s, T)
    # ε = S σ with σ = (s, 0, 0): prescribe the exact displacement on the left edge (which carries the
    # reaction traction) so shear coupling of rotated fibres is free; the rest follows from F = K u.
    exact = p @ _analytic_strain(law, np.array([[s, 0.0], [0.0, 0.0]])).T  # u = ε x (symmetric gradient)
    left = np.isclose(p[:, 0], 0.0)
    prescribed = np.repeat(left, 2)
    u = solve_static(K, f, prescribed, np.where(prescribed, exact.ravel(), 0.0)).reshape(-1, 2)
    np.testing.assert_allclose(u, exact, rtol=0, atol=1e-12)
    sigma = element_stress(p, t, u, E, NU, law)
    np.testing.assert_allclose(sigma[:, 0, 0], s, rtol=1e-7)
    np.testing.assert_allclose(sigma[:, 1, 1], 0.0, atol=1e-7 * s)
    np.testing.assert_allclose(sigma[:, 0, 1], 0.0, atol=1e-7 * s)


def test_along_the_fibres_is_stiffer_by_the_ratio():
    law = _law(4.0, 0.0)
    e_along, e_across = law.directional_modulus(np.array([[1.0, 0.0], [0.0, 1.0]]))
    assert e_along == pytest.approx(law.E1) and e_across == pytest.approx(law.E2)
    assert e_along / e_across == pytest.approx(4.0)


def test_truss_bars_take_the_directional_modulus():
    pts = np.array([[0.0, 0.0], [0.04, 0.0], [0.0, 0.03]])
    tris = np.array([[0, 1, 2]])
    law = _law(4.0, 0.0)
    iso, _ = truss_stiffness(pts, tris, E, T)
    ortho, _ = truss_stiffness(pts, tris, E, T, law)
    axial = ortho[:, 0, 0] + ortho[:, 1, 1]  # n·k·n for a bar along x or y is the trace of its 2x2 block
    ref = iso[:, 0, 0] + iso[:, 1, 1]
    assert axial[0] / ref[0] == pytest.approx(law.E1 / E, rel=1e-12)  # bar 0→1 along the fibres
    assert axial[2] / ref[2] == pytest.approx(law.E2 / E, rel=1e-12)  # bar 2→0 across them
    diag = law.directional_modulus(pts[[2]] - pts[[1]])[0]
    assert law.E2 < diag < law.E1 and axial[1] / ref[1] == pytest.approx(diag / E, rel=1e-12)
