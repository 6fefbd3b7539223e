"""Perlin gradient noise and turbulence for the torn-edge textures (paper §3.4, eq. 9).

Owns the noise primitives, nothing else: a seeded permutation table (`NoiseTable`), 2D Perlin
gradient noise at arbitrary points (`perlin`), turbulence n_t(x) = Σ_{i<n} |noise(2ⁱ x)| / 2ⁱ at
arbitrary points (`turbulence`, the literal sum) and on a tensor grid of texel centres
(`turbulence_grid`, the fast path the texture bake uses; equal to `turbulence` up to float32
rounding), and the pbrt-style octave clamp (`octaves_kept`).

Determinism: every value is computed with element-wise IEEE operations only (+, −, ×, floor, abs;
no exp/sin/sum whose SIMD and scalar paths may round differently), so a texel's value depends on its
coordinates alone, not on the size of the array it is baked in: a growing crack keeps its old texels
bit for bit.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Largest |perlin(x)| for unit gradients and the quintic fade (√(N/4) for N = 2 dimensions).
PERLIN_BOUND = float(np.sqrt(0.5))
_TABLE_SIZE = 256


@dataclass(frozen=True, eq=False)
class NoiseTable:
    """A seeded Perlin lattice.

    perm: (512,) int64, the permutation of 0..255 written twice (so perm[perm[i] + j] needs no wrap).
    gx, gy: (512,) float32, the unit gradient of lattice hash perm[k], pre-composed with the outer
        permutation: the gradient at lattice point (i, j) is (gx, gy)[perm[i & 255] + (j & 255)].
    """

    perm: np.ndarray
    gx: np.ndarray
    gy: np.ndarray


def noise_table(*seed: int) -> NoiseTable:
    """The lattice for the integer seed words `seed` (e.g. scene seed, crack id, stream); the same
    words give the same table on every machine (numpy's PCG64 via SeedSequence)."""
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([int(s) for s in seed])))
    perm = rng.permutation(_TABLE_SIZE).astype(np.int64)
    perm2 = np.concatenate([perm, perm])
    # 256 evenly spaced gradient directions, dealt out by a second permutation.
    angle = 2.0 * np.pi * (rng.permutation(_TABLE_SIZE) + 0.5) / _TABLE_SIZE
    gx = np.cos(angle)[perm2].astype(np.float32)
    gy = np.sin(angle)[perm2].astype(np.float32)
    return NoiseTable(perm=perm2, gx=gx, gy=gy)


def fade(t: np.ndarray) -> np.ndarray:
    """Perlin's quintic fade 6t⁵ − 15t⁴ + 10t³ (same dtype as `t`)."""
    return t * t * t * (t * (t * 6 - 15) + 10)


def _lattice(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cell index (int64, wrapped to 0..255) and float32 fraction of float64 coordinates `x`."""
    x = np.asarray(x, dtype=np.float64)
    xi = np.floor(x)
    return xi.astype(np.int64) & (_TABLE_SIZE - 1), (x - xi).astype(np.float32)


def perlin(x: np.ndarray, y: np.ndarray, table: NoiseTable) -> np.ndarray:
    """2D Perlin gradient noise at points (x, y) (broadcast arrays, lattice units).

    Returns float32 of the broadcast shape, in [−PERLIN_BOUND, PERLIN_BOUND], exactly 0 at lattice
    points."""
    x, y = np.broadcast_arrays(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64))
    ix, fx = _lattice(x)
    iy, fy = _lattice(y)
    p, gx, gy = table.perm, table.gx, table.gy
    px0, px1 = p[ix], p[(ix + 1) & (_TABLE_SIZE - 1)]
    iy1 = (iy + 1) & (_TABLE_SIZE - 1)
    one = np.float32(1)

    def dot(k: np.ndarray, dx: np.ndarray, dy: np.ndarray) -> np.ndarray:
        return gx[k] * dx + gy[k] * dy

    d00 = dot(px0 + iy, fx, fy)
    d10 = dot(px1 + iy, fx - one, fy)
    d01 = dot(px0 + iy1, fx, fy - one)
    d11 = dot(px1 + iy1, fx - one, fy - one)
    u, v = fade(fx), fade(fy)
    a = d00 + u * (d10 - d00)
    b = d01 + u * (d11 - d01)
    return a + v * (b - a)


def turbulence(x: np.ndarray, y: np.ndarray, table: NoiseTable, octaves: int) -> np.ndarray:
    """Turbulence n_t(x, y) = Σ_{i<octaves} |perlin(2ⁱx, 2ⁱy)| / 2ⁱ (paper eq. 9), literally, at
    points (x, y) (broadcast arrays, lattice units of octave 0). float32, in [0, 2·PERLIN_BOUND)."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    total = np.zeros(np.broadcast_shapes(x.shape, y.shape), dtype=np.float32)
    for i in range(octaves):
        f = float(2 ** i)
        total += np.abs(perlin(x * f, y * f, table)) * np.float32(1.0 / f)
    return total


def _octave_grid(xs: np.ndarray, ys: np.ndarray, table: NoiseTable, weight: float) -> np.ndarray:
    """weight · |perlin| on the grid (xs, ys): (len(xs), len(ys)) float32 (note: x is axis 0).

    Inside one lattice cell the noise is (a + c·u)·fx + (b + d·u) with u = fade(fx), where a, b, c, d
    depend on the row and the cell only; they are computed per (cell, row) and copied out to the
    columns of that cell, which needs a third of the operations of a direct evaluation."""
    ix, fx = _lattice(xs)
    iy, fy = _lattice(ys)
    cells, first, col_cell = np.unique(ix, return_index=True, return_inverse=True)
    fxc, uc = fx[:, None], fade(fx)[:, None]
    p, gx, gy = table.perm, table.gx, table.gy
    m = _TABLE_SIZE - 1
    px0 = p[cells][:, None]
    px1 = p[(cells + 1) & m][:, None]
    iy0, iy1 = iy[None, :], ((iy + 1) & m)[None, :]
    one = np.float32(1)
    fy0, fy1 = fy[None, :], fy[None, :] - one
    v = fade(fy)[None, :]
    w = np.float32(weight)
    # Gradients at the cell's four corners, per (cell, row).
    k00, k10, k01, k11 = px0 + iy0, px1 + iy0, px0 + iy1, px1 + iy1
    gx00, gx10, gx01, gx11 = gx[k00], gx[k10], gx[k01], gx[k11]
    c00 = gy[k00] * fy0
    c01 = gy[k01] * fy1
    c10 = gy[k10] * fy0 - gx10
    c11 = gy[k11] * fy1 - gx11
    vm = one - v
    a = (vm * gx00 + v * gx01) * w
    b = (vm * c00 + v * c01) * w
    c = (vm * (gx10 - gx00) + v * (gx11 - gx01)) * w
    d = (vm * (c10 - c00) + v * (c11 - c01)) * w
    del first
    # Row copies (axis 0 is x): one contiguous row of len(ys) per texel column.
    A, B, C, D = (np.take(q, col_cell, axis=0) for q in (a, b, c, d))
    C *= uc
    A += C
    A *= fxc
    D *= uc
    B += D
    A += B
    return np.abs(A, out=A)


def turbulence_grid(xs: np.ndarray, ys: np.ndarray, table: NoiseTable, octaves: int) -> np.ndarray:
    """`turbulence` on the tensor grid xs × ys (lattice units of octave 0).

    xs: (nx,) float64, ys: (ny,) float64. Returns (ny, nx) float32, row j ↔ ys[j], column i ↔ xs[i];
    equal to turbulence(xs[None, :], ys[:, None]) up to float32 rounding, and bit-identical for a
    texel whatever the extent of the grid it is baked in."""
    xs = np.asarray(xs, dtype=np.float64)
    ys = np.asarray(ys, dtype=np.float64)
    total = np.zeros((len(xs), len(ys)), dtype=np.float32)
    for i in range(octaves):
        f = float(2 ** i)
        total += _octave_grid(xs * f, ys * f, table, 1.0 / f)
    return np.ascontiguousarray(total.T)


def octaves_kept(octaves: int, period: float, texel_size: float) -> int:
    """Octaves of a noise whose octave 0 has `period` (m) that a texel grid of `texel_size` (m) can
    show: octave i (period / 2ⁱ) is kept while its period spans at least 2 texels (pbrt's clamp)."""
    if period < 2.0 * texel_size:
        return 0
    return int(min(octaves, np.floor(np.log2(period / (2.0 * texel_size))) + 1))
