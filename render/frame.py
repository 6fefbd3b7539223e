"""Rendering one frame: step inputs → Mitsuba → `frames/frame_NNNN.exr` (float32 RGBA, linear
Rec.709, header: variant, spp, seed, scene digest; written atomically, no time stamps, so the same
inputs on the same variant and machine give byte-identical files)."""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from pipeline.errors import StageError
from pipeline.io.atomic import remove_stale_temps
from pipeline.io.exr import write_exr
from pipeline.io.layout import Layout
from pipeline.io.versions import stage_versions

from .assemble import camera, scene_dict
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


def frame_header(scene: Any, variant: str, spp: int, step: int, preview: bool) -> dict[str, str]:
    """The EXR header attributes of a frame (strings; nothing that changes from run to run), with
    the versions of tearsheet and of the libraries that rendered it (`<name>_version`)."""
    import mitsuba as mi

    header = {"variant": variant, "spp": str(spp), "seed": str(scene.simulation.seed),
              "scene_digest": scene.digest, "scene": scene.name, "step": str(step),
              "preview": "1" if preview else "0"}
    header.update({f"{name}_version": version for name, version in stage_versions("render").items()})
    header["mitsuba_version"] = mi.__version__  # the module that ran (the distribution's says the same)
    return header


# Samples per mi.render call: larger wavefronts overflow Mitsuba's 32-bit sample indices (crash)
# and give no progress; a frame above this is rendered in equal passes and averaged.
MAX_PASS_SAMPLES = 2 ** 25
PASS_SEED_STRIDE = 0x9E3779B9  # pass k uses seed + k * stride (mod 2^32): distinct, reproducible


def passes(width: int, height: int, spp: int) -> int:
    """The fewest passes, a divisor of spp, that keep each pass under MAX_PASS_SAMPLES."""
    for n in range(1, spp + 1):
        if spp % n == 0 and width * height * (spp // n) <= MAX_PASS_SAMPLES:
            return n
    return spp


def render_image(mi_scene: Any, seed: int, spp: int, log: Callable[[str], None] = print) -> np.ndarray:
    """mi.render → (h, w, 4) float32 RGBA (row 0 at the top), in passes for large frames."""
    import mitsuba as mi

    width, height = mi_scene.sensors()[0].film().size()
    n = passes(width, height, spp)
    if n == 1:
        return np.array(mi.render(mi_scene, seed=seed, spp=spp), dtype=np.float32)
    total = np.zeros((height, width, 4))
    for k in range(n):
        total += np.array(mi.render(mi_scene, seed=(seed + k * PASS_SEED_STRIDE) % 2 ** 32, spp=spp // n))
        log(f"  pass {k + 1}/{n} done")
    return (total / n).astype(np.float32)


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
    try:
        mi_scene = mi.load_dict(scene_dict(scene, inputs, preview))
    except RenderError:
        raise
    except RuntimeError as exc:  # Mitsuba's plugin errors (clip planes, bad values) are plain RuntimeErrors
        raise StageError(f"frame {step}: Mitsuba cannot build the scene: {_first_line(exc)}") from None
    cam = camera(scene, preview)
    t3 = time.perf_counter()
    log(f"frame {step}: rendering {cam.width}x{cam.height} px at {cam.spp} spp on {variant} "
        f"({len(inputs.ribbons)} ribbon(s))")
    try:
        rgba = render_image(mi_scene, scene.simulation.seed, cam.spp, log)
    except RuntimeError as exc:
        raise StageError(f"frame {step}: Mitsuba failed to render: {_first_line(exc)}") from None
    t4 = time.perf_counter()
    finite = np.isfinite(rgba)
    if not finite.all():
        raise StageError(f"frame {step}: {int(finite.size - np.count_nonzero(finite))} non-finite pixel value(s) "
                         f"in the render; nothing written to {dest}")
    write_exr(dest, {c: rgba[:, :, i] for i, c in enumerate("RGBA")},
              frame_header(scene, variant, cam.spp, step, preview))
    t5 = time.perf_counter()
    stats = FrameStats(str(dest), variant, cam.width, cam.height, cam.spp,
                       t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4)
    log(f"frame {step}: done in {t5 - t0:.2f} s (render {stats.render_s:.2f} s, "
        f"{stats.samples_per_s / 1e6:.2f} Msamples/s; other {stats.overhead_s:.2f} s) -> {dest}")
    return stats
