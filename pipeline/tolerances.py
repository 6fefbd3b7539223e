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
    # Crack side vertices must sit on their crack's rest points within this fraction of the sheet
    # diagonal when the texture stage reads a step (the step PLY stores rest positions as float32).
    rest_match: float = 1e-6
    # Ribbon miters: the longest miter vector in half widths (SVG's stroke-miterlimit idea; 2 makes
    # turns up to 120° exact), and the largest shift of a joint along an adjacent edge as a fraction
    # of the shorter adjacent edge (< 0.5 keeps the two ends of every quad apart).
    miter_limit: float = 2.0
    miter_edge_fraction: float = 0.45
    # Two nodes may break in one step only when farther apart (rest space) than this many local
    # element sizes: their stars then share no triangle and each is remeshed on its own.
    break_separation: float = 3.0
    # Runaway sheets (the paper's linear update applied for good under a constant load diverges as
    # the sheet weakens): a step stops with an error when it moves a node farther than this many
    # sheet diagonals (the largest sane step of a shipped scene moves a swinging flap of
    # formation.toml by 0.99), or leaves a node farther than `runaway_reach` diagonals outside the
    # sheet's rest rectangle, or inverts a triangle (current area at or below min_area_fraction).
    runaway_step: float = 1.5
    runaway_reach: float = 3.0


TOL = Tolerances()
