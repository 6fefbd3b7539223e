"""The shell's fracture criterion on the sheet's two faces (issue 14): σ = σ_m ∓ 6 M / t² against
the analytic surface stress of a rolled sheet, and, under in-plane loads only, the membrane
criterion's cracks (`[simulation] fracture_stress = "faces"` against `"membrane"`)."""
from __future__ import annotations

import numpy as np
import pytest

import pipeline.sim.shell.mechanics as mech
from pipeline import parse_scene
from pipeline.sim.stage import simulate
from tests.sim.shell.cases import T, cylinder, energy_on, mesh_of

E = 4.0e9
SIZE = 0.1  # m


def rolled_face_stress(res: int, radius: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(σ11 on face 0, on face 1, κ11) per interior face of a ν = 0 grid sheet rolled along x onto a
    cylinder of `radius` (positions prescribed, edge dofs relaxed)."""
    energy = energy_on(mesh_of("grid", SIZE, SIZE, res), nu=0.0)
    rest = energy.rest - SIZE / 2
    x = cylinder(rest, radius, 0.0)
    q = energy.initial_dofs(x)
    sigma = mech.face_stresses(energy, q, x, T)
    centre = rest[energy.tris].mean(axis=1)
    interior = np.all(np.abs(centre) < 0.3 * SIZE, axis=1)  # away from the free edges' relaxed rows
    kappa = energy.curvature(q)[:, 0]
    return sigma[0, interior, 0, 0], sigma[1, interior, 0, 0], kappa[interior]


def test_rolled_sheet_faces_carry_plus_minus_e_t_over_2r():
    """Pure bending (isometric roll, ν = 0): the faces differ from their mean by ∓E t / (2R) along
    the roll, the compressed one on the side the sheet curves towards (κ > 0 ↔ face 0); tolerance
    1 % at every resolution. Their mean is the membrane stress of the discrete roll: its chords are
    shorter than the arcs by h²/(24R²) (−10.4 MPa at 8 cells), so it falls like h² (ratio ≥ 3.5 per
    halving)."""
    radius = 0.05
    exact = E * T / (2 * radius)
    membrane = []
    for res in (8, 16, 32):
        top, bottom, kappa = rolled_face_stress(res, radius)
        assert np.all(kappa > 0)
        bend = 0.5 * (bottom - top)
        assert np.abs(bend / exact - 1).max() < 0.01, (res, bend.min(), bend.max(), exact)
        membrane.append(abs(0.5 * (bottom + top).mean()))
    h = SIZE / 8
    assert membrane[0] == pytest.approx(E * h**2 / (24 * radius**2), rel=0.05)
    assert membrane[0] / membrane[1] > 3.5 and membrane[1] / membrane[2] > 3.5, membrane


def _in_plane_tear() -> dict:
    """A 0.1 × 0.05 m sheet, static, no gravity, fixed at two bottom points and pulled apart in its
    plane at the top: it tears in a few steps."""
    return {
        "sheet": {"width": 0.1, "height": 0.05, "resolution": 14, "mesh": "grid"},
        "material": {"youngs_modulus": E, "poisson_ratio": 0.3, "thickness": T, "toughness": 0.2},
        "loads": {"fixed": [{"at": [0.035, 0.0]}, {"at": [0.065, 0.0]}],
                  "force": [{"at": [0.045, 0.05], "force": [-4.0, 0.0, 0.0], "radius": 0.008},
                            {"at": [0.055, 0.05], "force": [4.0, 0.0, 0.0], "radius": 0.008}]},
        "simulation": {"mechanics": "shell", "integrator": "static", "gravity": [0.0, 0.0, 0.0],
                       "steps": 4, "substeps": 1, "seed": 2},
    }


def _cracks(fracture_stress: str) -> list:
    doc = _in_plane_tear()
    doc["simulation"]["fracture_stress"] = fracture_stress
    steps = list(simulate(parse_scene(doc, f"in_plane_{fracture_stress}")))
    assert np.abs(steps[-1].state.x[:, 2]).max() < 1e-9  # in-plane loads keep the sheet flat (round-off)
    return [(s.index, [(b.node, b.eigenvalue, *b.direction) for b in s.report.breaks]) for s in steps]


def test_in_plane_loads_give_the_membrane_criterions_cracks():
    faces = _cracks("faces")
    assert sum(len(b) for _, b in faces) > 0  # it does tear

    membrane = _cracks("membrane")
    nodes = [[(k, [b[0] for b in breaks]) for k, breaks in run] for run in (membrane, faces)]
    assert nodes[0] == nodes[1]
    # eigenvalues (N) to 1e-6 relative; the unit directions to 1e-7 absolute: a component that is 0 in
    # exact arithmetic is round-off of the (zero) bending moment, measured up to 1.3e-8 on one machine
    ev = [[b[1] for _, br in run for b in br] for run in (membrane, faces)]
    np.testing.assert_allclose(ev[1], ev[0], rtol=1e-6)
    dirs = [[b[2:] for _, br in run for b in br] for run in (membrane, faces)]
    np.testing.assert_allclose(dirs[1], dirs[0], rtol=0, atol=1e-7)


def test_each_node_takes_the_face_with_the_larger_separation_eigenvalue():
    """On a bent and stretched sheet the faces differ; worse_face_fields gives every node the larger
    of the two faces' eigenvalues (each face's separation tensor computed on its own)."""
    from pipeline.sim.simulate import separation_fields

    energy = energy_on(mesh_of("jittered", SIZE, SIZE, 10, seed=1), nu=0.3)
    rest = energy.rest - SIZE / 2
    x = cylinder(rest, 0.04, 0.4) * np.array([1.002, 1.0, 1.0])  # rolled and stretched 0.2 % in x
    q = energy.initial_dofs(x)
    zeta, (lam, vec), _ = mech.worse_face_fields(energy, q, x, T)
    each = [separation_fields(energy.rest, energy.rest, energy.tris, s, T, (energy.grad, energy.area))[1][0]
            for s in mech.face_stresses(energy, q, x, T)]
    assert np.array_equal(lam, np.maximum(each[0], each[1]))
    assert (each[0] > each[1]).any() and (each[1] > each[0]).any()  # both faces win somewhere
    assert np.allclose(np.linalg.norm(vec, axis=1), 1.0)
