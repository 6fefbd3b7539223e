"""`make frames` on a tiny scene: one EXR per step, and a second run does nothing. Needs the
texture stage (`python -m pipeline texture`), which `make frames` runs first."""
from __future__ import annotations

import shutil

import pytest

from tests.conftest import TEST_SCENES, make


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("make") is None, reason="no make")
def test_make_frames_renders_every_step_once(tmp_path):
    args = ["frames", f"SCENE={TEST_SCENES / 'tiny.toml'}", f"OUT={tmp_path}"]
    first = make(*args, check=False, timeout=300)
    assert first.returncode == 0, first.stdout + first.stderr
    frames = sorted((tmp_path / "frames").glob("frame_*.exr"))
    assert [f.name for f in frames] == ["frame_0000.exr", "frame_0001.exr", "frame_0002.exr"]
    mtimes = [f.stat().st_mtime_ns for f in frames]
    # The texture manifests are kept (not deleted as make intermediates), one per step.
    assert len(list((tmp_path / "tex").glob("step_*/manifest.json"))) == 3
    second = make(*args, check=False, timeout=300)
    assert second.returncode == 0, second.stdout + second.stderr
    assert "render frame" not in second.stdout and "pipeline texture" not in second.stdout
    assert [f.stat().st_mtime_ns for f in frames] == mtimes
