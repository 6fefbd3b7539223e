"""`python -m render frame`: EXR channels and header, byte-identical reruns, one-line errors, and
no frame left behind by an interrupted render."""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from pipeline.io.atomic import write_json
from pipeline.io.exr import read_exr
from render.fixtures import write_flat_fixture, write_torn_fixture
from tests.conftest import ROOT, TEST_SCENES, cli_env, run_cli, scene_with, write_scene


def _cli(*args: object, env_variant: str | None = None) -> subprocess.CompletedProcess:
    """`python -m render ARGS`, with TEARSHEET_VARIANT set when `env_variant` is given."""
    env = cli_env(TEARSHEET_VARIANT=env_variant) if env_variant else None
    return run_cli("render", *args, env=env, timeout=120)


def test_frame_exr_has_rgba_float32_and_header_and_reruns_byte_identical(variant, tmp_path):
    scene = scene_with("ref_torn")
    write_torn_fixture(tmp_path, scene)
    scene_file = TEST_SCENES / "ref_torn.toml"
    first = _cli("frame", scene_file, "--step", "0", "--out", str(tmp_path), env_variant=variant)
    assert first.returncode == 0, first.stderr
    assert f"variant: {variant}" in first.stdout and "Msamples/s" in first.stdout
    path = tmp_path / "frames" / "frame_0000.exr"
    data = path.read_bytes()
    channels, header = read_exr(path)
    assert sorted(channels) == sorted(["R", "G", "B", "A", "albedo.R", "albedo.G", "albedo.B", "N.X", "N.Y", "N.Z",
                                       "Z", "P.X", "P.Y", "P.Z", "crack.Y", "piece.Y"])
    assert all(c.dtype == np.float32 and c.shape == (48, 64) for c in channels.values())
    assert header["variant"] == variant and header["spp"] == "16" and header["seed"] == "11"
    np.testing.assert_allclose(header["chromaticities"], (0.64, 0.33, 0.30, 0.60, 0.15, 0.06, 0.3127, 0.3290), atol=1e-6)
    assert header["worldToCamera"].shape == (4, 4) and header["worldToNDC"].shape == (4, 4)
    assert header["scene_digest"] == scene.digest
    second = _cli("frame", scene_file, "--step", "0", "--out", str(tmp_path), env_variant=variant)
    assert second.returncode == 0, second.stderr
    assert path.read_bytes() == data


def test_preview_switch_renders_quarter_size_at_few_samples(variant, tmp_path):
    from render.frame import render_frame

    scene = scene_with("ref_torn")
    write_torn_fixture(tmp_path, scene)
    stats = render_frame(scene, tmp_path, 0, preview=True, log=lambda s: None, variant=variant)
    channels, header = read_exr(stats.path)
    assert channels["R"].shape == (12, 16) and header["spp"] == "4" and header["preview"] == "1"


def test_missing_manifest_is_one_line_error(tmp_path):
    result = _cli("frame", TEST_SCENES / "ref_flat.toml", "--step", "0", "--out", tmp_path)
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1 and "manifest.json: missing" in result.stderr
    assert "Traceback" not in result.stderr


def test_failure_inside_render_leaves_no_exr(variant, tmp_path, monkeypatch):
    import render.frame as frame

    scene = scene_with("ref_flat")
    write_flat_fixture(tmp_path, scene)

    def broken(*args, **kw):
        raise KeyboardInterrupt

    monkeypatch.setattr(frame, "render_image", broken)
    with pytest.raises(KeyboardInterrupt):
        frame.render_frame(scene, tmp_path, 0, log=lambda s: None, variant=variant)
    assert not (tmp_path / "frames").exists() or not list((tmp_path / "frames").iterdir())


def test_killed_render_leaves_no_exr(variant, tmp_path):
    scene = scene_with("ref_flat")
    write_flat_fixture(tmp_path, scene)
    long = scene_with(scene, render={"spp": 4096, "width": 320, "height": 240}, name="long")
    long_scene = write_scene(long, tmp_path / "long.toml")

    manifest = tmp_path / "tex" / "step_0000" / "manifest.json"
    m = json.loads(manifest.read_text())
    m["scene_digest"] = long.stage_digest("texture")
    write_json(manifest, m)
    proc = subprocess.Popen([sys.executable, "-m", "render", "frame", str(long_scene), "--step", "0",
                             "--out", str(tmp_path)], cwd=ROOT, env=cli_env(TEARSHEET_VARIANT=variant),
                            stdout=subprocess.PIPE, text=True)
    try:
        for line in proc.stdout:
            if "rendering" in line:
                break
        time.sleep(0.3)
        assert proc.poll() is None, "render finished before it could be killed"
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert not (tmp_path / "frames" / "frame_0000.exr").exists()
