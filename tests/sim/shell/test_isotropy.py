"""Bending isotropy and anisotropy: an isotropic sheet rolled onto a cylinder (prescribed positions,
edge dofs relaxed) has a bending energy independent of the rolling direction on a jittered mesh and
converging to the continuum ½ D κ² A; an orthotropic sheet's energy follows its D (fibre vs cross)."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.sim.material import Orthotropic
from tests.sim.shell.cases import E, NU, cylinder, energy_on, mesh_of, plate_rigidity

SIZE = 0.1  # m square sheet
DIRECTIONS = np.linspace(0.0, np.pi, 7)[:-1]
ISOTROPY_TOL = 0.03  # max/min − 1 over directions (measured 1.7 % at 16, 0.7 % at 32 cells)


def bending_energy(energy, radius: float, angle: float) -> float:
    rest = energy.rest - SIZE / 2
    q = energy.initial_dofs(cylinder(rest, radius, angle))
    return energy.evaluate(q, 0).parts["bending"]


@pytest.mark.parametrize("radius", [0.1, 0.03])  # 1 rad and 3.3 rad of turning across the sheet
def test_cylinder_bending_energy_is_independent_of_direction(radius):
    energy = energy_on(mesh_of("jittered", SIZE, SIZE, 16, seed=3))
    values = np.array([bending_energy(energy, radius, a) for a in DIRECTIONS])
    assert values.max() / values.min() - 1.0 < ISOTROPY_TOL, values


def test_cylinder_bending_energy_converges_to_the_continuum():
    exact = 0.5 * plate_rigidity() / 0.05**2 * SIZE**2
    errors = [abs(bending_energy(energy_on(mesh_of("jittered", SIZE, SIZE, res, seed=3)), 0.05, 0.3) / exact - 1)
              for res in (8, 16, 32)]
    assert errors[-1] < 0.05, errors  # O(h): the free edges' directors relax the boundary row
    assert errors[0] > errors[1] > errors[2], errors


def test_orthotropic_cylinder_energy_follows_the_bending_stiffness():
    law = Orthotropic(E1=2 * E, E2=E / 2, nu12=NU * 2, nu21=NU / 2, G12=E / (2 * (1 + NU)), angle=0.0)
    D = law.matrix()
    energy = energy_on(mesh_of("jittered", SIZE, SIZE, 16, seed=3), D=D)
    along, across = bending_energy(energy, 0.1, 0.0), bending_energy(energy, 0.1, np.pi / 2)
    # the prescribed cylinder has K = κ d dᵀ: continuum energy ½ D_b,11 κ² A along the fibre and
    # ½ D_b,22 κ² A across (measured ratio 3.91 at 16 cells, 3.96 at 32, against 4)
    expected = D[0, 0] / D[1, 1]
    ratio = along / across
    assert abs(ratio / expected - 1.0) < 0.05, (ratio, expected)
    assert ratio > 3.0  # far from isotropic: the test can tell the directions apart

