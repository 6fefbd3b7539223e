"""The default look: translucency under the back light, lights outside the view, and the derived
camera framing the sheet."""
from __future__ import annotations

import numpy as np

from tests.conftest import render_rgba, scene_with
from render.assemble import LOOK
from render.fixtures import write_flat_fixture


def test_back_light_only_sheet_bright_when_translucent_dark_when_opaque(variant, tmp_path):
    values = {}
    for t in ((0.21, 0.19, 0.16), (0.0, 0.0, 0.0)):
        scene = scene_with("ref_flat", render={"key_light": 0.0, "back_light": 2.0, "background": (0.0, 0.0, 0.0),
                                               "transmittance": t, "spp": 8})
        write_flat_fixture(tmp_path / str(t), scene)
        values[t] = render_rgba(scene, tmp_path / str(t), variant)[16:32, 20:44, :3].mean(axis=(0, 1))
    assert np.all(values[(0.21, 0.19, 0.16)] > 0.02)
    assert np.all(values[(0.0, 0.0, 0.0)] < 1e-6)


def test_lights_are_outside_the_view_so_background_surrounds_the_sheet(variant):
    """Without the sheet and with the emitters shown to camera rays, every pixel is the
    environment's radiance (no light seen directly)."""
    import mitsuba as mi

    from render.assemble import scene_dict

    for size in ((64, 48), (48, 64), (64, 64), (96, 48)):
        scene = scene_with("ref_flat", render={"width": size[0], "height": size[1], "spp": 4,
                                               "background": (0.18, 0.18, 0.18)})
        mi.set_variant(variant)
        d = scene_dict(scene, None)
        d["integrator"]["hide_emitters"] = False  # frames hide them (the matte); here we look for them
        image = np.array(mi.render(mi.load_dict(d), spp=4))
        np.testing.assert_allclose(image[:, :, :3], 0.18, rtol=1e-5)


def test_derived_camera_frames_the_sheet_with_margin(variant, tmp_path):
    """Sheet pixels are paper-bright inside, and a border of background remains on every side."""
    scene = scene_with("ref_flat", render={"spp": 8})
    write_flat_fixture(tmp_path, scene)
    rgba = render_rgba(scene, tmp_path, variant)
    lum = rgba[:, :, :3].mean(axis=2)
    sheet = rgba[:, :, 3] > 0.5
    rows, cols = np.nonzero(sheet)
    # The sheet (wider than the image's 4:3) spans 1/margin of the width; allow a pixel of
    # partial coverage on each side.
    w_px = 64 / LOOK.frame_margin
    h_px = w_px * scene.sheet.height / scene.sheet.width
    assert (w_px - 2) * (h_px - 2) <= sheet.sum() <= (w_px + 2) * (h_px + 2)
    assert rows.min() > 0 and cols.min() > 0 and rows.max() < 47 and cols.max() < 63
    assert np.all(rgba[0, :, 3] == 0) and np.all(lum[0, :] == 0)  # the surroundings: matte 0, premultiplied
    assert np.all(lum[sheet] > 0.25)
