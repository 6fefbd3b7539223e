"""Every stage's records name the versions that made them (pipeline.io.versions), and the farm
warns when frames of one shot come from different installs."""
from __future__ import annotations

import json
from importlib import metadata

import numpy as np
import pytest

from pipeline.io.exr import read_exr, write_exr
from pipeline.io.layout import Layout
from pipeline.io.ply import read_ply_comments
from pipeline.io.versions import STAGE_PACKAGES, stage_versions, versions_line
from pipeline.scene import load_scene
from tests.conftest import MINIMAL_SCENE, run_cli

TINY = MINIMAL_SCENE.replace("toughness = 2.0", "toughness = 0.5") + "\n[render]\nwidth = 16\nheight = 12\nspp = 1\n"


def test_stage_versions_are_the_installed_distributions():
    for stage, packages in STAGE_PACKAGES.items():
        v = stage_versions(stage)
        assert list(v) == ["tearsheet", *packages]
        for name in ("tearsheet", *packages):
            try:
                assert v[name] == metadata.version(name)
            except metadata.PackageNotFoundError:
                assert v[name] == "none"


def test_ply_comments_are_written_read_back_and_ignored_by_readers(tmp_path):
    import trimesh

    from pipeline.io.ply import read_ply, write_ply

    points = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], dtype=np.float32)
    fields = {"x": points[:, 0], "y": points[:, 1], "z": points[:, 2]}
    write_ply(tmp_path / "a.ply", fields, np.array([[0, 1, 2]]), ("versions tearsheet=0.1.0",))
    write_ply(tmp_path / "b.ply", fields, np.array([[0, 1, 2]]))
    assert read_ply_comments(tmp_path / "a.ply") == ["versions tearsheet=0.1.0"]
    assert read_ply_comments(tmp_path / "b.ply") == []
    (fa, faces_a), (fb, faces_b) = read_ply(tmp_path / "a.ply"), read_ply(tmp_path / "b.ply")
    assert np.array_equal(faces_a, faces_b) and all(np.array_equal(fa[k], fb[k]) for k in fields)
    assert np.allclose(trimesh.load(tmp_path / "a.ply").vertices, points)
    with pytest.raises(ValueError):
        write_ply(tmp_path / "c.ply", fields, np.array([[0, 1, 2]]), ("two\nlines",))


def test_step_texture_and_frame_records_carry_their_versions(tmp_path):
    path = tmp_path / "tiny.toml"
    path.write_text(TINY)
    out, layout = tmp_path / "out", Layout(tmp_path / "out")
    run_cli("pipeline", "simulate", path, "--out", out, check=True)
    k = 3
    run_cli("pipeline", "texture", path, "--step", k, "--out", out, check=True)
    run_cli("render", "frame", path, "--step", k, "--out", out, check=True)
    assert json.loads(layout.step_cracks(k).read_text())["versions"] == stage_versions("simulate")
    assert json.loads(layout.sim_done.read_text())["versions"] == stage_versions("simulate")
    manifest = json.loads(layout.manifest(k).read_text())
    assert manifest["versions"] == stage_versions("texture")
    assert manifest["ribbons"], "the tiny scene should have torn by step 3"
    _, alpha_header = read_exr(layout.tex_step(k) / manifest["ribbons"][0]["alpha"])
    assert alpha_header["tearsheet_versions"] == " ".join(f"{n}={v}" for n, v in stage_versions("texture").items())
    assert read_ply_comments(layout.step_mesh(k)) == [f"versions {versions_line('simulate')}"]
    for ply in (layout.tex_step(k) / manifest["ribbons"][0]["mesh"], layout.tex_step(k) / manifest["sheet"]):
        assert read_ply_comments(ply) == [f"versions {versions_line('texture')}"], ply.name
    _, header = read_exr(layout.frame(k))
    for name, version in stage_versions("render").items():
        assert header[f"{name}_version"] == version, name


def test_farm_report_warns_when_frames_come_from_different_versions(tmp_path):
    path = tmp_path / "tiny.toml"
    path.write_text(TINY)
    scene = load_scene(path)
    layout = Layout(tmp_path / "out")
    pixels = {c: np.zeros((2, 2), dtype=np.float32) for c in "RGBA"}
    for k in range(scene.simulation.steps + 1):
        numpy_version = "1.0" if k >= 2 else "2.0"
        write_exr(layout.frame(k), pixels, {"scene_digest": scene.digest, "numpy_version": numpy_version,
                                            "tearsheet_version": "0.1.0"})
    proc = run_cli("farm", "report", path, "--out", layout.out)
    warning = [line for line in proc.stderr.splitlines() if line.startswith("warning:")]
    assert warning == ["warning: the frames were made by different versions: "
                       "frames 0-1: numpy 2.0 tearsheet 0.1.0; frames 2-3: numpy 1.0 tearsheet 0.1.0"]
    for k in (2, 3):
        write_exr(layout.frame(k), pixels, {"scene_digest": scene.digest, "numpy_version": "2.0",
                                            "tearsheet_version": "0.1.0"})
    proc = run_cli("farm", "report", path, "--out", layout.out)
    assert "warning" not in proc.stderr
