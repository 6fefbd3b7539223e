"""Benchmark hook for `make bench`: time one frame at the scene's settings and split it into the
time inside `mi.render` and the time outside it (variant choice, loading, scene building, writing)."""
from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

from pipeline.io.layout import frame_name
from render.frame import render_frame


def frame_stats(scene: Any, step: int, out: str | Path, preview: bool = False) -> dict:
    """Render step `step` of `scene` from build folder `out` (to a temporary file, leaving the
    build untouched) and return its timings: seconds inside and outside mi.render, samples/s and
    the overhead as a percentage of the render time."""
    with tempfile.TemporaryDirectory(prefix="tearsheet-bench-") as tmp:
        s = render_frame(scene, out, step, preview=preview, log=lambda line: None,
                         dest=Path(tmp) / frame_name(step))
    return {"variant": s.variant, "width": s.width, "height": s.height, "spp": s.spp,
            "samples": s.samples, "render_s": s.render_s, "outside_s": s.overhead_s,
            "variant_s": s.variant_s, "load_s": s.load_s, "build_s": s.build_s, "write_s": s.write_s,
            "samples_per_s": s.samples_per_s, "overhead_percent": 100.0 * s.overhead_s / s.render_s}
