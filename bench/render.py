"""Benchmark hook for `make bench`: time one frame at the scene's settings and split it into the
time inside `mi.render` (with the AOV pass) and the time outside it (variant choice, loading, scene
building with the fringe cut, writing), and measure the beauty's relative noise."""
from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.io.layout import frame_name
from render.frame import render_frame


def noise_percent(scene: Any, step: int, out: str | Path, seeds: tuple[int, int] = (1, 2)) -> float:
    """Relative noise (%) of the beauty on paper pixels (A = 1) at the scene's spp: the standard
    deviation of the difference of two seeds' renders / √2 / their mean (12.6 % at 64 spp with the
    independent sampler and uniform emitter choice, before issue 15)."""
    import mitsuba as mi

    from render.assemble import sampler_spp, scene_dict
    from render.inputs import read_step

    ms = mi.load_dict(scene_dict(scene, read_step(out, step)))
    spp = sampler_spp(scene.render.sampler, scene.render.spp)
    a, b = (np.array(mi.render(ms, seed=s, spp=spp)) for s in seeds)
    paper = a[:, :, 3] == 1
    return float(100 * np.std((a - b)[:, :, :3][paper]) / np.sqrt(2) / np.mean(a[:, :, :3][paper]))


def frame_stats(scene: Any, step: int, out: str | Path, preview: bool = False, noise: bool = True) -> dict:
    """Render step `step` of `scene` from build folder `out` (to a temporary file, leaving the
    build untouched) and return its timings: seconds inside and outside mi.render, samples/s, the
    overhead as a percentage of the render time and (with `noise`) the relative noise in %."""
    with tempfile.TemporaryDirectory(prefix="tearsheet-bench-") as tmp:
        s = render_frame(scene, out, step, preview=preview, log=lambda line: None,
                         dest=Path(tmp) / frame_name(step))
    stats = {"variant": s.variant, "width": s.width, "height": s.height, "spp": s.spp,
             "samples": s.samples, "render_s": s.render_s, "outside_s": s.overhead_s,
             "variant_s": s.variant_s, "load_s": s.load_s, "build_s": s.build_s, "write_s": s.write_s,
             "samples_per_s": s.samples_per_s, "overhead_percent": 100.0 * s.overhead_s / s.render_s}
    if noise and not preview:
        stats["noise_percent"] = noise_percent(scene, step, out)
    return stats
