"""The frame's AOV layers, traced from the assembled Mitsuba scene (the same geometry the beauty
shows: the torn fringe is real geometry, so every layer honours the torn outline):

- filtered over SUBPIXELS² stratified rays per pixel (box filter, like the beauty), premultiplied
  by coverage: `albedo` (the paper's diffuse reflectance R, RGB), `crack` (split depth of the torn
  fringe, 1 on the outline, 0 on the sheet), and the mean normal `N` (world space, turned towards
  the camera, renormalised where the pixel is covered; 0 where it is not);
- at the pixel centre (one ray, not filterable): `Z` (camera-space depth along the view axis, m;
  +inf where no surface), `P` (world position, m, in sheet coordinates; 0 where no surface),
  `piece` (id of the sheet piece, from 1; 0 where no surface).
"""
from __future__ import annotations

from typing import Any

import numpy as np

from .assemble import RENDER_UNIT, Camera

SUBPIXELS = 2  # per pixel axis: 4 rays per pixel for the filtered layers (16 cost 5x: 2.2 s at 640x480)
MAX_LANES = 2 ** 22  # rays per batch


def _rays(sensor: Any, width: int, height: int, rows: tuple[int, int], sub: int, centre_only: bool) -> tuple[Any, int]:
    import drjit as dr
    import mitsuba as mi

    y0, y1 = rows
    per = 1 if centre_only else sub * sub
    n = width * (y1 - y0) * per
    idx = dr.arange(mi.UInt32, n)
    pix = idx // per
    s = idx % per
    px = mi.Float(pix % width)
    py = mi.Float(pix // width + y0)
    if centre_only:
        ox = oy = mi.Float(0.5)
    else:
        ox = (mi.Float(s % sub) + 0.5) / sub
        oy = (mi.Float(s // sub) + 0.5) / sub
    pos = mi.Point2f((px + ox) / width, (py + oy) / height)
    ray, _ = sensor.sample_ray(0.0, 0.5, pos, mi.Point2f(0.5, 0.5))
    return ray, per


def _attr(si: Any, name: str, size: int, valid: Any) -> np.ndarray:
    value = si.shape.eval_attribute_3(name, si, valid) if size == 3 else si.shape.eval_attribute_1(name, si, valid)
    return np.array(value).T if size == 3 else np.array(value)


def aov_layers(mi_scene: Any, cam: Camera, centre: np.ndarray, sub: int = SUBPIXELS) -> dict[str, np.ndarray]:
    """Channel name (`layer.channel`) → (h, w) float32 for the frame of `cam` in `mi_scene`
    (scene units mm about `centre`, m); also `coverage` (h, w), the fraction of rays that hit."""
    sensor = mi_scene.sensors()[0]
    w, h = cam.width, cam.height
    forward = np.subtract(cam.target, cam.origin)
    forward = forward / np.linalg.norm(forward)
    out = {k: np.zeros((h, w), np.float32) for k in
           ("albedo.R", "albedo.G", "albedo.B", "N.X", "N.Y", "N.Z", "crack.Y", "coverage")}
    out.update({"Z": np.full((h, w), np.inf, np.float32), "P.X": np.zeros((h, w), np.float32),
                "P.Y": np.zeros((h, w), np.float32), "P.Z": np.zeros((h, w), np.float32),
                "piece.Y": np.zeros((h, w), np.float32)})
    rows_per = max(1, MAX_LANES // (w * sub * sub))
    for y0 in range(0, h, rows_per):
        y1 = min(h, y0 + rows_per)
        shape = (y1 - y0, w)
        # Filtered layers.
        ray, per = _rays(sensor, w, h, (y0, y1), sub, False)
        si = mi_scene.ray_intersect(ray)
        valid = si.is_valid()
        hit = np.array(valid).astype(np.float64)
        d = np.array(ray.d).T
        n = np.array(si.sh_frame.n).T
        n *= np.where(np.einsum("ij,ij->i", n, d) > 0, -1.0, 1.0)[:, None]  # towards the camera
        albedo = _attr(si, "vertex_reflectance", 3, valid)
        crack = _attr(si, "vertex_crack", 1, valid)

        def mean(x: np.ndarray) -> np.ndarray:
            return np.nan_to_num(x * (hit if x.ndim == 1 else hit[:, None])).reshape(shape + (per,) + x.shape[1:]).mean(axis=2)

        cov = mean(np.ones(len(hit)))
        out["coverage"][y0:y1] = cov
        a = mean(albedo)
        nn = mean(n)
        length = np.linalg.norm(nn, axis=-1, keepdims=True)
        nn = np.where(length > 0, nn / np.maximum(length, 1e-12), 0.0)
        for i, c in enumerate("RGB"):
            out[f"albedo.{c}"][y0:y1] = a[..., i]
        for i, c in enumerate("XYZ"):
            out[f"N.{c}"][y0:y1] = nn[..., i]
        out["crack.Y"][y0:y1] = mean(crack)
        # Pixel-centre layers.
        ray, _ = _rays(sensor, w, h, (y0, y1), sub, True)
        si = mi_scene.ray_intersect(ray)
        valid = si.is_valid()
        hit = np.array(valid)
        p = np.array(si.p).T / RENDER_UNIT + centre
        depth = (p - np.asarray(cam.origin)) @ forward  # (the sensor's rays start on the near plane)
        piece = _attr(si, "vertex_piece", 1, valid)
        out["Z"][y0:y1] = np.where(hit, depth, np.inf).reshape(shape)
        for i, c in enumerate("XYZ"):
            out[f"P.{c}"][y0:y1] = np.where(hit, p[:, i], 0.0).reshape(shape)
        out["piece.Y"][y0:y1] = np.where(hit, np.round(piece), 0.0).reshape(shape)
    return out
