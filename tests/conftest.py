"""Shared test helpers, each defined here once: the repository root, runners for the CLIs and make,
the scene builder (scenes derived through the parser with `Scene.replace`, never by editing TOML
text) and a scene writer, the simulation loop the physics tests run (and `simulated`, a run shared by
the tests that read it), and for the render tests the
Mitsuba variant chosen at run time (TEARSHEET_VARIANT overrides) and rendering to arrays. Farm-only
helpers live in tests/farm/helpers.py (loaded below as a plugin for its fixtures)."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pipeline.scene import Scene, load_scene, parse_scene_text

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_SCENE = ROOT / "scenes" / "default.toml"
TEST_SCENES = ROOT / "tests" / "scenes"

pytest_plugins = ("tests.farm.helpers",)


# --- running commands ----------------------------------------------------------------------------

def cli_env(**extra: str) -> dict[str, str]:
    """This environment with the repository importable (and `extra` variables set)."""
    return dict(os.environ, PYTHONPATH=str(ROOT), **extra)


def run_cli(*args: object, cwd: Path | None = None, env: dict[str, str] | None = None, check: bool = False,
            timeout: float = 600) -> subprocess.CompletedProcess:
    """Run `python -m <args>` with this interpreter from the repository root (or `cwd`) in `env`
    (default: cli_env()); returns the completed process (text output)."""
    proc = subprocess.run([sys.executable, "-m", *map(str, args)], cwd=cwd or ROOT, env=env or cli_env(),
                          text=True, capture_output=True, timeout=timeout)
    if check and proc.returncode != 0:
        raise AssertionError(f"{args} failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
    return proc


@pytest.fixture
def cli():
    return run_cli


def make(*args: object, check: bool = True, timeout: float = 600) -> subprocess.CompletedProcess:
    """`make ARGS` in the repository root, without the caller's MAKEFLAGS (text output captured)."""
    proc = subprocess.run(["make", "--no-print-directory", *map(str, args)], cwd=ROOT, text=True,
                          capture_output=True, env=dict(os.environ, MAKEFLAGS=""), timeout=timeout)
    if check and proc.returncode != 0:
        raise AssertionError(f"make {args} failed:\n{proc.stdout}\n{proc.stderr}")
    return proc


# --- scenes --------------------------------------------------------------------------------------

MINIMAL_SCENE = """
[sheet]
width = 0.2
height = 0.1
resolution = 8

[material]
toughness = 2.0

[[loads.fixed]]
at = [0.05, 0.0]
[[loads.fixed]]
at = [0.15, 0.0]
[[loads.force]]
at = [0.075, 0.1]
force = [-10.0, 0.0]
[[loads.force]]
at = [0.125, 0.1]
force = [10.0, 0.0]

[simulation]
steps = 3
seed = 7
"""


def scene_with(base: str | Scene = "default", changes: dict | None = None, name: str | None = None,
               **sections: dict) -> Scene:
    """The scene `base` with `changes` and the per-section tables `sections` merged in through
    `Scene.replace` (validated as a file is; None removes a key, arrays such as `loads.force` are
    replaced whole). `base`: "default" (scenes/default.toml), "minimal" (MINIMAL_SCENE), the stem
    of a scene in tests/scenes/ (e.g. "ref_flat"), or a Scene.
    E.g. `scene_with("ref_flat", render={"spp": 2})`, `scene_with(material={"fibre_angle": 45.0})`."""
    if isinstance(base, Scene):
        scene = base
    elif base == "default":
        scene = load_scene(DEFAULT_SCENE)
    elif base == "minimal":
        scene = parse_scene_text(MINIMAL_SCENE, "mini.toml")
    else:
        scene = load_scene(TEST_SCENES / f"{base}.toml")
    merged = dict(changes or {})
    for section, table in sections.items():
        merged[section] = {**merged.get(section, {}), **table}
    if not merged and name is None:
        return scene
    return scene.replace(merged, name=name)


def write_scene(scene: Scene, path: Path) -> Path:
    """Write `scene` as a scene file at `path` (Scene.write); the file must load back to the same scene."""
    scene.write(path)
    assert load_scene(path).digests == scene.digests, f"{path} does not load back to the scene written"
    return path


@pytest.fixture
def scene_file(tmp_path):
    """Write a scene file into tmp_path and return its path: TOML `text` as given (default: the
    minimal scene), or a Scene through write_scene."""
    def write(text: str | Scene = MINIMAL_SCENE, name: str = "mini") -> Path:
        path = tmp_path / f"{name}.toml"
        if isinstance(text, Scene):
            return write_scene(text, path)
        path.write_text(text)
        return path
    return write


# --- simulation ----------------------------------------------------------------------------------

def run_steps(scene: Scene, steps: int | None = None):
    """Simulate `scene` for `steps` steps (default: its own [simulation].steps) through the one loop,
    pipeline.sim.stage.simulate; returns the last step's State and the StepReports of steps 1..steps."""
    from pipeline.sim.stage import simulate

    if steps is not None:
        scene = scene.replace({"simulation": {"steps": steps}})
    state, reports = None, []
    for s in simulate(scene):
        state = s.state
        if s.index > 0:
            reports.append(s.report)
    return state, reports


_SIMULATED: dict = {}


def simulated(scene: Scene) -> list:
    """Every step (pipeline.sim.stage.Step, 0..steps) of `scene`, simulated once per test session and
    shared by the tests that read the same simulation (keyed by the digest of the sections the
    simulation reads): the shipped scenes' runaway check and the trouser test's physics read one run."""
    from pipeline.sim.stage import simulate

    key = scene.stage_digest("simulate")
    if key not in _SIMULATED:
        _SIMULATED[key] = list(simulate(scene))
    return _SIMULATED[key]


# --- FEM -----------------------------------------------------------------------------------------

E, NU, T = 4.0e9, 0.3, 1.0e-4  # office paper (scenes/default.toml): Young's modulus (Pa), Poisson's ratio, thickness (m)


def tension_loads(points: np.ndarray, tris: np.ndarray, length: float, traction: float,
                  thickness: float) -> np.ndarray:
    """(2n,) consistent nodal forces (N) of a uniform x-traction (Pa) on the edge x = `length` of a
    sheet `thickness` (m) thick; `points` (n, 2) float64, `tris` (m, 3) int."""
    from pipeline.sim.mesh import boundary_half_edges

    f = np.zeros(2 * len(points))
    for a, b in boundary_half_edges(tris):
        if np.isclose(points[a, 0], length) and np.isclose(points[b, 0], length):
            half = 0.5 * traction * thickness * abs(points[b, 1] - points[a, 1])
            f[2 * a] += half
            f[2 * b] += half
    return f


# --- render tests ---------------------------------------------------------------------------------

@pytest.fixture(scope="session")
def variant() -> str:
    from render.variant import choose_variant

    return choose_variant("auto", log=lambda line: None)


def render_rgba(scene: Scene, out: Path, variant: str) -> np.ndarray:
    """Render step 0 of build folder `out` and return (h, w, 4) float64 RGBA."""
    from render.frame import render_frame
    from render.imagediff import read_rgba

    stats = render_frame(scene, out, 0, log=lambda line: None, variant=variant)
    return read_rgba(stats.path)[0]
