"""Rendering one frame: step inputs → Mitsuba → `frames/frame_NNNN.exr`: float32 RGBA (a real,
premultiplied matte: torn gaps and the surroundings have A = 0), linear Rec.709, the AOV layers of
`render.aov` (`albedo`, `N`, `Z`, `P`, `crack`, `piece`), with `[render] denoise` the denoised beauty
in RGB and the noisy one in `noisy.R/G/B`; header: variant, spp, seed, scene digest, Rec.709
chromaticities and the camera (`worldToCamera`, `worldToNDC`, m). Written atomically with no time
stamps, so the same inputs on the same variant and machine give byte-identical files.

Large frames are rendered in horizontal tiles (film crop windows, each at the full spp with the
same seed), so every pixel keeps one unbroken low-discrepancy sequence; only a frame whose single
row exceeds the per-call sample budget falls back to sample passes, and the log says so."""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from pipeline.errors import StageError
from pipeline.io.atomic import remove_stale_temps
from pipeline.io.atomic import atomic_path
from pipeline.io.layout import Layout
from pipeline.io.versions import stage_versions

from .aov import aov_layers
from .assemble import SAMPLER_ROUNDING, camera, sampler_spp, scene_dict, sensor_dict, sheet_centre, world_to_camera, camera_to_ndc
from .errors import RenderError
from .inputs import read_step
from .variant import choose_variant


@dataclass(frozen=True)
class FrameStats:
    """Timings of one frame (s) and its sample count; `render_s` is the time inside `mi.render`."""

    path: str
    variant: str
    width: int
    height: int
    spp: int
    variant_s: float
    load_s: float
    build_s: float
    render_s: float
    write_s: float

    @property
    def samples(self) -> int:
        return self.width * self.height * self.spp

    @property
    def overhead_s(self) -> float:
        return self.variant_s + self.load_s + self.build_s + self.write_s

    @property
    def samples_per_s(self) -> float:
        return self.samples / self.render_s if self.render_s > 0 else float("inf")


REC709_CHROMATICITIES = (0.64, 0.33, 0.30, 0.60, 0.15, 0.06, 0.3127, 0.3290)  # R, G, B, white (x, y)


def frame_seed(scene: Any, step: int) -> int:
    """The sampler seed of frame `step`: [simulation].seed, or with `[render] seed_per_frame` a
    32-bit hash of (seed, step) (numpy SeedSequence: the same on every machine)."""
    if not scene.render.seed_per_frame:
        return int(scene.simulation.seed)
    return int(np.random.SeedSequence([int(scene.simulation.seed), int(step)]).generate_state(1)[0])


def frame_header(scene: Any, variant: str, spp: int, step: int, preview: bool, seed: int | None = None,
                 cam: Any = None) -> dict[str, Any]:
    """The EXR header attributes of a frame (nothing that changes from run to run), with the
    versions of tearsheet and of the libraries that rendered it (`<name>_version`), the Rec.709
    chromaticities and, given `cam`, its `worldToCamera` and `worldToNDC` matrices (m; OpenEXR's
    row-vector convention: p_camera = p_world · M)."""
    import mitsuba as mi

    header: dict[str, Any] = {"variant": variant, "spp": str(spp),
                              "seed": str(scene.simulation.seed if seed is None else seed),
                              "scene_digest": scene.digest, "scene": scene.name, "step": str(step),
                              "preview": "1" if preview else "0", "background": " ".join(map(repr, scene.render.background))}
    header.update({f"{name}_version": version for name, version in stage_versions("render").items()})
    header["mitsuba_version"] = mi.__version__  # the module that ran (the distribution's says the same)
    header["chromaticities"] = REC709_CHROMATICITIES
    if cam is not None:
        w2c = world_to_camera(cam)
        header["worldToCamera"] = np.ascontiguousarray(w2c.T, np.float32)
        header["worldToNDC"] = np.ascontiguousarray((camera_to_ndc(cam) @ w2c).T, np.float32)
    return header


def write_frame(path: str | Path, channels: dict[str, np.ndarray], header: dict[str, Any]) -> None:
    """(h, w) float32 `channels` and typed `header` attributes as a ZIP EXR, atomically."""
    import OpenEXR

    hdr = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    hdr.update(header)
    chans = {k: np.ascontiguousarray(a, dtype=np.float32) for k, a in channels.items()}
    with atomic_path(Path(path)) as tmp:
        with OpenEXR.File(hdr, chans) as f:
            f.write(str(tmp))


# Samples per mi.render call: larger wavefronts overflow Mitsuba's 32-bit sample indices (crash)
# and give no progress; a frame above this is rendered in tiles of rows (or, failing that, passes).
MAX_PASS_SAMPLES = 2 ** 25
PASS_SEED_STRIDE = 0x9E3779B9  # pass k uses seed + k * stride (mod 2^32): distinct, reproducible


def passes(width: int, height: int, spp: int) -> int:
    """The fewest sample passes, a divisor of spp, that keep one row of pixels under MAX_PASS_SAMPLES
    (1 unless a single row is too big: tiles of rows do the rest)."""
    for n in range(1, spp + 1):
        if spp % n == 0 and width * (spp // n) <= MAX_PASS_SAMPLES:
            return n
    return spp


def tiles(width: int, height: int, spp: int) -> list[tuple[int, int]]:
    """Row ranges (y0, y1) of the tiles of a frame, each under MAX_PASS_SAMPLES samples."""
    rows = max(1, MAX_PASS_SAMPLES // max(1, width * spp))
    return [(y, min(height, y + rows)) for y in range(0, height, rows)]


def render_image(mi_scene: Any, seed: int, spp: int, log: Callable[[str], None] = print,
                 cam: Any = None, centre: Any = None, sampler: str = "independent") -> np.ndarray:
    """mi.render → (h, w, 4) float32 RGBA (row 0 at the top). A frame over MAX_PASS_SAMPLES is
    rendered in tiles of rows of the sensor `cam` (needs `cam`, `centre`, `sampler`), each with the
    full spp and the same seed; only rows too long for one call are split into sample passes."""
    import mitsuba as mi

    width, height = mi_scene.sensors()[0].film().size()
    if width * height * spp <= MAX_PASS_SAMPLES or cam is None:
        n = passes(width, height, spp) if cam is None else 1
        if n == 1 and width * height * spp <= MAX_PASS_SAMPLES:
            return np.array(mi.render(mi_scene, seed=seed, spp=spp), dtype=np.float32)
    n = passes(width, height, spp)
    if n > 1:
        log(f"  {n} sample passes of {spp // n} spp with different seeds: the low-discrepancy spread "
            "holds within each pass only")
    parts = tiles(width, height, spp // n)
    image = np.zeros((height, width, 4))
    for i, (y0, y1) in enumerate(parts):
        sensor = mi.load_dict(sensor_dict(cam, centre, sampler, seed, crop=(0, y0, width, y1 - y0)))
        for k in range(n):
            image[y0:y1] += np.array(mi.render(mi_scene, sensor=sensor, seed=(seed + k * PASS_SEED_STRIDE) % 2 ** 32,
                                               spp=spp // n))
        log(f"  tile {i + 1}/{len(parts)} done")
    return (image / n).astype(np.float32)


def denoise(rgb: np.ndarray, albedo: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """Open Image Denoise (pyoidn) of (h, w, 3) premultiplied beauty with albedo and normal guides
    (h, w, 3) that honour the torn outline (`render.aov`); RenderError when pyoidn is missing."""
    try:
        import pyoidn
    except ImportError:
        raise RenderError("[render].denoise = true needs the optional package pyoidn "
                          "(make setup installs it; or pip install pyoidn)") from None
    f32 = lambda a: np.ascontiguousarray(a, np.float32)  # noqa: E731
    return np.asarray(pyoidn.denoise(f32(rgb), f32(albedo), f32(normal), hdr=True), np.float32)


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def render_frame(scene: Any, out: str | Path, step: int, preview: bool = False,
                 log: Callable[[str], None] = print, dest: str | Path | None = None,
                 variant: str | None = None) -> FrameStats:
    """Render step `step` of `scene` from build folder `out` to `dest` (default
    OUT/frames/frame_NNNN.exr); `variant` overrides the run-time choice. Raises RenderError for
    missing or bad inputs, StageError (one line, nothing written) when Mitsuba fails or the frame
    holds a non-finite value. A temporary frame that a killed render left is removed first,
    unless its writer still runs."""
    import mitsuba as mi

    if not 0 <= step <= scene.simulation.steps:
        raise scene.error("[simulation].steps", f"step {step} is not one of the scene's steps 0..{scene.simulation.steps}")
    t0 = time.perf_counter()
    dest = Path(dest) if dest is not None else Layout(out).frame(step)
    removed = remove_stale_temps(dest.parent, dest.name)
    if removed:
        log(f"frame {step}: removed {len(removed)} stale temporary file(s) of a killed render")
    variant = choose_variant(variant, env={}, log=log) if variant else choose_variant(scene.render.variant, log=log)
    t1 = time.perf_counter()
    inputs = read_step(out, step, scene.stage_digest("texture"))
    t2 = time.perf_counter()
    seed = frame_seed(scene, step)
    try:
        mi_scene = mi.load_dict(scene_dict(scene, inputs, preview, seed=seed))
    except RenderError:
        raise
    except RuntimeError as exc:  # Mitsuba's plugin errors (clip planes, bad values) are plain RuntimeErrors
        raise StageError(f"frame {step}: Mitsuba cannot build the scene: {_first_line(exc)}") from None
    cam = camera(scene, preview, inputs.bounds)
    centre = sheet_centre(scene, inputs.bounds)
    spp = sampler_spp(scene.render.sampler, cam.spp)
    t3 = time.perf_counter()
    if spp != cam.spp:
        log(f"frame {step}: spp {cam.spp} rounded up to {spp} ({scene.render.sampler} takes "
            f"{SAMPLER_ROUNDING[scene.render.sampler]})")
    log(f"frame {step}: rendering {cam.width}x{cam.height} px at {spp} spp on {variant}, {scene.render.sampler} "
        f"seed {seed} ({len(inputs.ribbons)} ribbon(s))")
    try:
        rgba = render_image(mi_scene, seed, spp, log, cam, centre, scene.render.sampler)
        layers = aov_layers(mi_scene, cam, centre)
    except RuntimeError as exc:
        raise StageError(f"frame {step}: Mitsuba failed to render: {_first_line(exc)}") from None
    t4 = time.perf_counter()
    finite = np.isfinite(rgba)
    if not finite.all():
        raise StageError(f"frame {step}: {int(finite.size - np.count_nonzero(finite))} non-finite pixel value(s) "
                         f"in the render; nothing written to {dest}")
    channels = {c: rgba[:, :, i] for i, c in enumerate("RGBA")}
    if scene.render.denoise:
        albedo = np.stack([layers[f"albedo.{c}"] for c in "RGB"], axis=-1)
        normal = np.stack([layers[f"N.{c}"] for c in "XYZ"], axis=-1) * layers["coverage"][..., None]
        clean = denoise(rgba[:, :, :3], albedo, normal)
        channels.update({f"noisy.{c}": rgba[:, :, i] for i, c in enumerate("RGB")})
        channels.update({c: clean[:, :, i] for i, c in enumerate("RGB")})
        log(f"frame {step}: denoised (Open Image Denoise, albedo + normal guides); noisy beauty kept as noisy.RGB")
    channels.update({k: v for k, v in layers.items() if k != "coverage"})
    write_frame(dest, channels, frame_header(scene, variant, spp, step, preview, seed, cam))
    t5 = time.perf_counter()
    stats = FrameStats(str(dest), variant, cam.width, cam.height, spp,
                       t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4)
    log(f"frame {step}: done in {t5 - t0:.2f} s (render {stats.render_s:.2f} s, "
        f"{stats.samples_per_s / 1e6:.2f} Msamples/s; other {stats.overhead_s:.2f} s) -> {dest}")
    return stats
