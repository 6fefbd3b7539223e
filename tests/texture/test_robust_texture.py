"""Robustness of the texture stage (issue 12): a step PLY with NaN is refused, a texture set with a
non-finite value is never published (one line, exit 1), and a rerun removes what a killed bake of
its step left — its partial folder, a half-finished folder swap — but not a live bake's files."""
from __future__ import annotations

import dataclasses
import subprocess
import sys

import numpy as np
import pytest

import pipeline.texture.stage as stage
from pipeline.cli import main as pipeline_main
from pipeline.errors import StageError
from pipeline.io import atomic
from pipeline.io.layout import Layout
from pipeline.io.ply import read_ply, write_ply
from pipeline.scene import SceneError
from pipeline.sim.stage import run
from pipeline.texture.stage import bake_step
from tests.conftest import run_cli, scene_with


@pytest.fixture
def sim(tmp_path, scene_file):
    """(scene, scene file, out) with the minimal scene simulated into out/sim."""
    scene = scene_with("minimal")
    path = scene_file(scene)
    out = tmp_path / "out"
    run(scene, out, log=lambda s: None)
    return scene, path, out


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_a_step_mesh_with_nan_is_refused_in_one_line(sim):
    scene, path, out = sim
    mesh = Layout(out).step_mesh(1)
    fields, faces = read_ply(mesh)
    fields["x"][3] = np.nan
    write_ply(mesh, fields, faces)
    with pytest.raises(SceneError, match=r"step_0001\.ply: non-finite vertex positions x y z \(first at vertex 3\)"):
        bake_step(scene, out, 1, log=lambda s: None)
    proc = run_cli("pipeline", "texture", path, "--step", 1, "--out", out)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and "non-finite" in proc.stderr
    assert not Layout(out).tex_step(1).exists()


@pytest.mark.parametrize("value", [np.inf, np.nan, 1e39])  # 1e39: finite in float64, inf as written (float32)
def test_a_non_finite_texture_set_is_never_published(sim, monkeypatch, capsys, value):
    scene, path, out = sim
    bake_step(scene, out, 2, log=lambda s: None)
    published = {p.name: p.read_bytes() for p in Layout(out).tex_step(2).iterdir()}
    real_bake = stage.bake

    def bake_with_nan(*args):
        texset = real_bake(*args)
        pos = texset.sheet.pos.copy()
        pos[0, 2] = value
        return dataclasses.replace(texset, sheet=dataclasses.replace(texset.sheet, pos=pos))

    monkeypatch.setattr(stage, "bake", bake_with_nan)
    with pytest.raises(StageError, match=r"texture step 2: 1 non-finite sheet positions value\(s\); nothing written"):
        bake_step(scene, out, 2, log=lambda s: None)
    assert {p.name: p.read_bytes() for p in Layout(out).tex_step(2).iterdir()} == published
    assert pipeline_main(["texture", str(path), "--step", "2", "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("error: texture step 2:")
    assert not list(Layout(out).tex_dir.glob(".*"))  # no temporary folder left behind


def test_a_rerun_removes_what_a_killed_bake_left(sim):
    scene, _, out = sim
    tex = Layout(out).tex_dir
    tex.mkdir(parents=True)
    host, pid = atomic._host(), _dead_pid()
    partial = tex / f".step_0001.{host}+{pid}+k1ll3d.tmp"  # killed while writing the folder
    partial.mkdir()
    (partial / "sheet.ply").write_bytes(b"half")
    swap = tex / f".step_0001.old.{host}+{pid}+k1ll3d"  # killed between the two renames of a swap
    (swap / "step_0001").mkdir(parents=True)
    other = tex / f".step_0002.{host}+{pid}+k1ll3d.tmp"  # another step's: its own rerun removes it
    other.mkdir()
    lines = []
    bake_step(scene, out, 1, log=lines.append)
    assert sorted(p.name for p in tex.iterdir()) == sorted(["step_0001", other.name])
    assert "removed 2 stale temporary file(s)" in lines[0]
