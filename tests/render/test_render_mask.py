"""Torn edges: the alpha map decides where a ribbon is paper (0 → a gap with matte 0, 1 → paper),
read without a flip (row 0 of the map is v ≈ 0, column 0 is u ≈ 0)."""
from __future__ import annotations

import numpy as np

from tests.conftest import render_rgba, scene_with
from render.assemble import camera
from render.fixtures import RIBBON_FRACTION, write_torn_fixture


def _pixel(scene, x: float, y: float) -> tuple[int, int]:
    """(row, column) of sheet point (x, y, 0) for the derived, straight-on camera."""
    cam = camera(scene)
    half_w = np.tan(np.radians(cam.fov) / 2) * (cam.origin[2] - 0.0)
    scale = cam.width / 2 / half_w
    col = cam.width / 2 + (x - cam.origin[0]) * scale
    row = cam.height / 2 - (y - cam.origin[1]) * scale
    return int(row), int(col)


def _lum(rgba, scene, x, y, channels=slice(0, 3)):
    """Mean radiance (or with `channels` = 3, alpha) of a 3 x 13 pixel window around sheet point
    (x, y) (noise ≈ 1 % at 16 spp)."""
    r, c = _pixel(scene, x, y)
    return rgba[r - 6:r + 7, c - 1:c + 2, channels].mean()


def _alpha(rgba, scene, x, y):
    return _lum(rgba, scene, x, y, 3)


def test_alpha_zero_shows_background_alpha_one_shows_paper(variant, tmp_path):
    scene = scene_with("ref_torn", render={"width": 128, "height": 96, "spp": 16})
    zeros = lambda u, v: np.zeros_like(u)  # noqa: E731
    ones = lambda u, v: np.ones_like(u)  # noqa: E731
    write_torn_fixture(tmp_path, scene, alpha_per_side=(zeros, ones))
    rgba = render_rgba(scene, tmp_path, variant)
    w, h, g = scene.sheet.width, scene.sheet.height, RIBBON_FRACTION * scene.sheet.width
    paper = _lum(rgba, scene, w / 2 + 1.5 * g, h / 2)  # the sheet beside the opaque ribbon
    gap_side0 = _lum(rgba, scene, w / 2 - g / 2, h / 2)  # ribbon with alpha 0
    gap_side1 = _lum(rgba, scene, w / 2 + g / 2, h / 2)  # ribbon with alpha 1
    assert gap_side0 == 0 and _alpha(rgba, scene, w / 2 - g / 2, h / 2) == 0  # premultiplied matte
    assert _alpha(rgba, scene, w / 2 + g / 2, h / 2) == 1 and _alpha(rgba, scene, w / 2 + 1.5 * g, h / 2) == 1
    assert abs(gap_side1 - paper) < 0.1 * paper
    assert paper > 0.3


def test_alpha_map_is_not_flipped(variant, tmp_path):
    """An alpha map opaque only for u < 0.5 and v < 0.5 shows paper on the ribbon's lower half
    (u = y / H) next to the sheet (v = 0 at the sheet side), nowhere else."""
    scene = scene_with("ref_torn", render={"width": 128, "height": 96, "spp": 16})
    quadrant = lambda u, v: ((u < 0.5) & (v < 0.5)).astype(np.float32)  # noqa: E731
    write_torn_fixture(tmp_path, scene, alpha=quadrant)
    rgba = render_rgba(scene, tmp_path, variant)
    w, h, g = scene.sheet.width, scene.sheet.height, RIBBON_FRACTION * scene.sheet.width
    x_near, x_far = w / 2 - 0.75 * g, w / 2 - 0.25 * g  # side 0: v = 0.25 and v = 0.75
    assert _alpha(rgba, scene, x_near, 0.25 * h) == 1  # u = 0.25, v = 0.25: paper
    assert _lum(rgba, scene, x_near, 0.25 * h) > 0.3
    for x, y in ((x_far, 0.25 * h), (x_near, 0.75 * h), (x_far, 0.75 * h)):
        assert _alpha(rgba, scene, x, y) == 0 and _lum(rgba, scene, x, y) == 0
    x_near1 = w / 2 + 0.75 * g  # side 1 mirrors in x: v = 0 at x = W/2 + g
    assert _alpha(rgba, scene, x_near1, 0.25 * h) == 1
    assert _alpha(rgba, scene, w / 2 + 0.25 * g, 0.25 * h) == 0
