"""Geometric and numerical tolerances, gathered in one named object (no magic numbers inline)."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Tolerances:
    # A crack line leaving a triangle within this fraction of the opposite edge's length from one
    # of its vertices goes through that vertex instead (no sliver triangles; paper §3.3 step 2).
    snap_fraction: float = 0.2
    # Triangles whose area is below this fraction of the mean element area count as degenerate.
    min_area_fraction: float = 1e-9
    # Relative tolerance for "the same point" in rest space (fractions of the sheet diagonal).
    same_point: float = 1e-12
    # Directions within this angle (radians) of a fan's boundary ray are pushed into the fan.
    fan_margin: float = 0.15
    # An eigenvalue above tau by at least this relative amount is needed for a break (guards ties at tau).
    break_margin: float = 0.0
    # Two nodes may break in one step only when farther apart (rest space) than this many local
    # element sizes: their stars then share no triangle and each is remeshed on its own.
    break_separation: float = 3.0


TOL = Tolerances()
