"""Sheet formation: the seeded, spatially correlated unevenness of real paper (flocs and thin spots),
as a continuous field over rest space that scales stiffness and toughness per element.

The field is a random-phase sum of plane waves (spectral synthesis of a Gaussian random field):
    g(x) = √(2/N) Σᵢ cos(kᵢ·x + φᵢ),  kᵢ ~ 𝒩(0, I/ℓ²),  φᵢ ~ U[0, 2π),
which has zero mean, unit variance and the covariance exp(−|Δx|²/(2ℓ²)) as N grows, ℓ the
formation length. It is defined everywhere, so a triangle made by remeshing gets the value at its
rest centroid, consistent with the triangles it replaced. The factor is log-normal,
exp(a g(x)), a the formation amplitude: positive, median 1, and exactly 1 when a = 0.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Independent stream of the scene seed (the jittered mesh draws from the seed's default stream).
FORMATION_STREAM = 0x666F726D  # "form"
N_WAVES = 64


@dataclass(frozen=True, eq=False)
class Formation:
    """The formation field: (N, 2) wave vectors (rad/m), (N,) phases (rad) and the amplitude a."""

    wavevectors: np.ndarray
    phases: np.ndarray
    amplitude: float

    def field(self, points: np.ndarray) -> np.ndarray:
        """(k,) unit-variance field g at (k, 2) rest points (m)."""
        arg = points @ self.wavevectors.T + self.phases
        return np.sqrt(2.0 / len(self.phases)) * np.cos(arg).sum(axis=1)

    def factor(self, points: np.ndarray) -> np.ndarray:
        """(k,) multiplicative stiffness and toughness factor exp(a g) at (k, 2) rest points."""
        return np.exp(self.amplitude * self.field(points))


def make_formation(seed: int, amplitude: float, length: float) -> Formation | None:
    """The formation of a scene (seed, amplitude a, correlation length ℓ in m), None when a = 0."""
    if amplitude == 0.0:
        return None
    rng = np.random.default_rng([seed, FORMATION_STREAM])
    k = rng.normal(0.0, 1.0 / length, size=(N_WAVES, 2))
    phi = rng.uniform(0.0, 2.0 * np.pi, size=N_WAVES)
    return Formation(wavevectors=k, phases=phi, amplitude=float(amplitude))


def element_factor(formation: Formation | None, rest: np.ndarray, tris: np.ndarray) -> np.ndarray | None:
    """(m,) formation factor of every triangle at its rest centroid, None without formation."""
    if formation is None:
        return None
    return formation.factor(rest[tris].mean(axis=1))
