"""Contact of the shell with a ground plane (`[simulation] ground`, height z in m): a barrier on
the free nodes' height above it, in Newton's objective, and a line-search bound that no step may
cross (continuous collision detection against a plane is exact per node: a triangle whose corners
stay above a plane stays above it).

The barrier is IPC's (Li et al. 2020), per node i at distance d = z − ground:

    B_i(d) = κ_i · b(d),   b(d) = −(d − d̂)² ln(d / d̂)  for 0 < d < d̂,  0 for d ≥ d̂,

C² at d̂, convex, infinite at d = 0, so a converged step never touches the plane. d̂ (the contact
distance) is the sheet's thickness: resting paper floats at most one thickness above the ground.
κ_i = CONTACT_STIFFNESS · m_i |g| / d̂ (m_i the node's lumped mass, |g| at least 1 m/s²): at d = d̂/2
the barrier pushes with 1.19 κ_i d̂ = 11.9 × the node's weight, so a resting sheet's weight is carried
between d̂/2 and d̂, and loads far above its weight push it closer, never through.

Not here: contact between pieces or a sheet's own folds (self-contact), and friction.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

CONTACT_STIFFNESS = 10.0
STEP_FRACTION = 0.9  # a step moves a node at most this fraction of its distance towards the plane


@dataclass(frozen=True)
class Ground:
    """A ground plane at `height` (m, along z) acting on the nodes `active` (n,) bool with barrier
    weights `stiffness` (n,) N/m and contact distance `dhat` (m)."""

    height: float
    dhat: float
    stiffness: np.ndarray
    active: np.ndarray

    def distance(self, x: np.ndarray) -> np.ndarray:
        """(n,) height of the nodes (n, 3) above the plane, m."""
        return x[:, 2] - self.height

    def energy(self, x: np.ndarray) -> float:
        """Σ κ_i b(d_i) over the active nodes, J; +inf when one is on or below the plane."""
        d = self.distance(x)[self.active]
        if (d <= 0).any():
            return float("inf")
        near = d < self.dhat
        dn = d[near]
        return float(np.sum(self.stiffness[self.active][near] * -(dn - self.dhat) ** 2 * np.log(dn / self.dhat)))

    def derivatives(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(n,) ∂B/∂z_i and (n,) ∂²B/∂z_i² (the barrier acts on z alone; 0 for inactive or far nodes).
        Call only where the energy is finite."""
        d = self.distance(x)
        near = self.active & (d < self.dhat)
        g = np.zeros(len(d))
        H = np.zeros(len(d))
        dn, k, r = d[near], self.stiffness[near], d[near] - self.dhat
        log = np.log(dn / self.dhat)
        g[near] = k * -(2.0 * r * log + r * r / dn)
        H[near] = k * -(2.0 * log + 4.0 * r / dn - r * r / (dn * dn))
        return g, H

    def max_step(self, x: np.ndarray, dx: np.ndarray) -> float:
        """The largest α ≤ 1 with which x + α dx keeps every active node above the plane, at least
        (1 − STEP_FRACTION) of its distance."""
        d = self.distance(x)
        down = self.active & (dx[:, 2] < 0)
        if not down.any():
            return 1.0
        return float(min(1.0, np.min(STEP_FRACTION * d[down] / -dx[down, 2])))

    def force(self, x: np.ndarray) -> np.ndarray:
        """(n, 3) the force the ground exerts on each node, N (+z)."""
        out = np.zeros((len(x), 3))
        out[:, 2] = -self.derivatives(x)[0]
        return out


def ground_for(height: float | None, thickness: float, mass: np.ndarray, gravity: np.ndarray,
               active: np.ndarray) -> Ground | None:
    """The Ground of a step (None without `[simulation] ground`): d̂ = the sheet's thickness, κ_i from
    the nodes' lumped masses (n,) kg and gravity (3,) m/s²; `active` (n,) bool: the free nodes."""
    if height is None:
        return None
    g = max(float(np.linalg.norm(gravity)), 1.0)
    return Ground(height=float(height), dhat=float(thickness),
                  stiffness=CONTACT_STIFFNESS * np.asarray(mass, np.float64) * g / thickness, active=active)
