"""Loads over the step sequence: load curves that scale a force or a grip's displacement per step.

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
