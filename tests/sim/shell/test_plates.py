"""Linear Kirchhoff plates (flat-state Hessian): square plate a = 0.2 m, E 4 GPa, t 0.1 mm, ν 0.3,
uniform pressure as nodal forces by lumped area. Oracles: Timoshenko & Woinowsky-Krieger's centre
deflections 0.00406 q a⁴/D (simply supported) and 0.00126 q a⁴/D (clamped), and scikit-fem's Morley
element on the same triangles and load (the shell's linearization is Morley: they agree to round-off)."""
from __future__ import annotations

import numpy as np
import pytest

from tests.sim.shell.cases import energy_on, linear_deflection, mesh_of, morley_deflection, plate_rigidity

A, Q = 0.2, 1.0  # m, Pa
TIMOSHENKO = {False: 0.00406, True: 0.00126}  # w_centre D / (q a⁴): simply supported, clamped
RESOLUTIONS = (8, 16, 32)
TOL_MODERATE = 0.05  # at 32 cells per side (2048 triangles)
MORLEY_RTOL = 1e-7  # same discrete model: only the linear solves differ


def on_boundary(p):
    return (p[:, 0] < 1e-9) | (p[:, 0] > A - 1e-9) | (p[:, 1] < 1e-9) | (p[:, 1] > A - 1e-9)


def at_point(mesh, w: np.ndarray, p: np.ndarray) -> float:
    """w linearly interpolated at rest point p (the vertex value where p is a vertex)."""
    r, t = mesh.rest, mesh.tris
    a, b, c = r[t[:, 0]], r[t[:, 1]], r[t[:, 2]]
    det = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])
    l1 = ((p[0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (p[1] - a[:, 1])) / det
    l2 = ((b[:, 0] - a[:, 0]) * (p[1] - a[:, 1]) - (p[0] - a[:, 0]) * (b[:, 1] - a[:, 1])) / det
    lam = np.stack([1 - l1 - l2, l1, l2], axis=1)
    f = int(np.argmax(lam.min(axis=1)))  # the containing triangle
    return float(lam[f] @ w[t[f]])


def centre_deflection(mesh, clamped: bool) -> tuple[float, np.ndarray]:
    energy = energy_on(mesh, clamp=on_boundary if clamped else None)
    w = linear_deflection(energy, Q, on_boundary(mesh.rest))
    return at_point(mesh, w, np.array([A / 2, A / 2])), w


@pytest.mark.parametrize("kind", ["grid", "jittered"])
@pytest.mark.parametrize("clamped", [False, True])
def test_plate_centre_deflection_converges_to_timoshenko(clamped, kind):
    exact = TIMOSHENKO[clamped] * Q * A**4 / plate_rigidity()
    errors = []
    for res in RESOLUTIONS:
        mesh = mesh_of(kind, A, A, res, seed=res)
        w, _ = centre_deflection(mesh, clamped)
        errors.append(abs(w / exact - 1.0))
    assert errors[-1] < TOL_MODERATE, errors
    assert errors[0] > errors[1] > errors[2], errors


@pytest.mark.parametrize("kind", ["grid", "jittered"])
@pytest.mark.parametrize("clamped", [False, True])
def test_plate_matches_the_morley_element(clamped, kind):
    mesh = mesh_of(kind, A, A, 12, seed=3)
    _, w = centre_deflection(mesh, clamped)
    w_morley = morley_deflection(mesh, Q, clamped)
    assert np.abs(w - w_morley).max() <= MORLEY_RTOL * np.abs(w_morley).max()
