"""Robustness at parse time (issue 12): scenes whose stages would need absurd memory, and cameras
that cannot render, are refused in one line naming the keys, by the parser (so the Python API and
every command line alike) and within a second; `pipeline steps` validates as `simulate` does; logs
never fail on the terminal's encoding."""
from __future__ import annotations

import tracemalloc

import pytest

from pipeline import budget
from pipeline.scene import SceneError
from tests.conftest import MINIMAL_SCENE, ROOT, TEST_SCENES, cli_env, run_cli, scene_with


@pytest.fixture(autouse=True)
def default_budget(monkeypatch):
    monkeypatch.delenv(budget.BUDGET_ENV_VAR, raising=False)


@pytest.mark.parametrize("changes, keys", [
    ({"texture": {"texel_size": 1e-9}}, "[texture].texel_size = 1e-09"),
    ({"texture": {"fringe_width": 10.0}}, "[texture].fringe_width = 10.0"),
    ({"render": {"width": 16384, "height": 16384}}, "[render].width = 16384, [render].height = 16384"),
])
def test_a_stage_over_the_memory_budget_is_refused_at_parse_time_before_allocating(changes, keys):
    tracemalloc.start()
    try:
        with pytest.raises(SceneError) as err:
            scene_with("default", changes)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 16 * 2**20  # refused from the estimate: nothing of the stage's size was allocated
    message = str(err.value)
    assert "\n" not in message and keys in message
    assert "memory budget of 8 GiB" in message and budget.BUDGET_ENV_VAR in message


def test_the_documented_maximum_resolution_fits_the_default_budget():
    # resolution = 4000 (the old maximum: 11M nodes, ≈ 48 GiB) is out of range; the new maximum
    # fits the budget on the squarest sheet, where it has the most nodes.
    with pytest.raises(SceneError, match=r"\[sheet\]\.resolution = 4000, expected 2 ≤ resolution ≤ 1000"):
        scene_with("default", sheet={"resolution": 4000})
    square = scene_with("default", sheet={"resolution": 1000, "width": 0.21, "height": 0.21})
    assert budget.simulation_estimate(square).bytes <= budget.budget_bytes()
    assert budget.sheet_nodes(square.sheet) == 1001 ** 2


def test_a_shell_sheet_is_estimated_with_the_shells_memory_per_node():
    """The shell needs 10–30x the paper's memory per node (more with fracture_energy's trial
    breaks): a drape that the paper's estimate would let through is refused naming the mechanics,
    a tearing sheet names fracture_energy too, and the largest sheets `make bench` simulates fit."""
    from pipeline.scene import load_scene

    drape, hand = (load_scene(ROOT / "scenes" / f"{name}.toml") for name in ("drape", "hand_tear"))
    with pytest.raises(SceneError) as err:
        drape.replace({"sheet": {"resolution": 360}}, name="big_drape")
    assert "[sheet].resolution = 360, [simulation].mechanics = \"shell\": the simulate stage" in str(err.value)
    from types import SimpleNamespace

    nodes = budget.sheet_nodes(SimpleNamespace(width=drape.sheet.width, height=drape.sheet.height, resolution=360))
    assert budget.STAGE_BASE_BYTES + budget.SIM_BYTES_PER_NODE * nodes < budget.budget_bytes()  # the paper's
    with pytest.raises(SceneError, match=r"\[material\]\.fracture_energy = 10000\.0: the simulate stage"):
        hand.replace({"sheet": {"resolution": 240}}, name="big_tear")
    for scene, resolution in ((drape, 266), (hand, 194)):  # bench/__main__.py's largest
        scene.replace({"sheet": {"resolution": resolution}}, name="bench")


def test_each_trial_worker_beyond_the_first_adds_to_a_tearing_sheets_estimate(monkeypatch):
    """With fracture_energy the estimate counts the trial workers (TEARSHEET_SIM_WORKERS, at most
    MAX_WORKERS): each beyond the first adds SHELL_WORKER_BYTES_PER_NODE a node, and a refusal says
    how many workers it counted; a sheet without tearing, or the paper's, counts none."""
    from pipeline.scene import load_scene
    from pipeline.cores import MAX_WORKERS, WORKERS_ENV_VAR

    hand, drape = (load_scene(ROOT / "scenes" / f"{name}.toml") for name in ("hand_tear", "drape"))
    nodes = budget.sheet_nodes(hand.sheet)
    sizes = {}
    for n in (1, 3, MAX_WORKERS + 4):
        monkeypatch.setenv(WORKERS_ENV_VAR, str(n))
        sizes[n] = (budget.simulation_estimate(hand).bytes, budget.simulation_estimate(drape).bytes)
    assert sizes[3][0] - sizes[1][0] == 2 * budget.SHELL_WORKER_BYTES_PER_NODE * nodes
    assert sizes[MAX_WORKERS + 4][0] - sizes[1][0] == (MAX_WORKERS - 1) * budget.SHELL_WORKER_BYTES_PER_NODE * nodes
    assert sizes[1][1] == sizes[3][1]  # the drape does not tear: no trial workers
    with pytest.raises(SceneError, match=r"3 trial workers \(TEARSHEET_SIM_WORKERS\)"):
        monkeypatch.setenv(WORKERS_ENV_VAR, "3")
        hand.replace({"sheet": {"resolution": 240}}, name="big_tear")


def test_the_next_frame_is_solved_ahead_only_where_the_budget_leaves_room_for_it(monkeypatch):
    """The process that solves the next frame ahead (pipeline.sim.shell.ahead) runs where the
    simulation's estimate plus SHELL_AHEAD_BYTES_PER_NODE a node fits the budget, and a sheet that fits
    without it is not refused for it."""
    from pipeline.scene import load_scene
    from pipeline.cores import WORKERS_ENV_VAR

    monkeypatch.setenv(WORKERS_ENV_VAR, "2")
    hand = load_scene(ROOT / "scenes" / "hand_tear.toml")
    need = budget.simulation_estimate(hand).bytes + budget.SHELL_AHEAD_BYTES_PER_NODE * budget.sheet_nodes(hand.sheet)
    mib = -(-need // budget.MIB)  # the smallest budget in MiB that holds it
    assert budget.solves_ahead(hand, {budget.BUDGET_ENV_VAR: str(mib)})
    assert not budget.solves_ahead(hand, {budget.BUDGET_ENV_VAR: str(mib - 1)})
    assert budget.over_budget(hand, {budget.BUDGET_ENV_VAR: str(mib - 1)}) is None  # not refused
    assert budget.solves_ahead(hand, {})  # the shipped scene, on the default budget


@pytest.mark.slow
def test_a_shell_simulations_peak_memory_is_within_its_estimate(tmp_path, monkeypatch):
    """The peak RSS of `pipeline simulate` in a fresh process (hand_tear at resolution 30 with
    contact, 3 frames: energy tearing, trial breaks, the kept cut sheets) is below the estimate, on
    one trial worker (VmHWM is the process's alone; pipeline.budget adds each worker beyond it)."""
    import subprocess
    import sys

    from pipeline.scene import load_scene
    from pipeline.cores import WORKERS_ENV_VAR
    from tests.conftest import write_scene

    monkeypatch.setenv(WORKERS_ENV_VAR, "1")  # here (the estimate) and in the simulation below

    scene = load_scene(ROOT / "scenes" / "hand_tear.toml").replace(
        {"simulation": {"steps": 3, "contact": True}}, name="hand_tear_rss")
    path = write_scene(scene, tmp_path / "hand_tear_rss.toml")
    # VmHWM, the process's own peak: getrusage's ru_maxrss would carry the forking parent's (pytest's
    # RSS at the fork, 1.7 GB late in the suite: Linux keeps the larger across exec)
    code = ("import sys\nfrom pathlib import Path\nfrom pipeline.cli import main\nrc = main(sys.argv[1:])\n"
            "print([s for s in Path('/proc/self/status').read_text().splitlines() if s.startswith('VmHWM')][0])\n"
            "sys.exit(rc)")
    out = subprocess.run([sys.executable, "-c", code, "simulate", str(path), "--out", str(tmp_path / "out")],
                         cwd=ROOT, env=cli_env(), check=True, capture_output=True, text=True).stdout
    line = out.strip().splitlines()[-1]
    assert line.startswith("VmHWM:") and line.endswith("kB"), line
    peak = int(line.split()[1]) * 1024
    estimate = budget.simulation_estimate(scene).bytes
    assert 0.2 * estimate < peak < estimate, (peak, estimate)


def test_node_count_estimate_matches_the_mesh():
    from pipeline.sim.mesh import grid_mesh

    for w, h, res in ((0.297, 0.21, 24), (0.1, 0.3, 17), (0.2, 0.2, 9), (1.0, 0.001, 40)):
        scene = scene_with("minimal", sheet={"width": w, "height": h, "resolution": res},
                           loads={"fixed": [{"at": [0.0, 0.0]}, {"at": [w, 0.0]}], "force": []})
        assert budget.sheet_nodes(scene.sheet) == grid_mesh(w, h, res).n_nodes


def test_the_budget_is_raised_and_lowered_by_the_environment_variable(monkeypatch):
    big = {"texture": {"texel_size": 3.0e-6}}  # ≈ 11.5 GiB of texels
    with pytest.raises(SceneError, match="texel_size"):
        scene_with("default", big)
    monkeypatch.setenv(budget.BUDGET_ENV_VAR, "16384")
    scene_with("default", big)
    monkeypatch.setenv(budget.BUDGET_ENV_VAR, "100")
    with pytest.raises(SceneError, match=r"\[sheet\]\.resolution = 24: the simulate stage .* budget of 100 MiB"):
        scene_with("default")
    monkeypatch.setenv(budget.BUDGET_ENV_VAR, "lots")
    with pytest.raises(SceneError, match=r"TEARSHEET_MEMORY_BUDGET='lots', expected a memory budget in MiB"):
        scene_with("default")


def test_a_texture_over_budget_names_the_sheet_size_that_drives_it():
    """The texture estimate grows with the crack length a sheet can hold: a 100 m wide sheet at the
    default texel size is refused naming [sheet].width and height beside the texture's keys."""
    with pytest.raises(SceneError, match=r"\[texture\]\.fringe_width = 0\.002, \[sheet\]\.width = 100\.0, "
                       r"\[sheet\]\.height = 0\.21: the texture stage"):
        scene_with("default", sheet={"width": 100.0}, loads={"fixed": [{"at": [0.0, 0.21]}, {"at": [100.0, 0.21]}],
                                                            "force": [{"at": [50.0, 0.0], "force": [1.0, 0.0]}]})


def test_every_shipped_scene_fits_the_default_budget():
    from pipeline.scene import load_scene

    paths = sorted((ROOT / "scenes").glob("*.toml")) + sorted(TEST_SCENES.glob("*.toml"))
    assert paths
    for path in paths:
        load_scene(path)


def test_memory_refusal_reaches_the_command_line_as_one_line(scene_file):
    path = scene_file(MINIMAL_SCENE + "\n[texture]\ntexel_size = 1e-9\n")  # deliberately bad text
    for argv in (("pipeline", "simulate", path, "--out", path.parent / "out"),
                 ("pipeline", "texture", path, "--step", "0", "--out", path.parent / "out")):
        proc = run_cli(*argv, timeout=60)  # refused from the estimate, not after tens of seconds of baking
        assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
        assert "[texture].texel_size = 1e-09" in proc.stderr and "Traceback" not in proc.stderr
    assert not (path.parent / "out").exists()


@pytest.mark.parametrize("render, message", [
    ({"camera_position": [0.1, 0.05, 0.3], "camera_target": [0.1, 0.05, 0.3]},
     r"\[render\]\.camera_position = \[0\.1, 0\.05, 0\.3\], expected a point at least 1e-06 m from \[render\]\.camera_target"),
    ({"camera_position": [0.1485, 0.105, 0.0]}, r"from the sheet's centre \(the default target\)"),
    ({"camera_position": [0.1, 0.05, 1e30]}, r"\[render\]\.camera_position = .*, expected a point within"),
    ({"camera_target": [0.0, -1e12, 0.0]}, r"\[render\]\.camera_target = .*, expected a point within"),
])
def test_a_camera_that_cannot_render_is_refused_at_parse_time(render, message):
    # (old code: a position at its target reached Mitsuba as a near-clip RuntimeError traceback;
    # a position 1e30 m away rendered only the background)
    with pytest.raises(SceneError, match=message):
        scene_with("ref_flat", render=render)


def test_a_camera_far_but_sensible_is_accepted():
    scene_with("ref_flat", render={"camera_position": [0.1, 0.05, 100.0], "fov": 1.0})


def test_steps_validates_the_loads_as_simulate_does(scene_file):
    base = scene_with("minimal")
    fixed = base.document()["loads"]["fixed"]
    bad = scene_file(base.replace({"loads": {"force": [{"at": fixed[0]["at"], "force": [1.0, 0.0]}]}}))
    steps = run_cli("pipeline", "steps", bad)
    simulate = run_cli("pipeline", "simulate", bad, "--out", bad.parent / "out")
    assert simulate.returncode == 2
    assert steps.returncode == 2 and steps.stdout == "", steps.stdout
    assert steps.stderr == simulate.stderr and steps.stderr.count("\n") == 1
    good = run_cli("pipeline", "steps", scene_file(base, name="good"))
    assert good.returncode == 0 and good.stdout.strip() == str(base.simulation.steps)


def test_logs_never_fail_on_an_ascii_terminal(scene_file, tmp_path):
    path = scene_file()
    env = cli_env(PYTHONIOENCODING="ascii", LANG="C", LC_ALL="C")
    proc = run_cli("pipeline", "simulate", path, "--out", tmp_path / "out", env=env)
    assert proc.returncode == 0, proc.stderr
    assert "\\u03b6" in proc.stdout  # "ζ" of the break lines, escaped instead of a UnicodeEncodeError
    keys = run_cli("pipeline", "keys", env=env)  # the key table's "≤", "ζ", "²"
    assert keys.returncode == 0 and "\\u2264" in keys.stdout and "Traceback" not in keys.stderr


def test_a_utf8_byte_order_mark_is_one_clear_line(tmp_path):
    path = tmp_path / "bom.toml"
    path.write_bytes("\ufeff".encode("utf-8") + MINIMAL_SCENE.encode("utf-8"))
    proc = run_cli("pipeline", "simulate", path, "--out", tmp_path / "out")
    assert proc.returncode == 2 and proc.stderr.strip().count("\n") == 0
    assert "byte-order mark" in proc.stderr and str(path) in proc.stderr
    assert not (tmp_path / "out").exists()
