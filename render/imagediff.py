"""Statistical image comparison that tolerates Monte Carlo noise (`python -m render diff A B`).

The statistic: a multi-scale pyramid of block t-tests on the difference image, with Holm's
family-wise correction.

1. D = A − B per pixel and channel (R, G, B, A). If A and B render the same scene (any seeds), every
   pixel of D has mean 0; only its variance, which differs from pixel to pixel, is unknown.
2. Tile D into square blocks of s × s pixels for s = `block`, 2·block, 4·block, … and one block
   holding the whole image. For each block and channel, with n pixels, mean d̄ and sample standard
   deviation σ̂ (estimated from the block's own pixels, so no variance image is needed):
       t = d̄ / sqrt(σ̂² / n + (ε · L)²),   p = 2 · P(T_{n−1} > |t|)   (Student t, n − 1 dof),
   where L is the block's mean of (|A| + |B|) / 2 and ε = `tolerance` (1e-3) a relative floor that
   absorbs float rounding and half-float references: a difference below ε·L is never significant.
   A zero denominator gives p = 1 when d̄ = 0 and p = 0 otherwise (an exact, noise-free change).
   Small blocks catch local changes (a moved edge, a missing texture); large ones catch weak
   changes everywhere (a slightly different BSDF) that no small block can show.
3. Holm's step-down procedure over all m block × channel p-values: sorted p₍ₖ₎ are rejected while
   p₍ₖ₎ ≤ α / (m − k + 1). The images differ when any test is rejected; the chance of calling two
   renders of the same scene different is then at most α (default 1e-3).

Also reported (not used for the verdict): the mean relative error of 4×4 block means and the
largest |t|. Fireflies do not trip the test: one outlier raises d̄ and σ̂/√n alike (|t| ≈ 1).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import stats

from pipeline.io.exr import ExrError, read_exr

from .errors import RenderError

DEFAULT_ALPHA = 1e-3
DEFAULT_BLOCK = 4
DEFAULT_TOLERANCE = 1e-3
CHANNELS = ("R", "G", "B", "A")
# An image narrower than this many blocks has no local test apart from the whole-image one (and,
# with few pixels, too few degrees of freedom to find anything): `compare` says so and fails.
MIN_BLOCKS = 2


@dataclass(frozen=True)
class DiffResult:
    """Outcome of `compare`: the verdict and the figures behind it."""

    passed: bool
    alpha: float
    tests: int
    rejected: int
    min_adjusted_p: float
    max_abs_t: float
    worst: str  # where the smallest adjusted p-value is, e.g. "R, 4x4 block at (x 12, y 8)"
    mean_relative_error: float
    message: str = ""

    def report(self) -> str:
        verdict = "PASS" if self.passed else "FAIL"
        if self.message:
            return f"{verdict}: {self.message}"
        return (f"{verdict}: {self.rejected} of {self.tests} block tests significant at family-wise "
                f"α = {self.alpha:g} (Holm); smallest adjusted p = {self.min_adjusted_p:.3g} at "
                f"{self.worst}; max |t| = {self.max_abs_t:.2f}; mean relative error of 4x4 block "
                f"means = {self.mean_relative_error:.4f}")


def _blocks(x: np.ndarray, s: int) -> np.ndarray:
    """(h, w, c) → (by, bx, s*s, c), padding the edge blocks with NaN."""
    h, w, c = x.shape
    by, bx = -(-h // s), -(-w // s)
    padded = np.full((by * s, bx * s, c), np.nan)
    padded[:h, :w] = x
    return padded.reshape(by, s, bx, s, c).transpose(0, 2, 1, 3, 4).reshape(by, bx, s * s, c)


def _holm_adjusted(p: np.ndarray) -> np.ndarray:
    """Holm step-down adjusted p-values (same shape as p)."""
    flat = p.ravel()
    m = flat.size
    order = np.argsort(flat, kind="stable")
    adjusted = np.maximum.accumulate((m - np.arange(m)) * flat[order])
    out = np.empty(m)
    out[order] = np.minimum(adjusted, 1.0)
    return out.reshape(p.shape)


def _scales(h: int, w: int, block: int) -> list[int]:
    sizes, s = [], block
    while s < max(h, w):
        sizes.append(s)
        s *= 2
    return sizes + [max(h, w)]


def _location(index: int, layout: list[tuple[int, tuple[int, int, int]]]) -> str:
    """Where test number `index` of the concatenated (scale, (by, bx, c)) layout looks."""
    for s, shape in layout:
        size = int(np.prod(shape))
        if index < size:
            y, x, k = np.unravel_index(index, shape)
            name = CHANNELS[k] if shape[2] == len(CHANNELS) else str(k)
            return f"channel {name}, {s}x{s} block at (x {x * s}, y {y * s})"
        index -= size
    return "?"


def compare(a: np.ndarray, b: np.ndarray, alpha: float = DEFAULT_ALPHA, block: int = DEFAULT_BLOCK,
            tolerance: float = DEFAULT_TOLERANCE) -> DiffResult:
    """Compare images `a`, `b` ((h, w, c) float) with the block test of the module docstring."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if a.shape != b.shape:
        return DiffResult(False, alpha, 0, 0, 0.0, float("inf"), "", float("inf"),
                          f"image sizes differ: {a.shape} vs {b.shape}")
    if not (np.isfinite(a).all() and np.isfinite(b).all()):
        return DiffResult(False, alpha, 0, 0, 0.0, float("inf"), "", float("inf"), "non-finite pixel values")
    if a.ndim != 3 or min(a.shape[:2]) < MIN_BLOCKS * block:
        size = "x".join(str(n) for n in a.shape[1::-1]) if a.ndim >= 2 else str(a.shape)
        return DiffResult(False, alpha, 0, 0, 1.0, 0.0, "", float("nan"),
                          f"images of {size} px are too small for a meaningful test (need at least "
                          f"{MIN_BLOCKS * block}x{MIN_BLOCKS * block} px: {MIN_BLOCKS} blocks of {block} px "
                          "each way); nothing was compared")
    h, w, c = a.shape
    d, level = a - b, (np.abs(a) + np.abs(b)) / 2
    ps, ts, layout = [], [], []
    for s in _scales(h, w, block):
        db, lb = _blocks(d, s), _blocks(level, s)
        n = np.sum(~np.isnan(db), axis=2)
        mean = np.nanmean(db, axis=2)
        var = np.nanvar(db, axis=2, ddof=1) if s > 1 else np.zeros_like(mean)
        var = np.where(n > 1, var, 0.0)
        se = np.sqrt(var / n + (tolerance * np.nanmean(lb, axis=2)) ** 2)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(se > 0, mean / se, np.where(mean == 0, 0.0, np.inf))
        p = np.where(np.isinf(t), 0.0, 2 * stats.t.sf(np.abs(t), np.maximum(n - 1, 1)))
        ps.append(p.ravel())
        ts.append(np.abs(t).ravel())
        layout.append((s, p.shape))
    p_all = np.concatenate(ps)
    adjusted = _holm_adjusted(p_all)
    rejected = int(np.sum(adjusted <= alpha))
    worst = int(np.argmin(adjusted))
    mb_a, mb_b = np.nanmean(_blocks(a, 4), axis=2), np.nanmean(_blocks(b, 4), axis=2)
    mre = float(np.mean(np.abs(mb_a - mb_b) / (np.abs(mb_b) + 1e-2)))
    return DiffResult(rejected == 0, alpha, int(p_all.size), rejected, float(adjusted[worst]),
                      float(np.max(np.concatenate(ts))), _location(worst, layout), mre)


def read_rgba(path: str | Path) -> tuple[np.ndarray, dict]:
    """An EXR frame as (h, w, 4) float64 RGBA and its header (RenderError when unusable)."""
    try:
        channels, header = read_exr(path)
    except ExrError as exc:
        raise RenderError(str(exc)) from None
    missing = [k for k in CHANNELS if k not in channels]
    if missing:
        raise RenderError(f"{path}: channels {', '.join(missing)} missing (need R G B A)")
    return np.stack([np.asarray(channels[k], np.float64) for k in CHANNELS], axis=-1), header


def compare_files(a: str | Path, b: str | Path, alpha: float | None = None, block: int | None = None) -> DiffResult:
    """`compare` on two EXR frames."""
    alpha = DEFAULT_ALPHA if alpha is None else alpha
    block = DEFAULT_BLOCK if block is None else block
    if not 0 < alpha < 1:
        raise RenderError(f"--threshold {alpha:g}: expected a significance level 0 < α < 1")
    if block < 2:
        raise RenderError(f"--block {block}: expected at least 2 pixels")
    return compare(read_rgba(a)[0], read_rgba(b)[0], alpha=alpha, block=block)
