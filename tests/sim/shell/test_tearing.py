"""Tearing the shell by energy (`[material] fracture_energy`) and the spring grips it is tested with
(`[[loads.grip]] stiffness`), each against an answer computed apart from the code:

- a sheet hung from a spring grip over all of it translates by its weight / k, uniformly (each node's
  spring share equals its weight share), and the grip's reaction is the weight;
- the trouser tear test: a slit strip whose legs are pulled apart out of plane tears along the slit's
  line at the steady force F = Γ t / 2 (the energy balance of 180° legs: a crack length da needs the
  grips to move apart by 2 da), within 20 %, and that force converges under refinement;
- the key errors name the key.
"""
from __future__ import annotations

import numpy as np
import pytest

from pipeline import load_scene, parse_scene
from pipeline.scene import SceneError
from pipeline.sim.stage import simulate
from tests.conftest import ROOT, simulated

E, NU, T, RHO, G = 4.0e9, 0.3, 1.0e-4, 800.0, 9.81


def test_a_sheet_on_a_spring_grip_sinks_by_its_weight_over_k():
    """Static, gravity −z, one spring grip (k = 2 N/m) over the whole 4 × 2 cm sheet: weight
    M g = ρ t A g = 6.28e-4 N, so every node sinks by M g / k = 0.314 mm and the sheet stays flat
    (no strain: the membrane and bending energies stay ~0); the reaction is (0, 0, M g); the springs
    hold ½ k (M g / k)². Tolerances: 1e-6 relative (Newton stops at 1e-9 m updates)."""
    k, w, h = 2.0, 0.04, 0.02
    scene = parse_scene({
        "sheet": {"width": w, "height": h, "resolution": 8},
        "material": {"youngs_modulus": E, "poisson_ratio": NU, "thickness": T, "density": RHO},
        "loads": {"grip": [{"box": [[0.0, 0.0], [w, h]], "path": [[0, 0, 0, 0]], "stiffness": k}]},
        "simulation": {"mechanics": "shell", "integrator": "static", "steps": 1, "substeps": 1,
                       "newton_tolerance": 1e-9},
    }, "spring_hang")
    last = list(simulate(scene))[-1]
    weight = RHO * T * w * h * G
    sink = weight / k
    np.testing.assert_allclose(last.state.x[:, 2], -sink, rtol=1e-6)
    np.testing.assert_allclose(last.state.x[:, :2], last.state.mesh.rest, atol=1e-12)
    (grip,) = [x["reaction"] for x in last.report.loads if x["kind"] == "grip"]
    np.testing.assert_allclose(grip, [0.0, 0.0, weight], rtol=1e-6, atol=1e-12)
    assert last.report.energy["springs"] == pytest.approx(0.5 * k * sink**2, rel=1e-6)
    assert last.report.energy["membrane"] < 1e-12 * weight * sink


def _trouser(resolution: int, refine_steps: bool = False):
    """scenes/trouser_test.toml at `resolution` (grid: the slit lies on a grid line when the strip's
    0.4 × resolution cells across are even), simulated once per test session (tests.conftest.
    simulated: resolution 30 is the shipped scene, which the runaway check reads too). refine_steps:
    the grips' path in proportionally more steps too (resolution / 30 times the scene's: the same
    grip travel per element size). Returns (element size h (m) along the strip, scene, steps)."""
    scene = load_scene(ROOT / "scenes" / "trouser_test.toml")
    if scene.sheet.resolution != resolution:
        changes = {"sheet": {"resolution": resolution}}
        if refine_steps:
            changes.update(_in_steps(scene, round(scene.simulation.steps * resolution / scene.sheet.resolution)))
        scene = scene.replace(changes)
    return scene.sheet.height / resolution, scene, simulated(scene)


def _in_steps(scene, steps: int) -> dict:
    """Scene changes that play the grips' paths (whose times are steps) in `steps` steps instead of
    the scene's: every path time scaled by steps / scene steps."""
    scale = steps / scene.simulation.steps
    grips = [dict(g, path=[[p[0] * scale, *p[1:]] for p in g["path"]]) for g in scene.document()["loads"]["grip"]]
    return {"loads": {"grip": grips}, "simulation": {"steps": steps}}


def _tear_numbers(scene, steps) -> dict:
    """The tear's growth beyond the slit (m), the largest distance of a crack point from the slit's
    line (m), the steady force (N: the mean grip force |Fz| over the steps from the first kept break
    on, the force each step starts its trials at) and the predicted Γ t / 2."""
    mat = scene.material
    first = next(s.index for s in steps if any(t["kept"] for t in s.report.tear))
    force = [abs(s.report.loads[0]["reaction"][2]) for s in steps[first:]]
    mesh = steps[-1].state.mesh
    points = np.array([mesh.rest_of(g) for c in steps[-1].state.cracks for g in c.groups])
    slit = scene.sheet.cuts[0].points
    return {"growth": sum(c.s[-1] - c.s[0] for c in steps[-1].state.cracks) - abs(slit[1][1] - slit[0][1]),
            "off_line": float(np.abs(points[:, 0] - slit[0][0]).max()),
            "plateau": float(np.mean(force)), "predicted": mat.fracture_energy * mat.thickness / 2.0}


@pytest.mark.slow
def test_trouser_tear_runs_along_the_slit_at_gamma_t_over_2():
    """Resolution 30 (h = 2.7 mm): the tear grows more than 2 cm, no crack point leaves the slit's
    line by more than one element (on the grid it stays on it), and the steady force is within 20 %
    of Γ t / 2 = 0.5 N (measured +12.3 %; +13.4 % before Newton's mixed iterations)."""
    h, scene, steps = _trouser(30)
    t = _tear_numbers(scene, steps)
    assert t["growth"] > 0.02
    assert t["off_line"] <= h
    assert t["plateau"] == pytest.approx(t["predicted"], rel=0.2)


@pytest.mark.slow
def test_each_kept_break_released_what_it_needs():
    """Every trial's `needed` is Γ t ℓ (an isotropic, uniform sheet: Γ(n) = Γ; a lookahead's second
    record adds the first's); every kept break released at least that, alone or, when it fell short,
    together with the kept break after it (the lookahead pair, whose second record holds the pair's
    totals). The first break, from the slit's tip, releases the trouser balance's 2 F ℓ (the grips'
    springs lengthen by ℓ each at the force F) to within 12 % (measured 0.978 at this resolution)."""
    _, scene, steps = _trouser(30)
    mat = scene.material
    kept = []
    for s in steps[1:]:  # step 0 is the unloaded sheet: no loads, no trials
        force = abs(s.report.loads[0]["reaction"][2])
        for t in s.report.tear:
            own = mat.fracture_energy * mat.thickness * t["length"]
            assert t["needed"] >= own * (1 - 1e-12)
            if t["kept"]:
                kept.append((t, force))
    assert len(kept) >= 5
    first, force = kept[0]
    assert 0.88 <= first["released"] / (2.0 * force * first["length"]) <= 1.0
    i = 0
    while i < len(kept):  # loops over the kept breaks (tens)
        t = kept[i][0]
        if t["released"] < t["needed"]:
            pair = kept[i + 1][0]
            assert pair["needed"] > t["needed"] and pair["released"] >= pair["needed"]
            i += 2
        else:
            i += 1


@pytest.mark.slow
def test_trouser_force_converges_under_refinement():
    """Resolutions 20, 30, 40 (h = 4, 2.7, 2 mm), the grips' path in 27, 40, 53 steps (the same
    grip travel per element size: a break is kept in the first frame whose trial releases enough, so
    the force overshoots the threshold by up to one frame's rise, about 8 % of it per frame here, an
    error of the load step that refining h alone does not remove; with 40 steps at every resolution
    the errors were +10.3, +12.4, +11.7 % before Newton's chord endgame): every run stays on the slit's line, and the steady force's
    error against Γ t / 2 falls with every refinement, fitted as a rate in h. Measured: +16.6, +12.3,
    +8.9 %, rate 0.89; as e = e∞ + c h, e∞ = 1.7 % and c = 3.8 %/mm (+16.6, +13.4, +9.5 %, rate 0.79
    before Newton's mixed iterations). At resolution 20 one crack point
    ends one element (4 mm) off the line, near the strip's end (2.5 mm before the chord endgame)."""
    errors, sizes = [], []
    for resolution in (20, 30, 40):
        h, scene, steps = _trouser(resolution, refine_steps=True)
        t = _tear_numbers(scene, steps)
        assert t["off_line"] <= h
        errors.append(t["plateau"] / t["predicted"] - 1.0)
        sizes.append(h)
    assert all(e > 0 for e in errors)  # from above: a break only happens once it releases enough
    assert errors[0] > errors[1] > errors[2], f"errors {errors} at h {sizes}"
    rate = np.polyfit(np.log(sizes), np.log(errors), 1)[0]
    assert rate > 0.2, f"errors {errors} at h {sizes}: rate {rate:.2f}"


def test_scene_errors_name_the_new_keys():
    paper = {"sheet": {"resolution": 4}, "loads": {"fixed": [{"at": [0.0, 0.0]}, {"at": [0.297, 0.0]}]}}
    with pytest.raises(SceneError, match=r"\[material\]\.fracture_energy"):
        parse_scene({**paper, "material": {"fracture_energy": 1e4}}, "x")
    grip = {"at": [0.1, 0.1], "displacement": [0.0, 0.001], "stiffness": 5.0}
    with pytest.raises(SceneError, match=r"\[\[loads.grip\]\]\[1\]\.stiffness"):
        parse_scene({**paper, "loads": {"fixed": [{"at": [0.0, 0.0]}], "grip": [grip]}}, "x")
    shell = {"simulation": {"mechanics": "shell"}}
    with pytest.raises(SceneError, match=r"\[\[loads.grip\]\]\[1\]\.stiffness = -5.0, expected > 0"):
        parse_scene({**shell, "loads": {"grip": [{**grip, "stiffness": -5}]}}, "x")
    with pytest.raises(SceneError, match=r"\[material\]\.fracture_energy = 0.0, expected Γ > 0"):
        parse_scene({**shell, "material": {"fracture_energy": 0}}, "x")


# --- a torn sheet with contact, step by step, on any thread count -----------------------------------

def _small_hand_tear():
    """scenes/hand_tear.toml shrunk for the per-step checks: resolution 12 (192 triangles), the hands'
    whole motion in 6 frames instead of 24, contact on, at most 4 breaks a frame: the crack runs from
    the slit in frames 4–6."""
    scene = load_scene(ROOT / "scenes" / "hand_tear.toml")
    changes = _in_steps(scene, 6)
    changes["sheet"] = {"resolution": 12}
    changes["simulation"].update(contact=True, max_breaks_per_step=4)
    return scene.replace(changes, name="hand_tear_small")


def _assert_same_steps(runs_a: list, runs_b: list):
    """Two runs of one scene gave the same bytes: at every step the same tear records (every trial's
    node, direction, release, need and iterations), positions, edge dofs and triangles."""
    assert len(runs_a) == len(runs_b)
    for a, b in zip(runs_a, runs_b):
        assert a.report.tear == b.report.tear, a.index
        assert a.state.x.tobytes() == b.state.x.tobytes(), a.index
        assert a.state.phi.tobytes() == b.state.phi.tobytes(), a.index
        assert a.state.mesh.tris.tobytes() == b.state.mesh.tris.tobytes(), a.index


@pytest.mark.slow
def test_sparing_the_finalists_relaxation_changes_no_break(monkeypatch):
    """SCREEN_FLOOR spares the finalists' relaxation where the best screened trial is too far from
    breaking. The shrunk hand_tear with every finalist relaxed (SCREEN_FLOOR = 0) must give the
    same breaks and the same positions, to the byte, at every step (a spared frame keeps its sheet
    uncut either way), and the default must have spared some (fewer relaxation iterations)."""
    from pipeline.sim.shell import mechanics as shell

    spared = simulated(_small_hand_tear())
    monkeypatch.setattr(shell, "SCREEN_FLOOR", 0.0)
    relaxed = list(simulate(_small_hand_tear()))
    assert len(spared) == len(relaxed)
    for a, b in zip(spared, relaxed):
        assert [(x.node, x.direction.tolist()) for x in a.report.breaks] == \
               [(x.node, x.direction.tolist()) for x in b.report.breaks], a.index
        assert np.array_equal(a.state.x, b.state.x), a.index
    assert sum(len(s.report.breaks) for s in spared) >= 2
    iterations = [sum(t["iterations"] for s in run for t in s.report.tear) for run in (spared, relaxed)]
    assert iterations[0] < iterations[1], iterations


def test_the_hopeless_rule_stops_only_where_the_tail_cannot_reach_the_target():
    """HopelessBelow: potentials −1, −1.5, −1.75, … (each decrease half the one before) with 10
    iterations left. Against a target of −10 the estimate (the potential − 4 × 10 × the largest of
    the last 3 decreases) is −41.75, −21.875, −11.94 and then −6.97, above the target: the rule stops
    at the sixth step. A target of −1.99, which the tail reaches, is never given up."""
    from pipeline.sim.shell.mechanics import HOPELESS_SAFETY, HOPELESS_WINDOW, HopelessBelow

    assert (HOPELESS_SAFETY, HOPELESS_WINDOW) == (4.0, 3)
    values = [-(2.0 - 2.0 ** -k) for k in range(0, 12)]  # −1, −1.5, −1.75, …
    far = HopelessBelow(target=-10.0, start=0.0).rule()
    answers = [far(v, 10) for v in values]
    assert answers[:HOPELESS_WINDOW] == [False] * HOPELESS_WINDOW  # too few decreases to judge
    first = answers.index(True)
    assert first == 5, answers
    near = HopelessBelow(target=-1.99, start=0.0).rule()
    assert not any(near(v, 10) for v in values)
    # no iterations left: nothing more can come, so any target below the potential is out of reach
    assert HopelessBelow(target=-1.0, start=0.0).rule()(-0.5, 0) is False  # fewer than the window
    done = HopelessBelow(target=-1.0, start=0.0).rule()
    assert [done(v, 0) for v in (-0.1, -0.2, -0.3)] == [False, False, True]


def test_newton_ends_unconverged_where_its_stop_rule_says_so():
    """minimize's `stop`: called after each accepted step with Φ and the iterations left; True ends
    Newton there (`stopped`, not converged), and Φ there is what a fresh evaluation gives."""
    from pipeline.sim.mesh import grid_mesh
    from pipeline.sim.fem import plane_stress_matrix
    from pipeline.sim.shell.energy import ShellEnergy
    from pipeline.sim.shell.newton import Factorizer, minimize, objective

    mesh = grid_mesh(0.1, 0.1, 6)
    energy = ShellEnergy(mesh.rest, mesh.tris, plane_stress_matrix(4e9, 0.3), 1e-4)
    x = np.column_stack([mesh.rest, np.zeros(len(mesh.rest))])
    clamped = (mesh.rest[:, 0] < 1e-9) | (mesh.rest[:, 0] > 0.1 - 1e-9)  # held at both ends
    free = np.concatenate([np.repeat(~clamped, 3), np.ones(energy.n_edges, bool)])
    f = np.zeros(3 * len(x))
    f[2::3] = -1e-3 * ~clamped  # a downward pull on the free nodes: Newton converges in 6 iterations
    q0 = np.concatenate([x.ravel(), np.zeros(energy.n_edges)])
    seen = []

    def stop(value, remaining):
        seen.append((value, remaining))
        return len(seen) == 2

    size = float(np.sqrt(2.0 * energy.area.mean()))
    full = minimize(energy, q0, free, f, None, 1e-9, 30, size, Factorizer())
    cut = minimize(energy, q0, free, f, None, 1e-9, 30, size, Factorizer(), stop=stop)
    assert full.converged and not full.stopped and full.iterations > 3
    assert cut.stopped and not cut.converged and cut.iterations == 2
    assert [r for _, r in seen] == [59, 58]  # 2 × 30 − the iterations taken
    assert seen[0][0] > seen[1][0] == cut.value > full.value
    assert cut.value == objective(energy, cut.q, f, None, 0)[0]


@pytest.mark.slow
def test_stopping_hopeless_finalists_changes_no_break(monkeypatch):
    """HopelessBelow ends a finalist's relaxation where it cannot reach the lookahead's floor. The
    shrunk hand_tear with no finalist stopped (HOPELESS_SAFETY = ∞) must give the same breaks, the
    same positions and triangles, to the byte, at every step; the default must have stopped some
    (marked in their records, with fewer relaxation iterations), and no stopped trial released what
    it needs."""
    from pipeline.sim.shell import mechanics as shell

    stopping = list(simulate(_small_hand_tear()))
    monkeypatch.setattr(shell, "HOPELESS_SAFETY", float("inf"))
    full = list(simulate(_small_hand_tear()))
    assert len(stopping) == len(full)
    for a, b in zip(stopping, full):
        assert [(x.node, x.direction.tolist()) for x in a.report.breaks] == \
               [(x.node, x.direction.tolist()) for x in b.report.breaks], a.index
        assert a.state.x.tobytes() == b.state.x.tobytes(), a.index
        assert a.state.mesh.tris.tobytes() == b.state.mesh.tris.tobytes(), a.index
    stopped = [t for s in stopping for t in s.report.tear if t["stopped"]]
    assert stopped and not any(t["stopped"] for s in full for t in s.report.tear)
    # below the lookahead's floor (a first break) or the pair's whole need (a lookahead's second)
    assert all(t["released"] < t["needed"] and not t["kept"] for t in stopped)
    iterations = [sum(t["iterations"] for s in run for t in s.report.tear) for run in (stopping, full)]
    assert iterations[0] < iterations[1], iterations
    assert sum(len(s.report.breaks) for s in stopping) >= 2


@pytest.mark.slow
def test_bdf2_carries_the_substep_before_through_every_break():
    """`integrator = "bdf2"` on the shrunk hand_tear: it tears (at least two kept breaks), every
    substep converges, and after every step the substep before (positions and velocities, BDF2's
    history) has a row for every vertex of the torn sheet, finite, as x and v have."""
    steps = list(simulate(_small_hand_tear().replace({"simulation": {"integrator": "bdf2"}})))
    assert sum(len(s.report.breaks) for s in steps) >= 2
    assert all(x["converged"] for s in steps[1:] for x in s.report.newton)
    for s in steps[1:]:
        st = s.state
        assert st.x_prev.shape == st.v_prev.shape == st.x.shape, s.index
        assert np.isfinite(st.x_prev).all() and np.isfinite(st.v_prev).all(), s.index


@pytest.mark.slow
def test_the_kept_analyses_and_cut_sheets_change_no_byte(monkeypatch):
    """The trial breaks of a frame without a break recur in the next frame, and their analyses,
    energies and contact meshes are kept (newton.Analyses, mechanics.Rebuilds). The shrunk hand_tear
    with nothing kept (KEPT = 0) must give the same breaks, positions and triangles at every step, to
    the byte (and the same tear records and edge dofs), and the default run must have reused
    some. On one trial worker: forked workers' analyses die with them (pipeline.sim.shell.workers),
    so only the serial path reuses them."""
    from pipeline.cores import WORKERS_ENV_VAR
    from pipeline.sim.shell import mechanics as shell
    from pipeline.sim.shell import newton

    monkeypatch.setenv(WORKERS_ENV_VAR, "1")
    kept = list(simulate(_small_hand_tear()))
    last = kept[-1].state
    assert last.rebuilds.hits > 0 and last.factorizer.analyses.hits > 0
    monkeypatch.setattr(shell.Rebuilds, "KEPT", 0)
    monkeypatch.setattr(newton.Analyses, "KEPT", 0)
    fresh = list(simulate(_small_hand_tear()))
    assert fresh[-1].state.rebuilds.hits == 0 and fresh[-1].state.factorizer.analyses.hits == 0
    assert sum(len(s.report.breaks) for s in kept) >= 2
    _assert_same_steps(kept, fresh)
    for a, b in zip(kept, fresh):
        assert [(x.node, x.direction.tolist()) for x in a.report.breaks] == \
               [(x.node, x.direction.tolist()) for x in b.report.breaks], a.index


@pytest.mark.slow
def test_the_trial_workers_change_no_byte(monkeypatch):
    """The shrunk hand_tear with its trial breaks relaxed on two worker processes
    (pipeline.sim.shell.workers) and on none: the same breaks, the same tear records (every trial's
    release and iterations) and the same positions and triangles at every step, to the byte; the
    two-worker run did fork, and the stage analysed the patterns of recurring trials for the
    workers (`mechanics._prime_recurring`): a cut sheet relaxed on workers before had its patterns
    analysed in the stage, and in a later round its worker analysed none."""
    from pipeline.cores import WORKERS_ENV_VAR
    from pipeline.sim.shell import mechanics as shell
    from pipeline.sim.shell import workers

    forks, rounds = [], []

    def counted(fn, items, n):
        results, forked = workers.forked_map(fn, items, n)
        forks.append(forked)
        return results, forked

    prime = shell._prime_recurring

    def recorded(trials, patterns):  # per trial: relaxed on workers before, patterns its worker analysed
        rounds.extend((t.state.energy in t.state.rebuilds.relaxed_on_workers, len(p)) for t, p in zip(trials, patterns))
        prime(trials, patterns)

    monkeypatch.setattr(shell, "forked_map", counted)
    monkeypatch.setattr(shell, "_prime_recurring", recorded)
    runs = {}
    for n in (1, 2):
        monkeypatch.setenv(WORKERS_ENV_VAR, str(n))
        forks.clear()
        runs[n] = list(simulate(_small_hand_tear()))
        assert any(forks) == (n > 1), n
    assert sum(len(s.report.breaks) for s in runs[1]) >= 2
    _assert_same_steps(runs[1], runs[2])
    assert (True, 0) in rounds  # a recurring trial whose worker inherited the stage's analysis
    assert any(seen and built > 0 for seen, built in rounds)  # primed: analysed in the stage


@pytest.mark.slow
def test_frames_solved_ahead_change_no_byte(monkeypatch):
    """On two trial workers each frame's substeps are solved in a forked process while the frame
    before runs its tear loop (pipeline.sim.shell.ahead), and taken where that frame kept no break.
    The shrunk hand_tear with and without: the same tear records, positions, edge dofs and
    triangles at every step, to the byte, and the same Newton records, reactions and energies; the
    run ahead took some frames' substeps from the process, and stopped the process after a frame
    that broke (and recomputed those substeps). Where no process can be started, or one dies, the
    step solves its substeps itself: the same bytes again."""
    import multiprocessing

    from pipeline.cores import WORKERS_ENV_VAR
    from pipeline.sim.shell import mechanics as shell

    monkeypatch.setenv(WORKERS_ENV_VAR, "2")
    taken, cancelled = [], []
    take, cancel = shell.Ahead.take, shell.Ahead.cancel

    def took(self):
        out = take(self)
        taken.append(out is not None)
        return out

    def stopped(self):
        cancelled.append(self.key[2])
        cancel(self)

    monkeypatch.setattr(shell.Ahead, "take", took)
    monkeypatch.setattr(shell.Ahead, "cancel", stopped)
    ahead = list(simulate(_small_hand_tear()))
    solve_ahead = shell._solve_ahead
    monkeypatch.setattr(shell, "_solve_ahead", lambda state, scene, k: None)
    serial = list(simulate(_small_hand_tear()))
    assert sum(len(s.report.breaks) for s in serial) >= 2
    _assert_same_steps(ahead, serial)
    for a, b in zip(ahead[1:], serial[1:]):
        assert a.report.newton == b.report.newton, a.index
        assert a.report.loads == b.report.loads and a.report.energy == b.report.energy, a.index
        assert a.state.v.tobytes() == b.state.v.tobytes(), a.index
        assert a.report.seconds["factorizations"] == b.report.seconds["factorizations"], a.index
    assert taken and all(taken)  # frames after a frame without a break, from the process
    broke = {s.index + 1 for s in serial if s.report.breaks}
    assert cancelled and set(cancelled) <= broke  # stopped only after a frame that broke
    assert not multiprocessing.active_children()  # none left running
    # no process to be had (every other start), or one that died (its result lost): solved again
    starts, init = [], shell.Ahead.__init__

    def refused_or_lost(self, key, fn):
        starts.append(key[2])
        if len(starts) % 2:
            raise OSError("no process")
        init(self, key, fn)

    monkeypatch.setattr(shell, "_solve_ahead", solve_ahead)
    monkeypatch.setattr(shell.Ahead, "__init__", refused_or_lost)
    monkeypatch.setattr(shell.Ahead, "take", lambda self: (take(self), None)[1])
    monkeypatch.setattr(shell.Ahead, "cancel", cancel)
    _assert_same_steps(list(simulate(_small_hand_tear())), serial)
    assert len(starts) >= 2
    assert not multiprocessing.active_children()


@pytest.mark.slow
def test_trials_cut_alike_are_relaxed_once_and_change_no_byte(monkeypatch):
    """Candidates that the remesher cuts alike are relaxed once (mechanics._relaxes_alike). The
    shrunk hand_tear with every trial relaxed on its own must give the same tear records (every
    trial's release and iterations), positions and triangles at every step, to the byte, and the
    default run must have relaxed fewer trials."""
    from pipeline.cores import WORKERS_ENV_VAR
    from pipeline.sim.shell import mechanics as shell

    relaxations = []
    relax = shell._relax

    def counted(scene, trial, iterations):
        relaxations.append(iterations)
        return relax(scene, trial, iterations)

    monkeypatch.setattr(shell, "_relax", counted)
    monkeypatch.setenv(WORKERS_ENV_VAR, "1")  # the count is this process's
    shared = list(simulate(_small_hand_tear()))
    n_shared = len(relaxations)
    monkeypatch.setattr(shell, "_relaxes_alike", lambda a, b: False)
    relaxations.clear()
    alone = list(simulate(_small_hand_tear()))
    assert n_shared < len(relaxations), (n_shared, len(relaxations))
    assert sum(len(s.report.breaks) for s in shared) >= 2
    _assert_same_steps(shared, alone)


@pytest.mark.slow
def test_a_torn_sheet_with_contact_stays_valid_and_never_passes_through_itself():
    """Every step of the shrunk hand_tear with contact: finite positions; the rest mesh valid
    (mesh_problems); in current space every triangle's area within 1 % of its rest area (paper
    hardly stretches: its membrane strains here stay below 1e-3, so a collapsed or torn-open
    triangle would show); no two primitives that may collide intersect (ipctk.has_intersections on
    the step's collision mesh, the same filter contact uses) and none are closer than 1 % of the
    contact distance d̂ (the barrier keeps them apart); and the sheet tore."""
    import ipctk

    from pipeline.sim.mesh import mesh_problems

    steps = simulated(_small_hand_tear())
    assert sum(len(s.report.breaks) for s in steps) >= 2
    for s in steps:
        x, mesh, contact = s.state.x, s.state.mesh, s.state.sheet_contact
        assert np.isfinite(x).all(), s.index
        assert mesh_problems(mesh) == [], s.index
        a, b, c = (x[mesh.tris[:, i]] for i in range(3))
        area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
        (u, v) = (mesh.rest[mesh.tris[:, i]] - mesh.rest[mesh.tris[:, 0]] for i in (1, 2))
        rest_area = 0.5 * np.abs(u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0])
        assert np.abs(area / rest_area - 1.0).max() < 0.01, s.index
        X = np.asfortranarray(x)
        assert not ipctk.has_intersections(contact.mesh, X), s.index
        collisions = ipctk.NormalCollisions()
        collisions.build(contact.mesh, X, contact.dhat)
        if len(collisions):
            assert collisions.compute_minimum_distance(contact.mesh, X) > (0.01 * contact.dhat) ** 2, s.index


# Run a simulation in a fresh process with CHOLMOD's supernodal factor forced on (the path of sheets
# above SIMPLICIAL_BELOW dofs, about 4k triangles, which calls BLAS).
_SUPERNODAL = """import sys
import pipeline.sim.shell.newton as newton
import pipeline.sim.solver as solver
solver.SIMPLICIAL_BELOW = newton.SIMPLICIAL_BELOW = 0
from pipeline.cli import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.slow
def test_a_torn_sheet_with_contact_gives_the_same_bytes_on_any_thread_count(tmp_path):
    """The shrunk hand_tear (energy tearing, relaxation, contact) simulated in fresh processes with
    1 and 2 threads and trial workers, set as a farm job sets them (farm.jobs.THREAD_ENV_VARS, among
    them TEARSHEET_SIM_WORKERS), CHOLMOD's supernodal factor forced on: every step file is the same
    bytes. Before pipeline.sim.solver.one_blas_thread, one frame of an 816-triangle drape gave other
    bytes with 1 and 2 threads on that path."""
    import hashlib
    import os
    import subprocess
    import sys

    from farm.jobs import THREAD_ENV_VARS
    from tests.conftest import write_scene

    scene_path = write_scene(_small_hand_tear(), tmp_path / "hand_tear_small.toml")
    digests = []
    for threads in (1, 2):
        out = tmp_path / f"threads{threads}"
        env = dict(os.environ, **{k: str(threads) for k in THREAD_ENV_VARS})
        subprocess.run([sys.executable, "-c", _SUPERNODAL, "simulate", str(scene_path), "--out", str(out)],
                       env=env, cwd=ROOT, check=True, capture_output=True)
        files = sorted((out / "sim").glob("step_*"))
        assert len(files) >= 3 * 7, files  # PLY, cracks and record of steps 0..6
        digests.append({f.name: hashlib.sha256(f.read_bytes()).hexdigest() for f in files})
    assert digests[0] == digests[1]


@pytest.mark.slow
@pytest.mark.parametrize("name", ["hand_tear", "trouser_test"])
def test_the_shipped_tearing_scenes_never_pass_through_themselves(name):
    """The shipped tearing scenes run without `[simulation] contact` (it would cost about 1.3x per
    frame), so this checks that they need none: at every step no two primitives that contact would
    test intersect (ipctk.has_intersections with contact's rest-space filter; the simulation is the
    one the runaway check reads, tests.conftest.simulated)."""
    import ipctk

    from pipeline.sim.shell.mechanics import make_sheet_contact

    scene = load_scene(ROOT / "scenes" / f"{name}.toml")
    with_contact = scene.replace({"simulation": {"contact": True}})
    for s in simulated(scene):
        contact = make_sheet_contact(with_contact, s.state.mesh)
        assert not ipctk.has_intersections(contact.mesh, np.asfortranarray(s.state.x)), s.index
