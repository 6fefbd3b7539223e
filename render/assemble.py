"""Scene assembly: one step's inputs plus the scene's `[render]` settings → a Mitsuba scene dict.

The default look (constants in `LOOK`): a perspective camera in front of the sheet (framing it
unless `[render] camera_position` / `camera_target` say otherwise), a square key light in front and
above, a square back light behind and below (both outside the camera's view, so the background
seen around and through the sheet is the constant environment of radiance `[render] background`),
the paper BSDF on the sheet, each ribbon's paper part cut into real triangles (`render.fringe`) with
the paper optics of its split depth per vertex, a box reconstruction filter, a low-discrepancy
sampler, emitters sampled in proportion to the light each sends the camera, and a path tracer that
hides the emitters from camera rays (so the alpha channel is a real, premultiplied matte).

Units: the Mitsuba scene is in millimetres about the shot's centre (`RENDER_UNIT`, `render_point`).
Mitsuba offsets every spawned ray by (1 + max|p|)·8.9e-5 scene units along the normal; in metres
that is 0.1 mm, the paper's whole thickness, while in millimetres about the centre it is ≤ 13 µm for
an A4 sheet (at most (1 + 149)·8.9e-5 mm).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .fringe import cut_fringe, thin_paper
from .inputs import MeshData, StepInputs
from .paper import paper_bsdf, register, vertex_paper_bsdf

RENDER_UNIT = 1000.0  # Mitsuba scene units per metre (millimetres)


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
    # Emitter sampling weights ∝ the radiance each light sends towards the camera: irradiance at
    # the sheet (area lights: this × radiance, see above; environment: π × radiance) times R on
    # the camera's side of the sheet, T on the far side (measured best ≈ key 6 : back 1 : env 2).
    light_irradiance: float = 0.24
    min_weight: float = 1e-3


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


Bounds = tuple[tuple[float, float, float], tuple[float, float, float]]


def sheet_centre(scene: Any, bounds: Bounds | None = None) -> np.ndarray:
    """The shot's centre (m): the centre of `bounds` (the whole shot's 3D box) or of the rest sheet."""
    if bounds is not None:
        return (np.array(bounds[0]) + np.array(bounds[1])) / 2
    return np.array([scene.sheet.width / 2, scene.sheet.height / 2, 0.0])


def framing_distance(scene: Any, width: int, height: int, bounds: Bounds | None = None) -> float:
    """Distance (m) from the shot's centre at which the sheet (or the xy extent of `bounds`, plus
    its depth towards the camera) fills the view, times the margin."""
    tan_x = math.tan(math.radians(scene.render.fov) / 2)
    tan_y = tan_x * height / width
    if bounds is None:
        sx, sy, depth = scene.sheet.width, scene.sheet.height, 0.0
    else:
        sx, sy, sz = np.array(bounds[1]) - np.array(bounds[0])
        depth = sz / 2
    return LOOK.frame_margin * max(sx / 2 / tan_x, sy / 2 / tan_y) + depth


def camera(scene: Any, preview: bool = False, bounds: Bounds | None = None) -> Camera:
    """The camera of `scene` (derived position/target where the scene leaves them out), in metres;
    `bounds`: the shot's 3D box (manifest), which the derived camera frames instead of the sheet."""
    r = scene.render
    width, height, spp = r.width, r.height, r.spp
    if preview:
        width = max(1, width // LOOK.preview_divisor)
        height = max(1, height // LOOK.preview_divisor)
        spp = min(spp, LOOK.preview_spp)
    target = np.array(r.camera_target) if r.camera_target is not None else sheet_centre(scene, bounds)
    if r.camera_position is not None:
        origin = np.array(r.camera_position)
    else:
        origin = target + np.array([0.0, 0.0, framing_distance(scene, r.width, r.height, bounds)])
    view = target - origin
    # y is up in the image unless the camera looks along y (then -z is).
    up = (0.0, 1.0, 0.0) if abs(view[1]) < 0.999 * np.linalg.norm(view) else (0.0, 0.0, -1.0)
    return Camera(tuple(origin), tuple(target), up, r.fov, width, height, spp)


def render_point(p: Any, centre: np.ndarray) -> np.ndarray:
    """Scene points (…, 3) m → Mitsuba scene units (mm about `centre`)."""
    return (np.asarray(p, np.float64) - centre) * RENDER_UNIT


def world_to_camera(cam: Camera) -> np.ndarray:
    """(4, 4) float64 world (m) → camera (m) matrix, column-vector convention, camera looking down
    its −z axis with +y up (OpenEXR's `worldToCamera` convention, transposed for row vectors)."""
    o, t, up = (np.asarray(v, np.float64) for v in (cam.origin, cam.target, cam.up))
    back = o - t
    back /= np.linalg.norm(back)
    right = np.cross(up, back)
    right /= np.linalg.norm(right)
    true_up = np.cross(back, right)
    m = np.eye(4)
    m[0, :3], m[1, :3], m[2, :3] = right, true_up, back
    m[:3, 3] = -m[:3, :3] @ o
    return m


def camera_to_ndc(cam: Camera) -> np.ndarray:
    """(4, 4) camera (m) → NDC perspective matrix (OpenGL-style, near/far of the scene's clip planes)."""
    distance = float(np.linalg.norm(np.subtract(cam.target, cam.origin)))
    n, f = LOOK.near_clip * distance, LOOK.far_clip * distance
    sx = 1.0 / math.tan(math.radians(cam.fov) / 2)
    sy = sx * cam.width / cam.height
    return np.array([[sx, 0, 0, 0], [0, sy, 0, 0], [0, 0, -(f + n) / (f - n), -2 * f * n / (f - n)], [0, 0, -1, 0]])


def _direction(polar_deg: float, azimuth_deg: float) -> np.ndarray:
    p, a = math.radians(polar_deg), math.radians(azimuth_deg)
    return np.array([math.sin(p) * math.cos(a), math.sin(p) * math.sin(a), math.cos(p)])


def light_rectangles(scene: Any, bounds: Bounds | None = None) -> list[tuple[str, np.ndarray, float, float]]:
    """(name, centre (3,) m, side length m, radiance) of the key and back lights (radiance > 0 only)."""
    c = sheet_centre(scene, bounds)
    d = framing_distance(scene, scene.render.width, scene.render.height, bounds)
    lights = []
    for name, direction, radiance in (("key_light", LOOK.key_direction, scene.render.key_light),
                                      ("back_light", LOOK.back_direction, scene.render.back_light)):
        if radiance > 0:
            lights.append((name, c + LOOK.light_distance * d * _direction(*direction), LOOK.light_size * d, radiance))
    return lights


def emitter_weights(scene: Any, cam: Camera, bounds: Bounds | None = None) -> dict[str, float]:
    """Sampling weight per emitter name (`Look` comment): area lights by their irradiance at the
    sheet × R (same side of the sheet as the camera) or T (far side), the environment by π × its
    radiance × (R + T)."""
    r = scene.render
    refl, trans = float(np.mean(r.reflectance)), float(np.mean(r.transmittance))
    c = sheet_centre(scene, bounds)
    cam_side = np.sign(cam.origin[2] - c[2]) or 1.0
    weights = {}
    for name, centre, _side, radiance in light_rectangles(scene, bounds):
        same = np.sign(centre[2] - c[2]) == cam_side
        weights[name] = LOOK.light_irradiance * radiance * (refl if same else trans)
    weights["background"] = math.pi * float(np.mean(r.background)) * (refl + trans)
    top = max(weights.values()) or 1.0
    return {k: max(v / top, LOOK.min_weight) for k, v in weights.items()}


# What each sampler that rounds a sample count takes (`sampler_spp`), in the words the log uses
SAMPLER_ROUNDING = {"ldsampler": "powers of 4, at least 4", "multijitter": "full grids of ⌊√spp⌋ columns"}


def sampler_spp(sampler: str, spp: int) -> int:
    """The sample count `sampler` really takes for a request of `spp` (Mitsuba would round and warn;
    we round first and log it): ldsampler rounds up to a power of 4, at least 4; multijitter to a
    grid of ⌊√spp⌋ columns by as many rows as it takes; independent takes spp."""
    if sampler == "ldsampler":
        n = 4
        while n < spp:
            n *= 4
        return n
    if sampler == "multijitter":
        columns = math.isqrt(spp)
        return columns * -(-spp // columns)
    return spp


def mesh_shape(name: str, positions: np.ndarray, faces: np.ndarray, uv: np.ndarray, bsdf: dict,
               normals: np.ndarray | None = None, attributes: dict[str, np.ndarray] | None = None) -> Any:
    """A Mitsuba mesh from arrays (no file round trip): positions (n, 3) in scene units, faces
    (m, 3), uv (n, 2), optional vertex normals (n, 3) and per-vertex `attributes` (name → (n,) or
    (n, k) floats, names starting with "vertex_"), with `bsdf` (a scene-dict entry)."""
    import mitsuba as mi

    positions = np.ascontiguousarray(positions, np.float32)
    faces = solid_faces(positions, faces)
    props = mi.Properties()
    props["bsdf"] = mi.load_dict(bsdf)
    shape = mi.Mesh(name, len(positions), len(faces), props, normals is not None, True)
    for key, values in (attributes or {}).items():
        values = np.asarray(values, np.float32).reshape(len(positions), -1)
        shape.add_attribute(key, values.shape[1], np.ascontiguousarray(values).ravel())
    params = mi.traverse(shape)
    params["vertex_positions"] = mi.Float(np.ascontiguousarray(positions, np.float32).ravel())
    params["faces"] = mi.UInt32(np.ascontiguousarray(faces, np.uint32).ravel())
    params["vertex_texcoords"] = mi.Float(np.ascontiguousarray(uv, np.float32).ravel())
    if normals is not None:
        params["vertex_normals"] = mi.Float(np.ascontiguousarray(normals, np.float32).ravel())
    params.update()
    return shape


# Mitsuba finds a hit's barycentric weights (mesh attributes) from the Gram determinant of the edges
# at a face's first vertex, |e1|²|e2|² − (e1·e2)², in float32: for a thin triangle whose first vertex
# sits at a sharp corner that cancels to 0 (NaN attributes; a 52 mm × 0.0125 mm fringe strip did).
# Each face therefore starts at its corner of largest sine, where the determinant is best
# conditioned (a right-angled sliver is exact there), and a face whose determinant is still below
# this fraction of |e1|²|e2|² (every angle within 0.06° of 0 or 180°: it covers nothing) is dropped.
GRAM_FLOOR = 1e-6


def solid_faces(positions: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """`faces` (m, 3) as Mitsuba can shade them from float32 `positions` (n, 3) (scene units): each
    rotated (winding kept) to start at its corner of largest sine, without the faces whose float32
    Gram determinant there is below GRAM_FLOOR of its scale (no area to show; NaN in Mitsuba)."""
    p = np.asarray(positions, np.float32)
    f = np.asarray(faces)
    if len(f) == 0:
        return f
    rolled = [np.roll(f, -k, axis=1) for k in range(3)]
    gram, scale = [], []
    for g in rolled:
        e1 = p[g[:, 1]] - p[g[:, 0]]
        e2 = p[g[:, 2]] - p[g[:, 0]]
        a11, a22, a12 = (np.einsum("ij,ij->i", e1, e1), np.einsum("ij,ij->i", e2, e2),
                         np.einsum("ij,ij->i", e1, e2))
        gram.append(a11 * a22 - a12 * a12)  # float32, as Mitsuba computes it
        scale.append(a11 * a22)
    gram, scale = np.stack(gram, 1), np.stack(scale, 1)
    ratio = np.where(scale > 0, gram / np.where(scale > 0, scale, 1), -1.0)
    best = np.argmax(ratio, axis=1)
    out = np.stack(rolled, 1)[np.arange(len(f)), best]
    return out[ratio[np.arange(len(f)), best] > GRAM_FLOOR]


def sheet_pieces(mesh: MeshData) -> np.ndarray:
    """(n,) piece id per vertex, from 1: the connected components of the sheet's triangles, numbered
    in the order of their smallest rest point (u, then v), so ids stay put while pieces break off."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = len(mesh.positions)
    f = mesh.faces.astype(np.int64)
    rows = np.concatenate([f[:, 0], f[:, 1], f[:, 2]])
    cols = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
    count, label = connected_components(coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n)), directed=False)
    key = np.lexsort((mesh.uv[:, 1], mesh.uv[:, 0]))  # vertices by rest position
    first = np.full(count, n)
    np.minimum.at(first, label[key], np.arange(n))
    rank = np.empty(count, np.int64)
    rank[np.argsort(first)] = np.arange(count)
    return (rank[label] + 1).astype(np.float64)


def ribbon_pieces(ribbon_mesh: MeshData, points: np.ndarray, sheet: MeshData, sheet_piece: np.ndarray) -> np.ndarray:
    """(p,) piece id of fringe points (p, 3) m: that of the sheet vertex nearest to the ribbon's
    inner-edge point (v = 0) of the nearest joint (its own paper, never the facing side's)."""
    from scipy.spatial import cKDTree

    inner = ribbon_mesh.uv[:, 1] <= 1e-6
    if not inner.any() or len(sheet.positions) == 0:
        return np.ones(len(points))
    _, nearest_sheet = cKDTree(sheet.positions).query(ribbon_mesh.positions[inner])
    piece_inner = sheet_piece[nearest_sheet]
    _, nearest_inner = cKDTree(ribbon_mesh.positions[inner]).query(points)
    return piece_inner[nearest_inner]


def shape_attributes(r: np.ndarray, t: np.ndarray, crack: np.ndarray, piece: np.ndarray) -> dict[str, np.ndarray]:
    """The per-vertex attributes every shape carries (the AOVs and the fringe BSDF read them)."""
    return {"vertex_reflectance": r, "vertex_transmittance": t, "vertex_crack": crack, "vertex_piece": piece}


def sheet_shapes(scene: Any, inputs: StepInputs, centre: np.ndarray) -> dict[str, Any]:
    """The sheet and its cut fringes as Mitsuba shapes, keyed by scene-dict name."""
    r = scene.render
    sheet = inputs.sheet
    n = len(sheet.positions)
    piece = sheet_pieces(sheet)
    shapes = {"sheet": mesh_shape("sheet", render_point(sheet.positions, centre), sheet.faces, sheet.uv,
                                  paper_bsdf(r.reflectance, r.transmittance), sheet.normals,
                                  shape_attributes(np.tile(r.reflectance, (n, 1)), np.tile(r.transmittance, (n, 1)),
                                                   np.zeros(n), piece))}
    for ribbon in inputs.ribbons:
        m = ribbon.mesh
        cut = cut_fringe(ribbon.alpha, m.uv, m.positions, m.faces.astype(np.int64), inputs.texel_size,
                         r.split_width, m.normals)
        if cut is None:
            continue
        refl, trans = thin_paper(r.reflectance, r.transmittance, cut.depth)
        attrs = shape_attributes(refl, trans, cut.depth, ribbon_pieces(m, cut.positions, sheet, piece))
        shapes[m.name] = mesh_shape(m.name, render_point(cut.positions, centre), cut.faces, cut.uv,
                                    vertex_paper_bsdf(), cut.normals, attrs)
    return shapes


def sensor_dict(cam: Camera, centre: np.ndarray, sampler: str, seed: int,
                crop: tuple[int, int, int, int] | None = None) -> dict:
    """The perspective sensor of `cam` in scene units; `crop` (x, y, width, height) px renders only
    that window of the film (same pixels, same per-pixel sample sequence as the whole film)."""
    import mitsuba as mi

    distance = float(np.linalg.norm(np.subtract(cam.target, cam.origin))) * RENDER_UNIT
    film = {"type": "hdrfilm", "width": cam.width, "height": cam.height, "pixel_format": "rgba",
            "component_format": "float32", "rfilter": {"type": "box"}}
    if crop is not None:
        film.update({"crop_offset_x": crop[0], "crop_offset_y": crop[1], "crop_width": crop[2], "crop_height": crop[3]})
    return {
        "type": "perspective",
        "fov": cam.fov,
        "fov_axis": "x",
        "near_clip": LOOK.near_clip * distance,
        "far_clip": LOOK.far_clip * distance,
        "to_world": mi.ScalarTransform4f().look_at(origin=render_point(cam.origin, centre).tolist(),
                                                   target=render_point(cam.target, centre).tolist(), up=list(cam.up)),
        "film": film,
        "sampler": {"type": sampler, "sample_count": sampler_spp(sampler, cam.spp), "seed": seed},
    }


def scene_dict(scene: Any, inputs: StepInputs | None, preview: bool = False, seed: int | None = None) -> dict:
    """The Mitsuba scene dict for `inputs` (None: no sheet, only camera, lights and background), in
    scene units (mm about the shot's centre). Needs the variant to be set."""
    import mitsuba as mi

    register()
    bounds = inputs.bounds if inputs is not None else None
    cam = camera(scene, preview, bounds)
    r = scene.render
    centre = sheet_centre(scene, bounds)
    weights = emitter_weights(scene, cam, bounds)
    d: dict[str, Any] = {
        "type": "scene",
        "integrator": {"type": "path", "max_depth": LOOK.max_depth, "hide_emitters": True},
        "sensor": sensor_dict(cam, centre, r.sampler, scene.simulation.seed if seed is None else seed),
        "background": {"type": "constant", "radiance": {"type": "rgb", "value": list(r.background)},
                       "sampling_weight": weights["background"]},
    }
    c = render_point(centre, centre).tolist()
    for name, light_centre, side, radiance in light_rectangles(scene, bounds):
        side_mm = side * RENDER_UNIT
        d[name] = {
            "type": "rectangle",
            # look_at points the rectangle's emitting +z face at the shot's centre.
            "to_world": mi.ScalarTransform4f().look_at(origin=render_point(light_centre, centre).tolist(), target=c,
                                                       up=[0, 0, 1])
            @ mi.ScalarTransform4f().scale([side_mm / 2, side_mm / 2, 1.0]),
            "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [radiance] * 3},
                        "sampling_weight": weights[name]},
        }
    if inputs is not None:
        d.update(sheet_shapes(scene, inputs, centre))
    return d
