"""Robustness of the render stage (issue 12): a frame with a non-finite pixel is never published,
Mitsuba's own errors and corrupted manifests reach the user as one line, manifest paths stay in
their texture folder, a rerun removes a killed render's temporary, and `render diff` refuses images
too small to test."""
from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest

import render.assemble as assemble
import render.frame as frame
from pipeline.errors import StageError
from pipeline.io import atomic
from pipeline.io.exr import write_exr
from pipeline.io.layout import Layout
from render.cli import main as render_main
from render.errors import RenderError
from render.fixtures import write_flat_fixture, write_torn_fixture
from render.imagediff import compare
from render.inputs import read_step
from tests.conftest import MINIMAL_SCENE, run_cli, scene_with


def _quiet(line: str) -> None:
    pass


@pytest.fixture
def flat(tmp_path, scene_file):
    scene = scene_with("ref_flat", render={"spp": 1})
    write_flat_fixture(tmp_path, scene)
    return scene, scene_file(scene), tmp_path


def test_a_frame_with_a_non_finite_pixel_is_never_published(variant, flat, monkeypatch, capsys):
    scene, path, out = flat
    real = frame.render_image

    def with_nan(*args, **kw):
        rgba = real(*args, **kw)
        rgba[3, 5, 1] = np.nan
        return rgba

    monkeypatch.setattr(frame, "render_image", with_nan)
    with pytest.raises(StageError, match=r"frame 0: 1 non-finite pixel value\(s\) in the render; nothing written"):
        frame.render_frame(scene, out, 0, log=_quiet, variant=variant)
    assert not Layout(out).frames_dir.exists() or not list(Layout(out).frames_dir.iterdir())
    monkeypatch.setenv("TEARSHEET_VARIANT", variant)
    assert render_main(["frame", str(path), "--step", "0", "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("error: frame 0: 1 non-finite pixel")


def test_a_mitsuba_error_is_one_line(variant, flat, monkeypatch):
    scene, _, out = flat
    # a zero near clip plane, as a camera at its target gave before the parser refused it
    monkeypatch.setattr(assemble, "LOOK", dataclasses.replace(assemble.LOOK, near_clip=0.0))
    with pytest.raises(StageError, match=r"^frame 0: Mitsuba cannot build the scene: .*near_clip[^\n]*$"):
        frame.render_frame(scene, out, 0, log=_quiet, variant=variant)


def test_a_camera_at_its_target_is_one_line_on_the_command_line(scene_file, tmp_path):
    write_flat_fixture(tmp_path / "out", scene_with("minimal"))  # [render] is not in the texture digest
    bad = MINIMAL_SCENE + "\n[render]\ncamera_position = [0.1, 0.05, 0.2]\ncamera_target = [0.1, 0.05, 0.2]\n"
    proc = run_cli("render", "frame", scene_file(bad), "--step", 0, "--out", tmp_path / "out")
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
    assert "[render].camera_position" in proc.stderr and "Traceback" not in proc.stderr


def _edit_manifest(out, edit):
    path = Layout(out).manifest(0)
    manifest = json.loads(path.read_text())
    edit(manifest)
    path.write_text(json.dumps(manifest))  # allow_nan: Infinity, as a corrupted file may hold
    return path


@pytest.mark.parametrize("edit, message", [
    (lambda m: m.update(sheet="../../../etc/passwd"), r"sheet = '\.\./\.\./\.\./etc/passwd' leaves the texture folder"),
    (lambda m: m.update(sheet="/etc/passwd"), r"sheet = '/etc/passwd' leaves the texture folder"),
    (lambda m: m["ribbons"][0].update(mesh="../step_0001/crack_0000_side0.ply"), r"ribbons\[0\]\.mesh = .* leaves"),
    (lambda m: m["ribbons"][1].update(alpha="sub/../../x.exr"), r"ribbons\[1\]\.alpha = .* leaves"),
    (lambda m: m["ribbons"][0].update(crack=float("inf")), r"ribbons\[0\]: malformed entry \(OverflowError"),
    (lambda m: m["ribbons"][0].update(mesh=None), r"ribbons\[0\]: mesh = None, alpha = .*expected file names"),
    (lambda m: m.update(sheet="sheet\u0000.ply"), r"sheet = .*expected the name of a file"),
])
def test_a_corrupted_manifest_is_one_render_error(tmp_path, edit, message):
    scene = scene_with("ref_torn")
    write_torn_fixture(tmp_path, scene)
    read_step(tmp_path, 0)  # the fixture itself is fine
    _edit_manifest(tmp_path, edit)
    with pytest.raises(RenderError, match=message):
        read_step(tmp_path, 0)


def test_a_corrupted_manifest_field_is_one_line_on_the_command_line(tmp_path, scene_file):
    scene = scene_with("ref_torn")
    write_torn_fixture(tmp_path, scene)
    _edit_manifest(tmp_path, lambda m: m["ribbons"][0].update(crack=float("inf")))
    proc = run_cli("render", "frame", scene_file(scene), "--step", 0, "--out", tmp_path)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr, proc.stderr


def test_a_rerun_removes_a_killed_renders_temporary(variant, flat):
    scene, _, out = flat
    frames = Layout(out).frames_dir
    frames.mkdir()
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    stale = frames / f".frame_0000.exr.{atomic._host()}+{proc.pid}+k1ll3d.tmp"
    stale.write_bytes(b"half a frame")
    lines = []
    frame.render_frame(scene, out, 0, log=lines.append, variant=variant)
    assert [p.name for p in frames.iterdir()] == ["frame_0000.exr"]
    assert any("removed 1 stale temporary file(s)" in line for line in lines)


def test_images_too_small_for_a_test_say_so_instead_of_passing(tmp_path):
    a = np.zeros((3, 4, 4))
    b = a.copy()
    b[1, 1, 0] = 1.0  # an exact change that no test on 12 pixels can show
    result = compare(a, b)
    assert not result.passed and "too small for a meaningful test" in result.report()
    assert not compare(a, a).passed
    assert compare(np.zeros((8, 8, 4)), np.zeros((8, 8, 4))).passed  # 2 blocks of 4 px each way
    for name, img in (("a.exr", a), ("b.exr", b)):
        write_exr(tmp_path / name, {c: img[:, :, i] for i, c in enumerate("RGBA")})
    proc = run_cli("render", "diff", tmp_path / "a.exr", tmp_path / "b.exr")
    assert proc.returncode == 1 and "images of 4x3 px are too small" in proc.stdout, proc.stdout


def test_a_sliver_starting_at_its_sharp_corner_shades_without_nan(variant):
    """The 52 mm × 0.0125 mm fringe strip that rendered 45 NaN pixels (farm_heavy): Mitsuba's float32
    Gram determinant at the sharp corner cancels to 0, so its mesh attributes came out NaN. mesh_shape
    must start the face at its right angle, where the attribute is the exact linear interpolation."""
    import mitsuba as mi

    from render.paper import paper_bsdf, register

    mi.set_variant(variant)
    register()
    L, h = 52.157623, 0.0125
    positions = np.array([[-1.0003, 104.6624, 0.0], [-1.0003, 104.6624 - L, 0.0], [-1.0003 + h, 104.6624 - L, 0.0]])
    faces = np.array([[0, 1, 2]])  # first vertex at the 0.014° corner, as the cut fringe wrote it
    value = np.array([0.0, 1.0, 2.0])  # a per-vertex attribute: linear over the face
    shape = assemble.mesh_shape("sliver", positions, faces, np.zeros((3, 2)), paper_bsdf((0.5,) * 3, (0.2,) * 3),
                                attributes={"vertex_value": value})
    scene = mi.load_dict({"type": "scene", "sliver": shape})
    rng = np.random.default_rng(1)
    s, t = rng.random(4096), rng.random(4096)
    w1, w2 = np.minimum(s, 1 - t), np.maximum(0.0, t + s - 1)  # barycentric weights of vertices 1, 2 inside
    target = positions[0] + w1[:, None] * (positions[1] - positions[0]) + w2[:, None] * (positions[2] - positions[0])
    origin = mi.Point3f(*(target[:, k].astype(np.float32) for k in range(2)), mi.Float(np.full(len(s), 10.0, np.float32)))
    si = scene.ray_intersect(mi.Ray3f(origin, mi.Vector3f(0.0, 0.0, -1.0)))
    hit = np.array(si.is_valid())
    got = np.array(scene.shapes()[0].eval_attribute_1("vertex_value", si))[hit]
    expect = (w1 * 1.0 + w2 * 2.0)[hit]
    assert hit.mean() > 0.9
    assert np.isfinite(got).all()
    assert np.abs(got - expect).max() < 1e-2  # float32 hit points on a 52 mm edge at 100 mm
