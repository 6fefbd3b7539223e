"""Rigid motions: the rest sheet lifted to 3D and moved rigidly has zero energy and zero force
(membrane and bending), and a bent state moved rigidly keeps its energy with rotated forces."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.sim.shell.energy import ShellEnergy
from tests.sim.shell.cases import cylinder, energy_on, lifted, mesh_of, random_rotation

# Energy scale: the membrane energy of a 1e-3 strain (E t A ε²/2 ~ 1e-3 J here); the bending
# energy scale of a 1/R = 10 1/m curvature (D κ² A / 2 ~ 2e-5 J). Round-off of a rigid motion is
# ~1e-16 relative in positions, so energies below 1e-20 J and forces below 1e-9 of the scale are zero.
ZERO_ENERGY = 1e-20  # J
ZERO_FORCE = 1e-9  # relative to the force of the reference strain / curvature


@pytest.mark.parametrize("kind", ["grid", "jittered"])
def test_rigid_motion_of_the_rest_sheet_has_zero_energy_and_force(kind):
    mesh = mesh_of(kind, 0.1, 0.06, 8, seed=1)
    energy = energy_on(mesh, clamp=lambda p: p[:, 0] < 1e-9)
    rng = np.random.default_rng(42)
    R, t = random_rotation(rng), rng.normal(size=3)
    x = lifted(mesh.rest) @ R.T + t
    directors = np.tile(R[:, 2], (energy.n_edges, 1))  # a clamp moved with the sheet
    energy = ShellEnergy(mesh.rest, mesh.tris, energy.D, energy.thickness, energy.clamped, directors)
    ev = energy.evaluate(energy.initial_dofs(x, relax=False), 1)
    reference = energy.evaluate(energy.initial_dofs(cylinder(mesh.rest - mesh.rest.mean(0), 0.1, 0.3)), 1)
    assert ev.parts["membrane"] < ZERO_ENERGY and ev.parts["bending"] < ZERO_ENERGY
    assert np.abs(ev.grad).max() < ZERO_FORCE * np.abs(reference.grad).max()
    assert reference.parts["bending"] > 1e-6  # the reference is not itself zero


def test_rigid_motion_of_a_bent_state_keeps_energy_and_rotates_forces():
    mesh = mesh_of("jittered", 0.1, 0.06, 8, seed=3)
    energy = energy_on(mesh)
    rest = mesh.rest - mesh.rest.mean(0)
    x = cylinder(rest, 0.05, 0.4) + 1e-4 * np.sin(40 * rest[:, :1])  # bent and stretched
    q = energy.initial_dofs(x)
    rng = np.random.default_rng(9)
    R, t = random_rotation(rng), rng.normal(size=3)
    q2 = q.copy()
    q2[:3 * energy.n_vertices] = (x @ R.T + t).ravel()
    a, b = energy.evaluate(q, 1), energy.evaluate(q2, 1)
    for part in ("membrane", "bending"):
        assert abs(b.parts[part] - a.parts[part]) <= 1e-10 * a.parts[part]
    k = 3 * energy.n_vertices
    np.testing.assert_allclose(b.grad[:k].reshape(-1, 3), a.grad[:k].reshape(-1, 3) @ R.T,
                               atol=1e-9 * np.abs(a.grad).max())
    np.testing.assert_allclose(b.grad[k:], a.grad[k:], atol=1e-9 * np.abs(a.grad).max())
