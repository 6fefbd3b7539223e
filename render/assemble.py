"""Scene assembly: one step's inputs plus the scene's `[render]` settings → a Mitsuba scene dict.

The default look (constants in `LOOK`): a perspective camera in front of the sheet (framing it
unless `[render] camera_position` / `camera_target` say otherwise), a square key light in front and
above, a square back light behind and below (both outside the camera's view, so the background
seen around and through the sheet is the constant environment of radiance `[render] background`),
the paper BSDF on the sheet, the paper BSDF inside a `mask` with its alpha map on each ribbon, a box
reconstruction filter, an independent sampler and a path tracer.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .inputs import MeshData, StepInputs
from .paper import masked, paper_bsdf, register


@dataclass(frozen=True)
class Look:
    # The derived camera distance leaves this much room around the rest sheet (1 = sheet fills the
    # frame): torn pieces swing outwards, and the camera stays put for the whole shot.
    frame_margin: float = 1.4
    # Lights sit this many camera distances from the sheet centre and are this many camera distances
    # wide, in directions (polar angle from +z, azimuth from +x; degrees) from the sheet centre: the
    # key light in front and above, the back light behind and below, mirror images through the
    # sheet. Chosen as the brightest placement outside the view of the derived camera for image
    # aspects 4:3, 3:4, 1:1 and 2:1 with each light wholly on its side of the sheet plane (each
    # gives the sheet centre an irradiance of ≈ 0.24 × its radiance).
    light_distance: float = 1.2
    light_size: float = 1.0
    key_direction: tuple[float, float] = (64.0, 90.0)
    back_direction: tuple[float, float] = (116.0, -90.0)
    max_depth: int = 8
    preview_divisor: int = 4
    preview_spp: int = 4
    # Clipping planes as fractions of the camera distance.
    near_clip: float = 1e-3
    far_clip: float = 1e3


LOOK = Look()


@dataclass(frozen=True)
class Camera:
    """Camera position and target (m), up vector, horizontal fov (deg), image size (px), spp."""

    origin: tuple[float, float, float]
    target: tuple[float, float, float]
    up: tuple[float, float, float]
    fov: float
    width: int
    height: int
    spp: int


def sheet_centre(scene: Any) -> np.ndarray:
    return np.array([scene.sheet.width / 2, scene.sheet.height / 2, 0.0])


def framing_distance(scene: Any, width: int, height: int) -> float:
    """Distance (m) from the sheet centre at which the sheet fills the view, times the margin."""
    tan_x = math.tan(math.radians(scene.render.fov) / 2)
    tan_y = tan_x * height / width
    return LOOK.frame_margin * max(scene.sheet.width / 2 / tan_x, scene.sheet.height / 2 / tan_y)


def camera(scene: Any, preview: bool = False) -> Camera:
    """The camera of `scene` (derived position/target where the scene leaves them out)."""
    r = scene.render
    width, height, spp = r.width, r.height, r.spp
    if preview:
        width = max(1, width // LOOK.preview_divisor)
        height = max(1, height // LOOK.preview_divisor)
        spp = min(spp, LOOK.preview_spp)
    target = np.array(r.camera_target) if r.camera_target is not None else sheet_centre(scene)
    if r.camera_position is not None:
        origin = np.array(r.camera_position)
    else:
        origin = target + np.array([0.0, 0.0, framing_distance(scene, r.width, r.height)])
    view = target - origin
    # y is up in the image unless the camera looks along y (then -z is).
    up = (0.0, 1.0, 0.0) if abs(view[1]) < 0.999 * np.linalg.norm(view) else (0.0, 0.0, -1.0)
    return Camera(tuple(origin), tuple(target), up, r.fov, width, height, spp)


def _direction(polar_deg: float, azimuth_deg: float) -> np.ndarray:
    p, a = math.radians(polar_deg), math.radians(azimuth_deg)
    return np.array([math.sin(p) * math.cos(a), math.sin(p) * math.sin(a), math.cos(p)])


def light_rectangles(scene: Any) -> list[tuple[str, np.ndarray, float, float]]:
    """(name, centre (3,) m, side length m, radiance) of the key and back lights (radiance > 0 only)."""
    c = sheet_centre(scene)
    d = framing_distance(scene, scene.render.width, scene.render.height)
    lights = []
    for name, direction, radiance in (("key_light", LOOK.key_direction, scene.render.key_light),
                                      ("back_light", LOOK.back_direction, scene.render.back_light)):
        if radiance > 0:
            lights.append((name, c + LOOK.light_distance * d * _direction(*direction), LOOK.light_size * d, radiance))
    return lights


def mesh_shape(mesh: MeshData, bsdf: dict) -> Any:
    """A Mitsuba mesh built from arrays (no file round trip), with `bsdf` (a scene-dict entry)."""
    import mitsuba as mi

    props = mi.Properties()
    props["bsdf"] = mi.load_dict(bsdf)
    shape = mi.Mesh(mesh.name, len(mesh.positions), len(mesh.faces), props, False, True)
    params = mi.traverse(shape)
    params["vertex_positions"] = mi.Float(np.ascontiguousarray(mesh.positions, np.float32).ravel())
    params["faces"] = mi.UInt32(np.ascontiguousarray(mesh.faces, np.uint32).ravel())
    params["vertex_texcoords"] = mi.Float(np.ascontiguousarray(mesh.uv, np.float32).ravel())
    params.update()
    return shape


def alpha_texture(alpha: np.ndarray) -> dict:
    """A bitmap texture of alpha map (nv, nu) float32. Mitsuba's bitmap texture maps row 0 to v ≈ 0
    and column 0 to u ≈ 0, the texture stage's convention, so the array goes in unflipped
    (test_render_mask.py::test_alpha_map_is_not_flipped proves it)."""
    import mitsuba as mi

    bitmap = mi.Bitmap(np.ascontiguousarray(alpha, np.float32)[:, :, None])
    return {"type": "bitmap", "bitmap": bitmap, "raw": True, "filter_type": "bilinear", "wrap_mode": "clamp"}


def scene_dict(scene: Any, inputs: StepInputs | None, preview: bool = False) -> dict:
    """The Mitsuba scene dict for `inputs` (None: no sheet, only camera, lights and background).
    Needs the variant to be set."""
    import mitsuba as mi

    register()
    cam = camera(scene, preview)
    r = scene.render
    distance = float(np.linalg.norm(np.subtract(cam.target, cam.origin)))
    d: dict[str, Any] = {
        "type": "scene",
        "integrator": {"type": "path", "max_depth": LOOK.max_depth},
        "sensor": {
            "type": "perspective",
            "fov": cam.fov,
            "fov_axis": "x",
            "near_clip": LOOK.near_clip * distance,
            "far_clip": LOOK.far_clip * distance,
            "to_world": mi.ScalarTransform4f().look_at(origin=cam.origin, target=cam.target, up=cam.up),
            "film": {"type": "hdrfilm", "width": cam.width, "height": cam.height, "pixel_format": "rgba",
                     "component_format": "float32", "rfilter": {"type": "box"}},
            "sampler": {"type": "independent", "sample_count": cam.spp, "seed": scene.simulation.seed},
        },
        "background": {"type": "constant", "radiance": {"type": "rgb", "value": list(r.background)}},
    }
    c = sheet_centre(scene).tolist()
    for name, centre, side, radiance in light_rectangles(scene):
        d[name] = {
            "type": "rectangle",
            # look_at points the rectangle's emitting +z face at the sheet centre.
            "to_world": mi.ScalarTransform4f().look_at(origin=centre.tolist(), target=c, up=[0, 0, 1])
            @ mi.ScalarTransform4f().scale([side / 2, side / 2, 1.0]),
            "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [radiance] * 3}},
        }
    if inputs is not None:
        paper = paper_bsdf(r.reflectance, r.transmittance)
        d["sheet"] = mesh_shape(inputs.sheet, paper)
        for ribbon in inputs.ribbons:
            d[ribbon.mesh.name] = mesh_shape(ribbon.mesh, masked(paper, alpha_texture(ribbon.alpha)))
    return d
