"""Fracture beyond the paper: fibre-directed cracks, mesh convergence of the length-scaled
criterion, load curves, moving grips, several breaks per step, formation; the defaults are the
paper's method bit for bit."""
from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.sim import convergence as cv
from pipeline.sim import simulate as sim
from pipeline.sim.fracture import select_break, select_breaks, toughness_principal
from pipeline.sim.mesh import mesh_problems
from pipeline.sim.stage import Step, simulate, step_files
from tests.conftest import run_steps, scene_with


def crack_axis_angle(state, fibre_deg: float) -> float:
    """Angle (deg, 0–90) between the length-weighted mean axis of all crack segments (rest space)
    and the fibre direction; axial mean through the doubled angle."""
    z = 0j
    for poly in cv.crack_polylines(state):
        d = np.diff(poly, axis=0)
        z += np.sum(np.hypot(d[:, 0], d[:, 1]) * np.exp(2j * np.arctan2(d[:, 1], d[:, 0])))
    axis = math.degrees(np.angle(z)) / 2.0
    diff = abs((axis - fibre_deg + 90.0) % 180.0 - 90.0)
    return diff


# --- the paper's method stays the default ---------------------------------------------------------

def test_formation_zero_and_stiffness_ratio_one_reproduce_the_isotropic_result_bit_for_bit():
    plain = scene_with()
    explicit = scene_with(material={"stiffness_ratio": 1.0, "fibre_angle": 30.0, "formation_amplitude": 0.0,
                                    "formation_length": 0.02, "toughness_ratio": 1.0, "criterion": "paper"},
                          simulation={"max_breaks_per_step": 1}, name="t2")
    a, ra = run_steps(plain, 12)
    b, rb = run_steps(explicit, 12)
    assert any(r.broken for r in ra)
    for x, y in zip(ra, rb):
        assert (x.broken is None) == (y.broken is None)
        assert x.zeta_max.tobytes() == y.zeta_max.tobytes() and x.sigma_max.tobytes() == y.sigma_max.tobytes()
    assert a.mesh.pos.tobytes() == b.mesh.pos.tobytes() and a.mesh.tris.tobytes() == b.mesh.tris.tobytes()
    fa = step_files(plain, Step(12, a, ra[-1], {}))
    fb = step_files(explicit, Step(12, b, rb[-1], {}))
    assert fa["step_0012.ply"] == fb["step_0012.ply"]


def test_isotropic_toughness_law_is_the_papers_eigenvalue():
    rng = np.random.default_rng(2)
    a = rng.normal(size=(50, 2, 2))
    zeta = a + np.transpose(a, (0, 2, 1))
    tau = np.full(50, 0.7)
    mu, normal = toughness_principal(zeta, tau, tau, np.array([math.cos(0.4), math.sin(0.4)]))
    lam = np.linalg.eigvalsh(zeta)[:, 1]
    np.testing.assert_allclose(mu * 0.7, lam, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(np.einsum("ki,kij,kj->k", normal, zeta, normal), lam, rtol=1e-10, atol=1e-12)
    brk = select_break(zeta, 0.7)
    (one,) = select_breaks(zeta, tau, tau, np.array([1.0, 0.0]), rng.normal(size=(50, 2)), np.zeros(50), 1)
    assert one.node == brk.node and one.eigenvalue == pytest.approx(brk.eigenvalue)
    assert abs(one.direction @ brk.direction) == pytest.approx(1.0)


def test_low_toughness_along_the_fibres_turns_the_opening_normal_across_them():
    zeta = np.array([[[1.0, 0.0], [0.0, 0.9]]])  # opens most along x
    fibre = np.array([1.0, 0.0])  # an x-normal crack cuts the fibres; a y-normal one runs along them
    mu, n = toughness_principal(zeta, np.array([0.5]), np.array([2.0]), fibre)
    assert abs(n[0, 1]) > 0.99  # the crack opens along y, i.e. runs along the fibres
    assert mu[0] == pytest.approx(0.9 / 0.5)


# --- anisotropy --------------------------------------------------------------------------------

def test_sheet_pulled_at_45_degrees_to_the_fibres_tears_closer_to_them():
    """The default set-up pulls along x; isotropic sheets tear across the pull (along y), 45° from
    fibres at 45°. Fibres (stiffer and easier to split along) pull the crack towards them."""
    iso, aniso = [], []
    for seed in range(4):
        base = scene_with(sheet={"mesh": "jittered"}, simulation={"seed": seed})
        for out, mat in ((iso, {"fibre_angle": 45.0}),
                         (aniso, {"fibre_angle": 45.0, "stiffness_ratio": 2.0, "toughness_ratio": 3.0})):
            state, _ = run_steps(scene_with(base, material=mat), 25)
            assert state.cracks
            out.append(crack_axis_angle(state, 45.0))
    assert np.mean(iso) > np.mean(aniso) + 10.0, (iso, aniso)


# --- mesh convergence ----------------------------------------------------------------------------

@pytest.mark.slow
def test_length_scaled_crack_paths_converge_under_refinement():
    """The default scene (loads spread over 1 cm, jittered meshes of ≈1k, 4k, 15k nodes): the
    Hausdorff distance between the crack paths of successive resolutions decreases."""
    paths = cv.crack_paths((36, 72, 144), "length_scaled")
    assert all(paths)
    d = cv.successive_distances(paths)
    assert d[1] < d[0], d


def test_paper_criterion_depends_on_the_element_size():
    """τ in newtons against ζ ∝ h: the sheet that tears at the default size does not tear when refined."""
    coarse, fine = cv.crack_paths((24, 48), "paper")
    assert coarse and not fine


# --- loads over time -----------------------------------------------------------------------------

def test_ramped_load_breaks_nothing_until_it_is_large_enough():
    full = scene_with()
    _, (first, *_) = run_steps(full, 1)
    tau = full.material.toughness
    threshold = tau / first.zeta_max.max()  # ζ is linear in the load on the unbroken sheet
    ramped = [dict(f, keys=[[0, 0.0], [20, 1.0]]) for f in full.document()["loads"]["force"]]  # every force
    ramp = scene_with(full, loads={"force": ramped}, name="ramp")
    _, reports = run_steps(ramp, 20)
    first_break = next(r.step for r in reports if r.broken)
    scale = lambda k: k / 20.0  # noqa: E731
    assert all(r.broken is None for r in reports if scale(r.step) < 0.95 * threshold)
    assert scale(first_break) < 1.1 * threshold + 0.05
    assert threshold < 0.9  # the ramp did delay the first break


def test_moving_grips_tear_the_sheet_like_forces():
    scene = scene_with(loads={"force": None,  # the two forces become grips where they pulled
                              "grip": [{"at": [0.136, 0.210], "displacement": [-2.0e-4, 0.0]},
                                       {"at": [0.161, 0.210], "displacement": [2.0e-4, 0.0],
                                        "keys": [[0, 1.0], [100, 1.0]]}]}, name="grip")
    state0 = next(simulate(scene)).state
    g = np.flatnonzero(state0.grip >= 0)
    state, reports = run_steps(scene, 15)
    assert any(r.broken for r in reports)
    moved = state.mesh.pos[g] - state0.mesh.pos[g]  # the grips moved by 15 × their displacement
    np.testing.assert_allclose(np.abs(moved[:, 0]), 15 * 2.0e-4, rtol=1e-9)
    assert mesh_problems(state.mesh) == []


def test_several_far_apart_nodes_break_in_one_step():
    low = scene_with(material={"toughness": 2.0})
    scene = scene_with(low, simulation={"max_breaks_per_step": 4})
    state, reports = run_steps(scene, 6)
    multi = [r for r in reports if len(r.breaks) > 1]
    assert multi
    h = sim.local_element_size(next(simulate(scene)).state.mesh).max()
    for r in multi:
        rest = state.mesh.rest[[b.node for b in r.breaks]]
        d = np.linalg.norm(rest[:, None] - rest[None], axis=-1)[np.triu_indices(len(rest), 1)]
        assert d.min() > 2.9 * h * 0.5  # no two share a star
    assert mesh_problems(state.mesh) == []
    one, _ = run_steps(low, 6)
    assert sum(len(c.groups) for c in state.cracks) > sum(len(c.groups) for c in one.cracks)


def test_formation_changes_the_tear_and_is_seeded():
    formation = {"formation_amplitude": 0.5, "formation_length": 0.02}
    a, _ = run_steps(scene_with(material=formation), 15)
    b, _ = run_steps(scene_with(material=formation, name="again"), 15)
    plain, _ = run_steps(scene_with(), 15)
    assert a.mesh.pos.tobytes() == b.mesh.pos.tobytes()
    assert a.mesh.pos.shape != plain.mesh.pos.shape or not np.array_equal(a.mesh.pos, plain.mesh.pos)
