"""Frames a compositor can use: the noise level of the sampler, the matte, the AOV layers against
the geometry they show, the closed-crack regression (no slot) against its reference, and the cut
fringe geometry that makes it hold."""
from __future__ import annotations

import numpy as np

from pipeline.io.exr import read_exr
from render.fixtures import RIBBON_FRACTION, write_closed_fixture, write_flat_fixture, write_torn_fixture
from render.references import reference_path, render_shot
from tests.conftest import run_cli, scene_with


def _frame(scene, out, variant):
    from render.frame import render_frame

    return read_exr(render_frame(scene, out, 0, log=lambda line: None, variant=variant).path)


def _pixel(scene, x: float, y: float) -> tuple[int, int]:
    """(row, column) of sheet point (x, y, 0) for the derived, straight-on camera."""
    from render.assemble import camera

    cam = camera(scene)
    half_w = np.tan(np.radians(cam.fov) / 2) * cam.origin[2]
    scale = cam.width / 2 / half_w
    return int(cam.height / 2 - (y - cam.origin[1]) * scale), int(cam.width / 2 + (x - cam.origin[0]) * scale)


def _noise(scene, out, variant, seeds=(1, 2)) -> float:
    """Relative noise of sheet pixels: std of the difference of two seeds / √2 / mean."""
    import mitsuba as mi

    from render.assemble import scene_dict
    from render.inputs import read_step

    mi.set_variant(variant)
    ms = mi.load_dict(scene_dict(scene, read_step(out, 0)))
    a, b = (np.array(mi.render(ms, seed=s, spp=scene.render.spp)) for s in seeds)
    paper = a[:, :, 3] == 1
    return float(np.std((a - b)[:, :, :3][paper]) / np.sqrt(2) / np.mean(a[:, :, :3][paper]))


def test_low_discrepancy_sampler_has_a_fraction_of_the_independent_noise(variant, tmp_path):
    """At 16 spp on a 64x48 flat sheet, independent sampling gives ≈ 25 % relative noise (∝ spp^-½:
    √(1/16) of a unit-variance pixel); the low-discrepancy sampler with weighted emitters stays
    under 10 %, less than half of it. Each figure is a mean over ~1700 pixels (a few % spread)."""
    values = {}
    for sampler in ("independent", "ldsampler"):
        scene = scene_with("ref_flat", render={"sampler": sampler, "spp": 16})
        write_flat_fixture(tmp_path / sampler, scene)
        values[sampler] = _noise(scene, tmp_path / sampler, variant)
    assert 0.12 < values["independent"] < 0.40
    assert values["ldsampler"] < 0.10
    assert values["ldsampler"] < 0.5 * values["independent"]


def test_matte_is_zero_in_a_torn_gap_and_one_on_paper(variant, tmp_path):
    scene = scene_with("ref_torn", render={"width": 128, "height": 96})
    zeros = lambda u, v: np.zeros_like(u)  # noqa: E731
    write_torn_fixture(tmp_path, scene, alpha_per_side=(zeros, zeros))
    ch, _ = _frame(scene, tmp_path, variant)
    w, h = scene.sheet.width, scene.sheet.height
    r, c = _pixel(scene, w / 2, h / 2)  # the middle of the gap (both ribbons clear)
    gap = (slice(r - 8, r + 8), slice(c - 3, c + 4))
    assert np.all(ch["A"][gap] == 0) and np.all(ch["R"][gap] == 0)  # premultiplied: no colour where A = 0
    r, c = _pixel(scene, w / 4, h / 2)
    assert np.all(ch["A"][r - 8:r + 8, c - 8:c + 8] == 1)
    assert np.all(ch["A"][0, :] == 0) and np.all(ch["A"][:, 0] == 0)  # the surroundings


def test_aov_layers_match_the_flat_sheet_they_show(variant, tmp_path):
    from render.assemble import camera

    scene = scene_with("ref_flat", render={"reflectance": (0.7, 0.6, 0.5)})
    write_flat_fixture(tmp_path, scene)
    ch, header = _frame(scene, tmp_path, variant)
    cam = camera(scene)
    inside = ch["A"] == 1
    outside = ch["A"] == 0
    assert inside.sum() > 500 and outside.sum() > 300
    for c, value in zip("RGB", (0.7, 0.6, 0.5)):
        np.testing.assert_allclose(ch[f"albedo.{c}"][inside], value, rtol=1e-5)
        assert np.all(ch[f"albedo.{c}"][outside] == 0)
    np.testing.assert_allclose(ch["N.Z"][inside], 1.0, atol=1e-5)  # the sheet's normal, facing the camera
    np.testing.assert_allclose(ch["P.Z"][inside], 0.0, atol=1e-6)
    # Depth of the plane z = 0 for a camera on its normal: the camera distance, on every pixel.
    np.testing.assert_allclose(ch["Z"][inside], cam.origin[2], rtol=1e-4)
    assert np.all(np.isinf(ch["Z"][outside]))
    # P is the sheet point the pixel centre sees: back-project and compare.
    rows, cols = np.nonzero(inside)
    half_w = np.tan(np.radians(cam.fov) / 2) * cam.origin[2]
    px = cam.origin[0] + (cols + 0.5 - cam.width / 2) * 2 * half_w / cam.width
    py = cam.origin[1] - (rows + 0.5 - cam.height / 2) * 2 * half_w / cam.width
    np.testing.assert_allclose(ch["P.X"][inside], px, atol=1e-5)
    np.testing.assert_allclose(ch["P.Y"][inside], py, atol=1e-5)
    assert np.all(ch["piece.Y"][inside] == 1) and np.all(ch["piece.Y"][outside] == 0)
    assert np.all(ch["crack.Y"] == 0)  # no torn edge anywhere
    # The header's camera maps the world to camera space: the target lies on the −z axis.
    target = np.append(cam.target, 1.0) @ header["worldToCamera"]
    np.testing.assert_allclose(target[:3], [0, 0, -cam.origin[2]], atol=1e-5)


def test_aov_pieces_and_crack_mask_follow_the_tear(variant, tmp_path):
    """Torn along x = W/2: the two halves are pieces 1 and 2, the fringe (alpha from the teeth
    outline) carries the crack mask, the sheet away from it none."""
    scene = scene_with("ref_torn", render={"width": 128, "height": 96})
    write_torn_fixture(tmp_path, scene)
    ch, _ = _frame(scene, tmp_path, variant)
    w, h, g = scene.sheet.width, scene.sheet.height, RIBBON_FRACTION * scene.sheet.width
    left, right = _pixel(scene, 0.2 * w, h / 2), _pixel(scene, 0.8 * w, h / 2)
    assert {ch["piece.Y"][left], ch["piece.Y"][right]} == {1.0, 2.0}
    assert ch["crack.Y"][left] == 0 and ch["crack.Y"][right] == 0
    band = ch["crack.Y"][:, _pixel(scene, w / 2 - g, 0)[1] + 1:_pixel(scene, w / 2 + g, 0)[1]]
    assert band.max() > 0.5  # the split reaches depth 1 on the outline
    fringe_piece = ch["piece.Y"][_pixel(scene, w / 2 - 0.8 * g, 0.8 * h)]
    assert fringe_piece == ch["piece.Y"][left]  # side 0's fringe belongs to side 0's piece


def test_closed_crack_renders_as_paper_and_matches_its_reference(variant, tmp_path):
    """Both ribbons of a closed crack in one plane: the band is covered (A = 1, no slot) and the
    frame passes `render diff` against tests/references/<variant>/ref_closed.exr."""
    import pytest

    from render.assemble import camera

    ref = reference_path("ref_closed", variant)
    if not ref.exists():
        pytest.skip(f"no reference {ref}; run `make references` on {variant}")
    scene = scene_with("ref_closed", simulation={"seed": 4242})
    frame = render_shot(scene, "ref_closed", tmp_path / "closed.exr", variant=variant, fixture=write_closed_fixture)
    ch, _ = read_exr(frame)
    cam = camera(scene)
    r0, c0 = _pixel(scene, scene.sheet.width / 2, 0.9 * scene.sheet.height)
    r1, _ = _pixel(scene, scene.sheet.width / 2, 0.1 * scene.sheet.height)
    band = ch["A"][r0:r1, c0 - 3:c0 + 4]
    assert band.size > 50 and np.all(band == 1), f"{np.sum(band < 1)} pixel(s) of the closed crack see through"
    assert cam.width == 64
    result = run_cli("render", "diff", frame, ref, timeout=60)
    assert result.returncode == 0, result.stdout + result.stderr


def test_cut_fringe_tiles_the_band_exactly_with_complementary_sides():
    """Side 0's cut area + side 1's (α and 1 − α on one band) = the band's area; each is the
    area where its α ≥ ½ (bilinear), within a texel row."""
    from render.fringe import cut_fringe

    rng = np.random.default_rng(3)
    nu, nv = 64, 16
    alpha = np.clip(rng.random((nv, nu)) * 0.6 + np.linspace(0.8, -0.1, nv)[:, None], 0, 1).astype(np.float32)
    u, v = np.meshgrid(np.linspace(0, 1, 9), np.linspace(0, 1, 3))
    uv = np.stack([u.ravel(), v.ravel()], 1)
    pos = np.stack([u.ravel() * 0.064, v.ravel() * 0.016, np.zeros(u.size)], 1)
    i, j = np.meshgrid(np.arange(8), np.arange(2))
    a = (j * 9 + i).ravel()
    faces = np.concatenate([np.stack([a, a + 1, a + 10], 1), np.stack([a, a + 10, a + 9], 1)])
    areas = []
    for al in (alpha, 1 - alpha):
        cut = cut_fringe(al, uv, pos, faces, 1e-3, 2e-3)
        e1 = cut.positions[cut.faces[:, 1]] - cut.positions[cut.faces[:, 0]]
        e2 = cut.positions[cut.faces[:, 2]] - cut.positions[cut.faces[:, 0]]
        areas.append(0.5 * np.abs(np.cross(e1, e2)[:, 2]).sum())
        assert abs(areas[-1] - np.mean(al >= 0.5) * 0.064 * 0.016) < 0.064 * 1e-3 * 2
        assert cut.depth.max() == 1.0 and cut.depth.min() == 0.0
    np.testing.assert_allclose(sum(areas), 0.064 * 0.016, rtol=1e-5)  # overlap or gap: ≥ 1e-3


def test_thin_paper_is_lighter_and_more_translucent_towards_the_edge():
    from render.fringe import thin_paper

    r, t = thin_paper((0.76, 0.75, 0.72), (0.21, 0.19, 0.16), np.array([0.0, 1.0]))
    np.testing.assert_allclose(r[0], (0.76, 0.75, 0.72), rtol=1e-9)
    np.testing.assert_allclose(t[0], (0.21, 0.19, 0.16), rtol=1e-9)
    assert np.all(t[1] > t[0]) and np.all(r[1] + t[1] > r[0] + t[0]) and np.all(r[1] + t[1] <= 1)


def test_per_frame_seeds_differ_by_step_and_repeat():
    from render.frame import frame_seed

    fixed = scene_with("ref_flat")
    moving = scene_with("ref_flat", render={"seed_per_frame": True})
    assert frame_seed(fixed, 0) == frame_seed(fixed, 5) == fixed.simulation.seed
    seeds = [frame_seed(moving, k) for k in range(5)]
    assert len(set(seeds)) == 5 and seeds == [frame_seed(moving, k) for k in range(5)]


def test_ldsampler_spp_is_rounded_up_to_a_power_of_four(variant):
    """The count the log, the frame's `spp` attribute and the render use is the one Mitsuba's
    samplers take (asked of the plugins themselves: ldsampler takes at least 4, so 1 becomes 4;
    multijitter rounds 5 up to 6)."""
    import mitsuba as mi

    from render.assemble import sampler_spp

    assert [sampler_spp("ldsampler", n) for n in (1, 4, 5, 16, 32, 64)] == [4, 4, 16, 16, 64, 64]
    assert sampler_spp("independent", 32) == 32
    mi.set_variant(variant)
    for sampler in ("ldsampler", "multijitter", "independent"):
        for n in list(range(1, 70)) + [255, 256, 1000]:
            taken = mi.load_dict({"type": sampler, "sample_count": n}).sample_count()
            assert sampler_spp(sampler, n) == taken, (sampler, n)


def test_default_camera_frames_the_shot_bounds_when_the_manifest_has_them():
    from render.assemble import camera, framing_distance

    scene = scene_with("ref_flat")
    flat = camera(scene)
    bounds = ((0.0, -0.05, -0.02), (0.297, 0.26, 0.04))
    box = camera(scene, bounds=bounds)
    np.testing.assert_allclose(box.target, (0.1485, 0.105, 0.01), rtol=1e-12)
    assert box.origin[2] - box.target[2] == framing_distance(scene, 64, 48, bounds)
    assert box.origin[2] - box.target[2] > flat.origin[2] + 0.03  # frames the taller, deeper box


def test_locate_finds_the_triangle_a_literal_loop_finds():
    """fringe.locate (sorted-run merge and segmented max) against a loop over every triangle and
    point: same triangle wherever a point lies strictly inside one, weights that rebuild the point
    (1e-12), and points outside every triangle take the least-outside one."""
    from render.fringe import locate

    rng = np.random.default_rng(3)
    # A ribbon-like strip: joints at increasing u with jittered miters, two triangles per quad.
    n = 12
    u0 = np.sort(rng.random(n)) + np.arange(n)
    u1 = u0 + rng.uniform(-0.3, 0.3, n)
    uv = np.stack([np.stack([u0, np.zeros(n)], 1), np.stack([u1, np.ones(n)], 1)], 1).reshape(-1, 2)
    i = np.arange(n - 1)
    faces = np.concatenate([np.stack([2 * i, 2 * i + 2, 2 * i + 3], 1), np.stack([2 * i, 2 * i + 3, 2 * i + 1], 1)])
    points = np.concatenate([rng.uniform([0, 0], [n, 1], (2000, 2)), [[-5.0, 0.5]]])
    tri_of, bary = locate(points, uv, faces)
    for k, q in enumerate(points):
        scores = []
        for a, b, c in uv[faces]:
            det = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
            w1 = ((q[0] - a[0]) * (c[1] - a[1]) - (q[1] - a[1]) * (c[0] - a[0])) / det
            w2 = ((b[0] - a[0]) * (q[1] - a[1]) - (b[1] - a[1]) * (q[0] - a[0])) / det
            scores.append(min(1 - w1 - w2, w1, w2))
        scores = np.array(scores)
        in_u_range = (uv[faces][:, :, 0].min(1) - 1e-7 <= q[0]) & (q[0] <= uv[faces][:, :, 0].max(1) + 1e-7)
        if not in_u_range.any():
            assert tri_of[k] == 0 and np.array_equal(bary[k], [1.0, 0.0, 0.0])
            continue
        scores[~in_u_range] = -np.inf
        assert tri_of[k] == int(np.argmax(scores))
        if scores.max() > 0:
            assert np.abs(bary[k] @ uv[faces[tri_of[k]]] - q).max() < 1e-12
