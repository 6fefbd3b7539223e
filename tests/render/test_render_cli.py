"""Variant choice and the preview command."""
from __future__ import annotations

import pytest

from render.errors import RenderError
from render.variant import KNOWN, choose_variant, requested_variant
from tests.conftest import DEFAULT_SCENE, run_cli, scene_with


def test_environment_variable_overrides_scene_variant():
    assert requested_variant("auto", {"TEARSHEET_VARIANT": "scalar_rgb"}) == "scalar_rgb"
    assert requested_variant("llvm_ad_rgb", {}) == "llvm_ad_rgb"
    with pytest.raises(RenderError, match="TEARSHEET_VARIANT"):
        requested_variant("auto", {"TEARSHEET_VARIANT": "cuda_mono"})


def test_auto_choice_logs_the_variant_and_never_crashes_without_cuda(variant):
    lines = []
    chosen = choose_variant("auto", env={}, log=lines.append)
    assert chosen in KNOWN and any(f"variant: {chosen}" in line for line in lines)


def test_preview_writes_pngs_contact_sheet_and_gif(variant, tmp_path):
    from PIL import Image

    from render.fixtures import write_flat_fixture
    from render.frame import render_frame
    from render.preview import write_previews

    for step in (0, 1):
        scene = scene_with("ref_flat", render={"spp": 2, "background": (0.1 * (step + 1),) * 3},  # frames differ
                           simulation={"steps": 1})
        write_flat_fixture(tmp_path, scene, step)
        render_frame(scene, tmp_path, step, log=lambda s: None, variant=variant)
    write_previews(tmp_path, log=lambda s: None)
    folder = tmp_path / "preview"
    from render.preview import ffmpeg_executable

    mp4 = {"animation.mp4"} if ffmpeg_executable() else set()  # the MP4 only where an ffmpeg is found
    assert {p.name for p in folder.iterdir()} == {"frame_0000.png", "frame_0001.png", "contact_sheet.png",
                                                  "animation.gif"} | mp4
    gif = Image.open(folder / "animation.gif")
    assert gif.n_frames == 2 and Image.open(folder / "frame_0000.png").size == (64, 48)


def test_frame_outside_the_scenes_steps_is_one_line(tmp_path):
    proc = run_cli("render", "frame", DEFAULT_SCENE, "--step", "99", "--out", tmp_path)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "[simulation].steps" in lines[0] and "0..40" in lines[0]
    assert not (tmp_path / "frames").exists()
