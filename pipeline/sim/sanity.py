"""What the simulation checks before it goes on or publishes a step: the numbers are finite, the
sheet has not run away, no triangle is inverted (issue 12). Each check is O(n) numpy and returns a
one-line problem (None when sane); the caller raises `pipeline.errors.StageError` with the step.

Runaway: the paper's step (a linear solve F = K u, u applied for good, under a constant force) is
no search for equilibrium: every step adds K⁻¹F again, and once tears have left a part of the sheet
weakly held, K⁻¹F there grows with every step until whole pieces are thrown. A step is stopped when it moves a node farther than TOL.runaway_step sheet diagonals, leaves
a node farther than TOL.runaway_reach diagonals outside the sheet's rest rectangle, or inverts a
triangle (current signed area at or below TOL.min_area_fraction of the mean rest area, the bound
`mesh.mesh_problems` uses). While a step is sane nothing here changes a value.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from pipeline.tolerances import TOL

if TYPE_CHECKING:
    from pipeline.scene import Scene

RUNAWAY_ADVICE = ("the paper's linear update under a constant load runs away once the sheet is weak: "
                  "ramp the load ([[loads.force]].keys), simulate fewer steps, or use the shell mechanics "
                  "([simulation] mechanics = \"shell\")")


def sheet_diagonal(scene: Scene) -> float:
    """The diagonal of the sheet's rest rectangle (m), the unit of the runaway bounds."""
    return float(np.hypot(scene.sheet.width, scene.sheet.height))


def _min_area(scene: Scene, n_tris: int) -> float:
    # The rest mesh tiles the sheet's rectangle (remeshing splits, never removes), so W·H/m is its
    # mean rest area (jittered meshes drop slivers: the true mean is at most this, so the bound is
    # at least as strict as mesh_problems').
    return TOL.min_area_fraction * scene.sheet.width * scene.sheet.height / max(n_tris, 1)


def _inverted(scene: Scene, x: np.ndarray, y: np.ndarray, tris: np.ndarray) -> str | None:
    """Triangles of (m, 3) `tris` at or below the area bound at (n,) contiguous coordinates x, y
    (gathered per column: faster than rows of an (n, 2) array)."""
    corners = tris.T.copy()
    X, Y = x[corners], y[corners]
    twice_area = (X[1] - X[0]) * (Y[2] - Y[0]) - (X[2] - X[0]) * (Y[1] - Y[0])
    bad = twice_area <= 2.0 * _min_area(scene, len(tris))
    if bad.any():
        where = np.flatnonzero(bad)
        return f"{len(where)} triangle(s) inverted or flat, e.g. triangle {int(where[0])}"
    return None


def motion_problem(scene: Scene, pos: np.ndarray, u: np.ndarray, tris: np.ndarray) -> str | None:
    """The problem with a step that moves nodes at (n, 2) `pos` (m) by (n, 2) `u` (m), before any
    break: non-finite u, a runaway (see the module docstring), or an inverted triangle of (m, 3)
    `tris` at pos + u. None when the step is sane."""
    if not np.isfinite(u).all():
        bad = int((~np.isfinite(u).all(axis=1)).sum())
        return (f"the solve gave non-finite displacements at {bad} of {len(u)} nodes "
                "(the loads and the material are beyond what float64 can simulate)")
    diag = sheet_diagonal(scene)
    # Exact checks per node only when a cheap bound cannot rule a runaway out (|u| ≤ √2 max|uᵢ|;
    # a node is at most as far outside the rectangle as the box around all nodes).
    if len(u) and np.sqrt(2.0) * np.abs(u).max() > TOL.runaway_step * diag:
        moved = np.hypot(u[:, 0], u[:, 1])
        i = int(np.argmax(moved))
        if moved[i] > TOL.runaway_step * diag:
            return (f"runaway: node {i} moved {moved[i]:.3g} m in one step, {moved[i] / diag:.3g} sheet "
                    f"diagonals (bound {TOL.runaway_step:g}); {RUNAWAY_ADVICE}")
    x, y = pos[:, 0] + u[:, 0], pos[:, 1] + u[:, 1]  # the positions after the step, per column
    if len(x):
        w, h = scene.sheet.width, scene.sheet.height
        box = max(-x.min(), x.max() - w, 0.0), max(-y.min(), y.max() - h, 0.0)
        if np.hypot(*box) > TOL.runaway_reach * diag:
            outside = np.hypot(np.maximum(np.maximum(-x, x - w), 0.0), np.maximum(np.maximum(-y, y - h), 0.0))
            j = int(np.argmax(outside))
            if outside[j] > TOL.runaway_reach * diag:
                return (f"runaway: node {j} is {outside[j]:.3g} m outside the sheet, {outside[j] / diag:.3g} "
                        f"sheet diagonals (bound {TOL.runaway_reach:g}); {RUNAWAY_ADVICE}")
    inverted = _inverted(scene, x, y, tris)
    if inverted:
        return f"runaway: the step left {inverted}; {RUNAWAY_ADVICE}"
    return None


def published_problem(pos: np.ndarray, fields: dict[str, np.ndarray]) -> str | None:
    """The problem with publishing a step whose sheet is at (n, 2) `pos` (m) with per-vertex
    `fields` (name → (n,) array): a non-finite value. None when the step may be written. (The
    current triangles were checked before the breaks by `motion_problem`: remeshing splits a
    triangle at points of its edges, in current coordinates too, so the parts keep its
    orientation, and copies of a vertex keep its position.)"""
    for name, values in {"node positions": pos, **fields}.items():
        if not np.isfinite(values).all():
            count = int((~np.isfinite(values)).sum())
            return f"non-finite {name} ({count} value(s)); nothing of this step is written"
    return None
