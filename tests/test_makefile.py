"""The Makefile DAG: `make sim` is idempotent and reruns when the scene changes; `make help` lists targets."""
from __future__ import annotations

import os
import shutil
import subprocess

import pytest

from tests.conftest import MINIMAL_SCENE, ROOT

pytestmark = pytest.mark.skipif(shutil.which("make") is None, reason="needs make")


def make(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    proc = subprocess.run(["make", "--no-print-directory", *args], cwd=ROOT, text=True, capture_output=True,
                          env=dict(os.environ, MAKEFLAGS=""), timeout=600)
    if check and proc.returncode not in (0,):
        raise AssertionError(f"make {args} failed:\n{proc.stdout}\n{proc.stderr}")
    return proc


def test_help_lists_every_entry_point():
    out = make("help").stdout
    for target in ("setup", "test", "sim", "textures", "frames", "preview", "previews", "bench", "references",
                   "farm", "clean"):
        assert f"\n{target} " in "\n" + out or out.startswith(f"{target} "), target


def test_make_sim_is_idempotent_and_follows_the_scene(tmp_path):
    scene = tmp_path / "mini.toml"
    scene.write_text(MINIMAL_SCENE)
    out = tmp_path / "out"
    args = (f"SCENE={scene}", f"OUT={out}")
    first = make("sim", *args)
    assert "step 3/3" in first.stdout
    assert (out / "sim" / "step_0003.ply").is_file()
    assert make("-q", "sim", *args, check=False).returncode == 0  # up to date
    second = make("sim", *args)
    assert "step 1/3" not in second.stdout
    os.utime(scene, (scene.stat().st_mtime + 5, scene.stat().st_mtime + 5))
    assert make("-q", "sim", *args, check=False).returncode == 1  # the scene changed: sim reruns
    third = make("sim", *args)
    assert "step 3/3" in third.stdout
