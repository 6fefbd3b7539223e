"""Cantilever strip 0.2 × 0.05 m, ν = 0, clamped at x = 0 (vertices fixed, edge directors clamped),
under its own weight q = ρ t g: the tip deflection against beam theory qL⁴/(8D) (per unit width,
D = E t³/12), linear (flat-state Hessian), on grid and jittered meshes, error falling with refinement."""
from __future__ import annotations

import pytest

from tests.sim.shell.cases import energy_on, linear_deflection, mesh_of, plate_rigidity

L, W = 0.2, 0.05  # m
RHO, G = 800.0, 9.81  # kg/m³, m/s²
RESOLUTIONS = (8, 16, 32)
TOL = {"grid": 0.05, "jittered": 0.10}  # at 32 cells along the strip


def tip_deflection(kind: str, res: int) -> float:
    mesh = mesh_of(kind, L, W, res, seed=res)
    clamp = lambda p: p[:, 0] < 1e-9  # noqa: E731
    energy = energy_on(mesh, nu=0.0, clamp=clamp)
    q = RHO * energy.thickness[0] * G
    w = linear_deflection(energy, -q, clamp(mesh.rest))
    tip = mesh.rest[:, 0] > L - 1e-9
    return -w[tip].mean() / (q * L**4 / (8 * plate_rigidity(nu=0.0)))


@pytest.mark.parametrize("kind", ["grid", "jittered"])
def test_cantilever_tip_deflection_converges_to_beam_theory(kind):
    errors = [abs(tip_deflection(kind, res) - 1.0) for res in RESOLUTIONS]
    assert errors[-1] < TOL[kind], errors
    assert errors[0] > errors[1] > errors[2], errors
