"""The sheet's material beyond the paper's isotropy: orthotropic plane stress along a fibre direction,
direction-dependent toughness, and the per-element factors of the sheet's formation.

Orthotropic law (docs/physics.md): from E, ν and r = `stiffness_ratio` the fibre-frame constants are
    E₁ = E √r,  E₂ = E / √r,  ν₁₂ = ν √r,  ν₂₁ = ν / √r,  G₁₂ = √(E₁E₂) / (2 (1 + √(ν₁₂ν₂₁))) = E / (2 (1 + ν)),
i.e. the geometric means of the moduli and of the Poisson ratios stay E and ν, the compliance term
S₁₂ = −ν₁₂/E₁ = −ν₂₁/E₂ = −ν/E is the isotropic one (Maxwell symmetry holds by construction), and the
shear modulus is Huber's geometric-mean estimate, the usual closure for paper (Baum et al. 1981).
With r = 1 every constant is the isotropic one. D is rotated from the fibre frame by the fibre angle.

Toughness law: a crack with unit opening normal n (the separation direction) is resisted by
    τ(n) = τ_across (n·f)² + τ_along (n·f⊥)²,   τ_along = τ / √ρ,  τ_across = τ √ρ,
with f the fibre direction and ρ = `toughness_ratio`: a crack that runs along the fibres opens
across them (n ⊥ f) and meets τ_along; one that cuts the fibres meets τ_across.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Orthotropic:
    """Plane-stress orthotropic constants in the fibre frame (Pa, dimensionless) and the fibre
    angle (rad, from the sheet's x axis, counter-clockwise)."""

    E1: float
    E2: float
    nu12: float
    nu21: float
    G12: float
    angle: float

    @property
    def fibre(self) -> np.ndarray:
        """(2,) unit fibre direction in sheet coordinates."""
        return np.array([math.cos(self.angle), math.sin(self.angle)])

    def matrix(self) -> np.ndarray:
        """(3, 3) D mapping sheet-frame (εxx, εyy, γxy) to (σxx, σyy, σxy), Pa: D = Tᵀ D' T with D'
        the fibre-frame matrix and T the engineering-strain rotation into the fibre frame."""
        c = 1.0 / (1.0 - self.nu12 * self.nu21)
        Dl = np.array([[c * self.E1, c * self.nu21 * self.E1, 0.0],
                       [c * self.nu12 * self.E2, c * self.E2, 0.0],
                       [0.0, 0.0, self.G12]])
        co, si = math.cos(self.angle), math.sin(self.angle)
        T = np.array([[co * co, si * si, co * si],
                      [si * si, co * co, -co * si],
                      [-2.0 * co * si, 2.0 * co * si, co * co - si * si]])
        return T.T @ Dl @ T

    def directional_modulus(self, directions: np.ndarray) -> np.ndarray:
        """(k,) Young's modulus (Pa) for uniaxial stress along (k, 2) directions (any length):
        1/E(φ) = cos⁴φ/E₁ + (1/G₁₂ − 2ν₁₂/E₁) cos²φ sin²φ + sin⁴φ/E₂, φ measured from the fibre."""
        d = directions / np.linalg.norm(directions, axis=-1, keepdims=True)
        c = d @ self.fibre
        c2 = c * c
        s2 = 1.0 - c2
        inv = c2 * c2 / self.E1 + (1.0 / self.G12 - 2.0 * self.nu12 / self.E1) * c2 * s2 + s2 * s2 / self.E2
        return 1.0 / inv


def orthotropic_law(material) -> Orthotropic | None:
    """The scene material's orthotropic constants, or None when it is isotropic (stiffness_ratio = 1),
    so that the isotropic code path, and its bits, are kept."""
    r = material.stiffness_ratio
    if r == 1.0:
        return None
    E, nu, q = material.youngs_modulus, material.poisson_ratio, math.sqrt(r)
    return Orthotropic(E1=E * q, E2=E / q, nu12=nu * q, nu21=nu / q, G12=E / (2.0 * (1.0 + nu)),
                       angle=math.radians(material.fibre_angle))


def fibre_direction(material) -> np.ndarray:
    """(2,) unit fibre direction of the scene material in sheet coordinates."""
    a = math.radians(material.fibre_angle)
    return np.array([math.cos(a), math.sin(a)])


def toughness_pair(material) -> tuple[float, float]:
    """(τ_along, τ_across) in N: toughness of a crack running along / across the fibres."""
    q = math.sqrt(material.toughness_ratio)
    return material.toughness / q, material.toughness * q
