"""Hand-made render inputs for tests and references, independent of the simulation and texture
stages: a flat sheet, or a sheet with a straight vertical tear at x = W/2 whose two torn-edge
ribbons carry an alpha map, or a closed crack whose two ribbons lie in one plane. Written in the file contracts of DESIGN.md (sim PLY, texture manifest,
ribbon PLYs, alpha EXRs), so the render stage reads them exactly as it reads real builds."""
from __future__ import annotations

from pathlib import Path
from typing import Any, Callable

import numpy as np

from pipeline.io.exr import write_exr
from pipeline.io.atomic import write_json
from pipeline.io.layout import Layout
from pipeline.io.ply import write_ply


AlphaFn = Callable[[np.ndarray, np.ndarray], np.ndarray]
# Fraction of the sheet width that each ribbon of the torn fixture covers.
RIBBON_FRACTION = 0.125
RIBBON_TEXELS = (32, 16)  # (nu along the tear, nv across it)


def grid(x0: float, x1: float, y0: float, y1: float, nx: int, ny: int) -> tuple[np.ndarray, np.ndarray]:
    """A rectangle [x0, x1] × [y0, y1] in the z = 0 plane as (n, 3) float32 points and (m, 3) triangles."""
    xs, ys = np.meshgrid(np.linspace(x0, x1, nx + 1), np.linspace(y0, y1, ny + 1))
    points = np.stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)], axis=1).astype(np.float32)
    i, j = np.meshgrid(np.arange(nx), np.arange(ny))
    a = (j * (nx + 1) + i).ravel()
    b, c, d = a + 1, a + nx + 1, a + nx + 2
    faces = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])
    return points, faces


def _mesh_fields(points: np.ndarray, uv: np.ndarray) -> dict[str, np.ndarray]:
    return {"x": points[:, 0], "y": points[:, 1], "z": points[:, 2],
            "u": uv[:, 0].astype(np.float32), "v": uv[:, 1].astype(np.float32)}


def _write_sheet(path: Path, scene: Any, pieces: list[tuple[float, float]]) -> None:
    """The sheet as one PLY made of vertical strips [x0, x1] × [0, H] (u, v = rest position / size)."""
    w, h = scene.sheet.width, scene.sheet.height
    all_points, all_faces, base = [], [], 0
    for x0, x1 in pieces:
        points, faces = grid(x0, x1, 0.0, h, 4, 4)
        all_points.append(points)
        all_faces.append(faces + base)
        base += len(points)
    points = np.concatenate(all_points)
    uv = points[:, :2] / np.array([w, h], dtype=np.float32)
    write_ply(path, _mesh_fields(points, uv), np.concatenate(all_faces))


def teeth_alpha(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """A torn-looking alpha map that is not symmetric in u or v: opaque at v = 0 (the sheet side),
    a saw-tooth outline whose depth grows with u, clear towards v = 1 (the tear)."""
    edge = 0.25 + 0.5 * u * np.abs(np.sin(6.0 * np.pi * u))
    return (v < edge).astype(np.float32)


def write_flat_fixture(out: str | Path, scene: Any, step: int = 0) -> None:
    """A whole flat sheet at `step`: a texture set of `sheet.ply` and a manifest with no ribbons."""
    layout = Layout(out)
    _write_sheet(layout.tex_step(step) / "sheet.ply", scene, [(0.0, scene.sheet.width)])
    write_json(layout.manifest(step),
               {"step": step, "scene_digest": scene.stage_digest("texture"), "texel_size": 0.0, "fringe_width": 0.0,
                "sheet": "sheet.ply", "ribbons": []})


def _write_band_fixture(out: str | Path, scene: Any, step: int, sides: list, fringe_width: float) -> None:
    """`sheet.ply` without the band of 2 ribbon widths around x = W/2, one ribbon per entry of
    `sides` — (x at v = 0, x at v = 1, columns, alpha (nv, nu), flip): a grid over the x range
    between the two, u = y / H, its faces reversed when `flip` — and the manifest."""
    layout = Layout(out)
    w, h = scene.sheet.width, scene.sheet.height
    g = RIBBON_FRACTION * w
    mid = w / 2
    folder = layout.tex_step(step)
    _write_sheet(folder / "sheet.ply", scene, [(0.0, mid - g), (mid + g, w)])
    nu, nv = RIBBON_TEXELS
    ribbons = []
    for side, (x_v0, x_v1, columns, alpha, flip) in enumerate(sides):
        points, faces = grid(min(x_v0, x_v1), max(x_v0, x_v1), 0.0, h, columns, 8)
        uv = np.stack([points[:, 1] / h, (points[:, 0] - x_v0) / (x_v1 - x_v0)], axis=1)
        if flip:
            faces = faces[:, ::-1]
        name = f"crack_0000_side{side}"
        write_ply(folder / f"{name}.ply", _mesh_fields(points, uv), faces)
        write_exr(folder / f"{name}.exr", {"Y": np.asarray(alpha, dtype=np.float32)})
        ribbons.append({"crack": 0, "side": side, "mesh": f"{name}.ply", "alpha": f"{name}.exr",
                        "texels": [nu, nv], "s_range": [0.0, h]})
    write_json(layout.manifest(step),
               {"step": step, "scene_digest": scene.stage_digest("texture"), "texel_size": h / nu,
                "fringe_width": fringe_width, "sheet": "sheet.ply", "ribbons": ribbons})


def _texel_centres() -> tuple[np.ndarray, np.ndarray]:
    """(u, v) at the fixture alpha maps' texel centres, (nv, nu) each, row 0 ↔ v ≈ 0."""
    nu, nv = RIBBON_TEXELS
    return np.meshgrid((np.arange(nu) + 0.5) / nu, (np.arange(nv) + 0.5) / nv)


def write_torn_fixture(out: str | Path, scene: Any, step: int = 0, alpha: AlphaFn = teeth_alpha,
                       alpha_per_side: tuple[AlphaFn, AlphaFn] | None = None) -> None:
    """A sheet torn along x = W/2: `sheet.ply` without a band of 2 ribbon widths around the tear,
    and one ribbon per side filling its half of the band, u = y / H along the tear, v from 0 at
    the sheet side to 1 at the tear. Alpha maps are `alpha(u, v)` at texel centres (or one
    function per side from `alpha_per_side`)."""
    g, mid = RIBBON_FRACTION * scene.sheet.width, scene.sheet.width / 2
    uc, vc = _texel_centres()
    sides = []
    for side, (x_sheet, x_tear) in enumerate(((mid - g, mid), (mid + g, mid))):
        fn = alpha_per_side[side] if alpha_per_side is not None else alpha
        # faces counter-clockwise in uv as in xy (either works: the BSDF is two-sided)
        sides.append((x_sheet, x_tear, 4, fn(uc, vc), x_tear < x_sheet))
    _write_band_fixture(out, scene, step, sides, g)


def write_closed_fixture(out: str | Path, scene: Any, step: int = 0, alpha: AlphaFn = teeth_alpha) -> None:
    """A crack along x = W/2 that is still closed: both sides' ribbons cover the same band
    [W/2 − g, W/2 + g] in one plane (as at every crack tip), side 0 with v = 0 at x = W/2 − g and
    `alpha`, side 1 with v = 0 at x = W/2 + g and the exact complement 1 − alpha at the same rest
    point. Rendered right, the band is all paper: no slot, no z-fighting."""
    g, mid = RIBBON_FRACTION * scene.sheet.width, scene.sheet.width / 2
    uc, vc = _texel_centres()
    sides = [(mid - g, mid + g, 8, alpha(uc, vc), False),
             (mid + g, mid - g, 8, 1.0 - alpha(uc, 1.0 - vc), False)]
    _write_band_fixture(out, scene, step, sides, 2 * g)
