"""Issue 12, the simulation's part: no step with a non-finite value, a singular system or a runaway
sheet is published (one line, exit 1, no .done); repeated breaks around an anchor leave valid
meshes; a truss sheet whose triangles flatten (the model's nature) stops where one inverts."""
from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from pipeline.errors import StageError
from pipeline.scene import SceneError, load_scene
from pipeline.sim import remesh
from pipeline.sim.fem import stiffness_matrix
from pipeline.io.ply import read_ply
from pipeline.sim.mesh import grid_mesh, mesh_problems, signed_areas
from pipeline.sheetgrid import sheet_problem
from pipeline.sim.sanity import motion_problem, published_problem
from pipeline.sim.solver import factorize
from pipeline.sim.stage import simulate
from pipeline.tolerances import TOL
from tests.conftest import ROOT, run_cli, scene_with, simulated, write_scene
from tests.sim.test_robust_random import random_scene


def _forces(magnitude: float) -> dict:
    """The default scene's two opposite forces, each of `magnitude` N."""
    return {"force": [{"at": [0.136, 0.21], "force": [-magnitude, 0.0]},
                      {"at": [0.161, 0.21], "force": [magnitude, 0.0]}]}


def _simulate_cli(scene, tmp_path):
    path = write_scene(scene, tmp_path / f"{scene.name}.toml")
    out = tmp_path / "out"
    return run_cli("pipeline", "simulate", path, "--out", out), out / "sim"


def _assert_one_line_error(proc, sim_dir, step: int, steps: int, words: str) -> None:
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 1, proc.stderr
    assert len(lines) == 1 and lines[0].startswith(f"error: step {step}/{steps}: "), proc.stderr
    assert words in lines[0], lines[0]
    assert not (sim_dir / ".done").exists()
    assert not (sim_dir / f"step_{step:04d}.ply").exists()  # nothing of the bad step is written


# --- 1. non-finite results -------------------------------------------------------------------------

@pytest.mark.parametrize("youngs, force, words", [
    (1e-300, 1e300, "non-finite displacements"),  # u overflows to inf
    (1e-3, 1e100, "runaway"),  # u finite but absurd; ζ overflows (old code: exit 0 and .done)
])
def test_extreme_values_stop_with_one_line_and_no_done(tmp_path, youngs, force, words):
    scene = scene_with("default", name="extreme", material={"youngs_modulus": youngs}, loads=_forces(force),
                       simulation={"steps": 3})
    proc, sim_dir = _simulate_cli(scene, tmp_path)
    _assert_one_line_error(proc, sim_dir, 1, 3, words)
    assert (sim_dir / "step_0000.ply").is_file()  # the sane unloaded sheet was written


def test_a_stopped_run_leaves_no_step_of_an_earlier_run(tmp_path):
    sane = scene_with("default", name="same", simulation={"steps": 3})
    run_cli("pipeline", "simulate", write_scene(sane, tmp_path / "sane.toml"), "--out", tmp_path / "out", check=True)
    assert (tmp_path / "out" / "sim" / "step_0003.ply").is_file()
    extreme = scene_with(sane, name="same", material={"youngs_modulus": 1e-300}, loads=_forces(1e300))
    proc, sim_dir = _simulate_cli(extreme, tmp_path)
    _assert_one_line_error(proc, sim_dir, 1, 3, "non-finite")
    assert sorted(p.name for p in sim_dir.glob("step_*")) == ["step_0000.cracks.json", "step_0000.json", "step_0000.ply"]


def test_published_problem_names_non_finite_fields():
    mesh = grid_mesh(1.0, 1.0, 2)
    ok = {"ζ maxima": np.zeros(mesh.n_nodes)}
    assert published_problem(mesh.pos, ok) is None
    bad = {"ζ maxima": np.where(np.arange(mesh.n_nodes) == 3, np.nan, 0.0)}
    assert "non-finite ζ maxima (1 value(s))" in published_problem(mesh.pos, bad)
    pos = mesh.pos.copy()
    pos[0] = np.inf
    assert "non-finite node positions" in published_problem(pos, ok)


# --- 2. singular systems -----------------------------------------------------------------------------

@pytest.mark.parametrize("solver", ["auto", "splu"])
def test_singular_stiffness_is_one_line_naming_the_step(tmp_path, solver):
    # E = 1e-320 Pa is valid input whose stiffness underflows to zero: SuperLU's "exactly singular".
    scene = scene_with("default", name="singular", material={"youngs_modulus": 1e-320},
                       simulation={"steps": 2, "solver": solver})
    proc, sim_dir = _simulate_cli(scene, tmp_path)
    _assert_one_line_error(proc, sim_dir, 1, 2, "stiffness matrix is singular")
    assert "Traceback" not in proc.stderr


def test_factorize_raises_stage_error_for_a_singular_matrix():
    K = sp.csc_matrix(np.array([[1.0, 1.0], [1.0, 1.0]]))
    with pytest.raises(StageError, match="singular"):
        factorize(K, np.ones(2, dtype=bool), "splu")


@pytest.mark.parametrize("size", [1e-200, 1e200])
def test_sheets_float64_cannot_mesh_are_scene_errors(size):
    """Refused when the scene is parsed, naming [sheet].width and height (before: only at simulate)."""
    assert sheet_problem(size, size, 24) is not None
    assert sheet_problem(0.297, 0.21, 24) is None
    with pytest.raises(SceneError, match=r"\[sheet\]\.width = .*, \[sheet\]\.height = .*float64"):
        scene_with("default", sheet={"width": size, "height": size}, texture={"texel_size": size / 100,
                   "fringe_width": size / 10, "noise_scale": size / 10},
                   loads={"fixed": [{"at": [0.0, 0.0]}, {"at": [size, 0.0]}],
                          "force": [{"at": [0.0, size], "force": [1.0, 0.0]}]})


def test_the_sheet_size_check_is_numpys_float64_arithmetic():
    """sheet_problem (pure Python, for the scene parser) against the same cell area computed in
    numpy float64 with its overflow and underflow, over sizes from 1e-320 to 1e308 and shapes from
    1:1 to 1:1e6: the same verdict everywhere."""
    from pipeline.sheetgrid import grid_shape

    rng = np.random.default_rng(5)
    verdicts = set()
    for exponent in np.linspace(-320.0, 308.0, 400):
        for aspect in (1.0, 0.7, 1e-3, 1e-6):
            width = min(10.0 ** float(exponent) * float(rng.uniform(1.0, 9.0)), 1.7e308)
            height, resolution = width * aspect, int(rng.integers(1, 5000))
            nx, ny = grid_shape(width, height, resolution)
            with np.errstate(all="ignore"):
                cell = 0.5 * (np.float64(width) / nx) * (np.float64(height) / ny)
                inverse = 1.0 / cell if cell > 0.0 else np.inf
            bad = not (np.isfinite(cell) and cell > 0.0 and np.isfinite(inverse) and inverse > 0.0)
            assert (sheet_problem(width, height, resolution) is not None) == bad, (width, height, resolution)
            verdicts.add(bad)
    assert verdicts == {False, True}


# --- 4. runaway sheets ---------------------------------------------------------------------------------

def test_motion_problem_detects_a_runaway_step_a_far_node_and_an_inversion():
    mesh = grid_mesh(1.0, 1.0, 2)
    scene = scene_with("minimal", sheet={"width": 1.0, "height": 1.0})
    diag = np.sqrt(2.0)
    u = np.zeros((mesh.n_nodes, 2))
    assert motion_problem(scene, mesh.pos, u, mesh.tris) is None
    rigid = np.tile([0.0, 0.99 * TOL.runaway_step * diag], (mesh.n_nodes, 1))  # a throw just within
    assert motion_problem(scene, mesh.pos, rigid, mesh.tris) is None
    assert "moved" in motion_problem(scene, mesh.pos, rigid * 1.02, mesh.tris)
    far = mesh.pos + [0.0, TOL.runaway_reach * diag]  # the top row right at the reach bound
    assert motion_problem(scene, far, u, mesh.tris) is None
    small = np.tile([0.0, 0.01 * diag], (mesh.n_nodes, 1))
    assert "outside the sheet" in motion_problem(scene, far, small, mesh.tris)
    inf = u.copy()
    inf[2] = np.inf
    assert "non-finite displacements at 1 of 9 nodes" in motion_problem(scene, mesh.pos, inf, mesh.tris)
    flip = np.zeros((mesh.n_nodes, 2))
    flip[4] = [1.2, 0.0]  # the centre node crosses its right neighbours: triangles turn over
    assert "inverted or flat" in motion_problem(scene, mesh.pos, flip, mesh.tris)


def test_a_weakening_sheet_that_runs_away_stops_there():
    # A scene of the random kind (seed 20 of the survey): a soft sheet hanging on two close anchors
    # whose tear frees a flap that the constant forces throw 3.7 sheet diagonals at step 9.
    scene = scene_with("default", name="runaway",
                       sheet={"width": 0.2725, "height": 0.2969, "resolution": 9, "mesh": "jittered"},
                       material={"youngs_modulus": 3.187e8, "poisson_ratio": 0.165, "thickness": 1.05e-4,
                                 "toughness": 1.105},
                       loads={"fixed": [{"at": [0.138, 0.0]}, {"at": [0.1764, 0.0]}],
                              "force": [{"at": [0.1459, 0.2969], "force": [17.07, -4.217]},
                                        {"at": [0.0664, 0.2969], "force": [5.554, 2.281]}]},
                       simulation={"steps": 20, "seed": 2000})
    published = []
    with pytest.raises(StageError, match=r"^step \d+/20: runaway: .*ramp the load"):
        for s in simulate(scene):
            published.append(s)
    diag = np.hypot(scene.sheet.width, scene.sheet.height)
    for before, after in zip(published, published[1:]):  # every published step is within the bounds
        n = before.state.mesh.n_nodes
        assert np.hypot(*(after.state.mesh.pos[:n] - before.state.mesh.pos).T).max() <= TOL.runaway_step * diag
        assert mesh_problems(after.state.mesh) == []
    assert 2 <= len(published) - 1 < 20


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(p.stem for p in (ROOT / "scenes").glob("*.toml")))
def test_no_shipped_scene_runs_away(name):
    scene = load_scene(ROOT / "scenes" / f"{name}.toml")
    diag = np.hypot(scene.sheet.width, scene.sheet.height)
    previous, last = None, -1
    for s in simulated(scene):  # a StageError here fails the test
        pos = s.state.mesh.pos
        if previous is not None:
            assert np.hypot(*(pos[:len(previous)] - previous).T).max() <= TOL.runaway_step * diag, s.index
        assert (signed_areas(pos, s.state.mesh.tris) > 0.0).all(), s.index
        previous, last = pos.copy(), s.index
    assert last == scene.simulation.steps


# --- 5. repeated breaks around an anchor --------------------------------------------------------------

def test_a_node_on_its_own_crack_does_not_break_along_it_again():
    mesh = grid_mesh(1.0, 1.0, 4)
    bounds = ((0.0, 0.0), (1.0, 1.0))
    first = remesh.break_node(mesh, 12, np.array([0.0, 1.0]), bounds)
    assert first is not None and len(first.cuts) == 2
    # Along the crack it sits on (old code: chipped a wedge off the crack's flank, every time).
    assert remesh.break_node(first.mesh, 12, np.array([0.0, 1.0]), bounds) is None
    assert remesh.break_node(first.mesh, 12, np.array([0.05, 1.0]), bounds) is None
    across = remesh.break_node(first.mesh, 12, np.array([1.0, 0.0]), bounds)  # new separation: fine
    assert across is not None and mesh_problems(across.mesh) == []


def test_tearing_around_a_grip_keeps_both_meshes_valid_at_every_step():
    # The default forces, a weaker sheet and a grip next to a fixed point tear one corner for 60
    # steps; the old remesh re-broke one node there 30 times, each time chipping a sliver off its
    # crack's flank, until rest triangles of zero area (step 43).
    scene = scene_with("default", sheet={"resolution": 12}, material={"toughness": 1.0116664288749715},
                       loads={"fixed": [{"at": [0.12614696904302858, 0.0]}, {"at": [0.22614696904302858, 0.0]}],
                              "grip": [{"at": [0.1453109288916712, 0.004151045365321975],
                                        "displacement": [9.762227579728317e-05, -2.1676975530714206e-05]}]},
                       simulation={"steps": 60, "seed": 70})
    breaks_per_origin: dict[int, int] = {}
    mean_area = scene.sheet.width * scene.sheet.height
    for s in simulate(scene):
        mesh = s.state.mesh
        assert mesh_problems(mesh) == [], s.index
        rest_area = signed_areas(mesh.rest, mesh.tris)
        assert rest_area.min() > TOL.min_area_fraction * mean_area / mesh.n_tris, s.index
        for b in s.report.breaks:
            o = int(mesh.origin[b.node])
            breaks_per_origin[o] = breaks_per_origin.get(o, 0) + 1
    assert sum(breaks_per_origin.values()) >= 10  # it does tear
    assert max(breaks_per_origin.values()) <= 4  # no node chipped again and again


# --- 6. the truss model's flattening triangles -------------------------------------------------------

@pytest.mark.parametrize("height", [0.1, 0.01, 0.001])
def test_truss_triangle_loses_its_stiffness_as_it_flattens_where_the_cst_stiffens(height):
    # The model's nature (fem module docstring): the apex's stiffness towards the base falls like
    # height³ for the truss and grows like 1/height for the CST.
    tris = np.array([[0, 1, 2]])

    def apex_stiffness(model: str, h: float) -> float:
        points = np.array([[0.0, 0.0], [1.0, 0.0], [0.5, h]])
        return stiffness_matrix(points, tris, model, 1.0e9, 0.3, 1.0e-4).toarray()[5, 5]

    truss = apex_stiffness("truss", height) / apex_stiffness("truss", 1.0)
    cst = apex_stiffness("cst", height) / apex_stiffness("cst", 1.0)
    # two bars, each E t (h/2) / l · (h/l)² with l² = 1/4 + h²
    assert truss == pytest.approx(height ** 3 * (1.25 / (0.25 + height ** 2)) ** 2, rel=1e-9)
    assert cst == pytest.approx(1.0 / height, rel=1e-9)


def test_a_truss_sheet_that_flattens_a_triangle_stops_there_with_one_line(tmp_path):
    # Random scene 111 (truss): the old code published step 5 with an inverted triangle and exit 0.
    scene = random_scene(111)
    assert scene.material.model == "truss"
    proc, sim_dir = _simulate_cli(scene, tmp_path)
    steps = scene.simulation.steps
    _assert_one_line_error(proc, sim_dir, 5, steps, "inverted or flat")
    fields, faces = read_ply(sim_dir / "step_0004.ply")
    pos = np.column_stack([fields["x"], fields["y"]]).astype(np.float64)
    assert (signed_areas(pos, faces) > 0.0).all()  # what was published is a valid sheet
