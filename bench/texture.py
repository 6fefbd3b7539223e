"""Benchmark hook of the texture stage for `make bench`: turbulence throughput."""
from __future__ import annotations

import time

import numpy as np

from pipeline.texture.edge import FIBRE_STRETCH, texel_grid
from pipeline.texture.noise import noise_table, turbulence_grid


def bench_turbulence(n_texels: int = 2_000_000, octaves: int = 5, repeats: int = 3) -> float:
    """Throughput (Mtexel/s, best of `repeats`) of an `octaves`-octave turbulence bake on a texel
    grid of the default scene's settings: 80 rows across a 2 mm fringe of 25 µm texels, octave 0
    with the outline's period (4 mm) along s and FIBRE_STRETCH times that across (all 5 octaves
    are above the 2-texel clamp)."""
    from pipeline.scene import Texture

    tex = Texture()
    grid = texel_grid(0.0, n_texels / max(int(round(tex.fringe_width / tex.texel_size)), 1) * tex.texel_size,
                      tex.texel_size, tex.fringe_width)
    xs, ys = grid.s_centres() / tex.noise_scale, grid.lambda_rows() / (FIBRE_STRETCH * tex.noise_scale)
    table = noise_table(0, 0, 1)
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        turbulence_grid(xs, ys, table, octaves)
        best = min(best, time.perf_counter() - t0)
    return grid.nu * grid.nv / best / 1e6
