"""Linear solvers for the static step F = K u, chosen by `[simulation] solver`.

"splu" factorizes every step with SuperLU (the reference). Faster paths are added here, each
falling back to "splu" when its optional library is missing.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .fem import solve_static


@dataclass(frozen=True, eq=False)
class SolverCache:
    """What one step leaves for the next: the solution (N,) and which solver produced it."""

    u: np.ndarray
    method: str


def solve(method: str, K: sp.csr_matrix, f: np.ndarray, prescribed: np.ndarray,
          cache: SolverCache | None = None) -> tuple[np.ndarray, SolverCache]:
    """Solve K u = f with u = 0 on `prescribed` dofs by `method`; returns u (N,) and the cache."""
    u = solve_static(K, f, prescribed)
    return u, SolverCache(u=u, method="splu")
