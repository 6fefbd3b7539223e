"""Geometry shared by the stages (stdlib and numpy only; no stage imports another's code)."""
from __future__ import annotations

import numpy as np


def vertex_normals(x: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """(n, 3) unit area-weighted vertex normals of (n, 3) positions x and (m, 3) triangles (the sum of
    the faces' (x1 − x0) × (x2 − x0) at each vertex, normalized); [0, 0, 1] where that sum is zero
    (isolated vertices, zero-area fans)."""
    x = np.asarray(x, dtype=np.float64)
    tris = np.asarray(tris, dtype=np.int64)
    n = np.cross(x[tris[:, 1]] - x[tris[:, 0]], x[tris[:, 2]] - x[tris[:, 0]])
    acc = np.zeros((len(x), 3))
    for c in range(3):
        acc[:, c] = np.bincount(tris.ravel(), weights=np.repeat(n[:, c], 3), minlength=len(x))
    norm = np.linalg.norm(acc, axis=1)
    ok = norm > 0.0
    out = np.zeros_like(acc)
    out[:, 2] = 1.0
    out[ok] = acc[ok] / norm[ok, None]
    return out
