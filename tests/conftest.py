"""Shared fixtures: the repo root, a runner for the CLIs, and small scene files; for the render tests
the Mitsuba variant chosen at run time (TEARSHEET_VARIANT overrides), tiny scenes from
tests/scenes/ with render settings replaced, and rendering to arrays."""
from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def run_cli(*args: str, cwd: Path | None = None, check: bool = False, timeout: float = 600) -> subprocess.CompletedProcess:
    """Run `python -m <args>` with this interpreter; returns the completed process (text output)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, "-m", *args], cwd=cwd or ROOT, env=env, text=True,
                          capture_output=True, timeout=timeout)
    if check and proc.returncode != 0:
        raise AssertionError(f"{args} failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
    return proc


@pytest.fixture
def cli():
    return run_cli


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


@pytest.fixture
def scene_file(tmp_path):
    """Write a scene TOML (the minimal scene, or `text`) into tmp_path and return its path."""
    def make(text: str = MINIMAL_SCENE, name: str = "mini") -> Path:
        p = tmp_path / f"{name}.toml"
        p.write_text(text)
        return p
    return make


# --- render tests ---------------------------------------------------------------------------------

SCENES = Path(__file__).parent / "scenes"


@pytest.fixture(scope="session")
def variant() -> str:
    from render.variant import choose_variant

    return choose_variant("auto", log=lambda line: None)


def scene_with(name: str, seed: int | None = None, **render: object):
    """tests/scenes/<name>.toml with `[render]` keys (and the seed) replaced."""
    from pipeline.scene import load_scene

    scene = load_scene(SCENES / f"{name}.toml")
    scene = dataclasses.replace(scene, render=dataclasses.replace(scene.render, **render))
    if seed is not None:
        scene = dataclasses.replace(scene, simulation=dataclasses.replace(scene.simulation, seed=seed))
    return scene


def render_rgba(scene, out: Path, variant: str) -> np.ndarray:
    """Render step 0 of build folder `out` and return (h, w, 4) float64 RGBA."""
    from render.frame import render_frame
    from render.imagediff import read_rgba

    stats = render_frame(scene, out, 0, log=lambda line: None, variant=variant)
    return read_rgba(stats.path)[0]
