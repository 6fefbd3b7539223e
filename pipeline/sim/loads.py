"""Loads over the step sequence: load curves that scale a force or a grip's displacement per step,
and grip paths (offsets from rest and rotations per step).

A load curve is a list of keys (t, scale) with increasing t; t is the step number k (the simulation
is static per step and has no physical time, paper §2), the scale is linear between keys and
clamped to the first / last key's scale outside them. A load without keys has scale 1 in every step.
"""
from __future__ import annotations

import numpy as np


def curve_scale(keys: tuple[tuple[float, float], ...] | None, k: int) -> float:
    """Scale of a load curve at step k (dimensionless); 1 without keys."""
    if not keys:
        return 1.0
    t = np.array([p[0] for p in keys])
    s = np.array([p[1] for p in keys])
    return float(np.interp(float(k), t, s))


def curve_scales(curves: tuple, k: int) -> np.ndarray:
    """(c,) scales at step k of c load curves (each a keys tuple or None)."""
    return np.array([curve_scale(c, k) for c in curves], dtype=np.float64)


def path_offset(path: tuple[tuple[float, ...], ...], k: float) -> np.ndarray:
    """(3,) offset (m) from rest of a grip path at step k ≥ 1: linear between its [t, dx, dy, dz]
    points, clamped to the first / last point's offset outside them. Step 0 is the unloaded sheet,
    so the offset there is 0 whatever the path says."""
    if k <= 0:
        return np.zeros(3)
    t = np.array([p[0] for p in path])
    return np.array([np.interp(float(k), t, np.array([p[i] for p in path])) for i in (1, 2, 3)])


def path_rotation(path: tuple[tuple[float, ...], ...], k: float) -> np.ndarray:
    """(3,) rotation vector (rad) of a grip path at step k: its points' [rx, ry, rz] (degrees)
    interpolated component-wise like the offset (0 at step 0)."""
    if k <= 0:
        return np.zeros(3)
    t = np.array([p[0] for p in path])
    return np.radians([np.interp(float(k), t, np.array([p[i] for p in path])) for i in (4, 5, 6)])


def grip_rotations(grips: tuple, k: float) -> np.ndarray:
    """(g, 3) rotation vectors (rad) of every grip at step k (0 without a path)."""
    return np.array([path_rotation(g.path, k) if g.path is not None else np.zeros(3) for g in grips]).reshape(-1, 3)


def rotates(grip) -> bool:
    """True when the grip's path turns it somewhere."""
    return grip.path is not None and any(any(p[4:]) for p in grip.path)


def grip_centre(grip) -> np.ndarray:
    """(3,) m: the point a grip turns about, its box's centre or its `at`, on the rest sheet (z = 0)."""
    if grip.box is not None:
        (x0, y0), (x1, y1) = grip.box
        return np.array([0.5 * (x0 + x1), 0.5 * (y0 + y1), 0.0])
    return np.array([grip.at[0], grip.at[1], 0.0])


def grip_increment(grip, k: int) -> np.ndarray:
    """(3,) displacement (m) of a grip during step k (from step k − 1 to k): its displacement per
    step times its load curve at k, or the change of its path's offset."""
    if grip.path is not None:
        return path_offset(grip.path, k) - path_offset(grip.path, k - 1)
    return np.array(grip.displacement) * curve_scale(grip.keys, k)


def grip_offsets(grips: tuple, k: int) -> np.ndarray:
    """(g, 3) offsets (m) from rest of every grip at the end of step k ≥ 0: the sum of its
    increments over steps 1 … k."""
    out = np.zeros((len(grips), 3))
    for i, g in enumerate(grips):  # loops over the scene's few grips
        if g.path is not None:
            out[i] = path_offset(g.path, k)
        else:
            total = sum(curve_scale(g.keys, j) for j in range(1, k + 1))
            out[i] = np.array(g.displacement) * total
    return out
