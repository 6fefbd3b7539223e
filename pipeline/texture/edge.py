"""The torn-edge field of one crack: its texel grid at absolute arc length, the shared outline
o(s) (turbulence, paper eq. 9), the fibre strands and side 0's alpha A(s, λ) (side 1's is 1 − A)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from pipeline.scene import Scene
from pipeline.texture.noise import NoiseTable, noise_table, octaves_kept, turbulence

# --- appearance constants (fractions of the fringe width w unless said otherwise) ---------------
OUTLINE_AMPLITUDE = 0.25   # |o(s)| < this · w
FIBRE_WINDOW = 0.25        # fibre strands reach at most this · w from the outline
FIBRE_REACH = 0.8          # strand displacement at the outline: this · w · fibre_amount (at most)
FIBRE_PERIOD = 0.05        # fibre octave 0 period across the strands: this · noise_scale
FIBRE_STRETCH = 12.0       # strands are this many times longer (along the normal) than wide
# Variety of the strands (photographs of torn office paper: fibres of varied length, direction and
# curl). Each strand is a level curve of c = s + slope(s)·λ + curl(s)·λ²/w: it leans by up to
# atan(FIBRE_LEAN) from the normal and bends, both drifting along the edge (FIBRE_DRIFT_PERIOD);
# its reach and window scale by a factor in (1 − FIBRE_LENGTH_SPREAD, 1 + FIBRE_LENGTH_SPREAD) drawn
# per strand (noise along c with FIBRE_LENGTH_PERIOD times the strands' period).
FIBRE_LEAN = 0.7           # |slope| < this: strands lean up to 35° either way
FIBRE_CURL = 0.6           # |curl| < this: a strand's lean changes by up to 2·this over λ = ±w/2
FIBRE_LENGTH_SPREAD = 0.6
FIBRE_LENGTH_PERIOD = 1.5
FIBRE_DRIFT_PERIOD = 2.0   # period of the lean and curl profiles along s: this · noise_scale
FIBRE_ROWS = (0.6180, 0.4142, 0.7071)  # lattice rows of the lean, curl and length profiles
EDGE_SOFT_TEXELS = 2.5     # width of the α ramp at the outline, texels (at most w / 8)
TURBULENCE_MEAN = 0.35     # mean and spread of 5-octave turbulence, measured; centre the outline
TURBULENCE_SPREAD = 0.28
OUTLINE_ROW = 0.3183       # lattice row the 1D outline profile is read along (off the lattice lines)


@dataclass(frozen=True)
class TexelGrid:
    """Texels of one crack's maps: columns k0 … k0+nu−1 at s = (k + ½)·texel_size (m), nv rows
    across the fringe width. Both sides of the crack share it."""

    k0: int
    nu: int
    nv: int
    texel_size: float
    fringe_width: float

    @property
    def s_range(self) -> tuple[float, float]:
        return self.k0 * self.texel_size, (self.k0 + self.nu) * self.texel_size

    def s_centres(self) -> np.ndarray:
        """(nu,) float64 m; bit-identical for a given absolute column whatever k0 and nu are."""
        return (np.arange(self.k0, self.k0 + self.nu, dtype=np.float64) + 0.5) * self.texel_size

    def lambda_rows(self) -> np.ndarray:
        """(nv,) float64 m: offsets λ (positive into side 0's paper) of the rows, ascending."""
        return -0.5 * self.fringe_width + (np.arange(self.nv) + 0.5) * (self.fringe_width / self.nv)


def texel_grid(s_first: float, s_last: float, texel_size: float, fringe_width: float) -> TexelGrid:
    """The texels covering arc lengths [s_first, s_last] (m): k0 = ⌊s_first / texel⌋ so a texel sits
    at the same s in every step; nv = round(w / texel), at least 1."""
    k0 = int(np.floor(s_first / texel_size))
    k1 = int(np.ceil(s_last / texel_size))
    return TexelGrid(k0=k0, nu=max(k1 - k0, 1), nv=max(int(round(fringe_width / texel_size)), 1),
                     texel_size=texel_size, fringe_width=fringe_width)


def crack_tables(scene: Scene, crack_id: int) -> tuple[NoiseTable, NoiseTable]:
    """The outline and fibre lattices of a crack, seeded by (scene seed + seed_offset, crack id)."""
    seed = scene.simulation.seed + scene.texture.seed_offset
    return noise_table(seed, crack_id, 0), noise_table(seed, crack_id, 1)


def _soft_unit(x: np.ndarray) -> np.ndarray:
    """x / √(1 + x²): a smooth map of the reals onto (−1, 1) (sqrt is exactly rounded: reproducible)."""
    return x / np.sqrt(np.float32(1) + x * x)


def outline_profile(s: np.ndarray, table: NoiseTable, tex: Any) -> np.ndarray:
    """The shared torn outline λ = o(s) (m), (nu,) float32, |o| < OUTLINE_AMPLITUDE · w.

    s: (nu,) float64 rest arc lengths (m). Turbulence with octave 0 of period `noise_scale` along s,
    octaves finer than 2 texels dropped."""
    n = octaves_kept(tex.octaves, tex.noise_scale, tex.texel_size)
    return _profile(s / tex.noise_scale, OUTLINE_ROW, table, n) * np.float32(OUTLINE_AMPLITUDE * tex.fringe_width)


def fibre_periods(tex: Any) -> tuple[float, float]:
    """Octave-0 periods (m) of the fibre turbulence across the strands (along s) and along them."""
    across = FIBRE_PERIOD * tex.noise_scale
    return across, FIBRE_STRETCH * across


def _profile(x: np.ndarray, y: np.ndarray | float, table: NoiseTable, octaves: int) -> np.ndarray:
    """Turbulence at (x, y) (broadcast; a 1D profile along lattice row y when y is a number),
    centred by its measured mean and spread and mapped onto (−1, 1)."""
    t = turbulence(x, y, table, octaves) - np.float32(TURBULENCE_MEAN)
    return _soft_unit(t * np.float32(1.0 / TURBULENCE_SPREAD))


def strand_coordinate(s: np.ndarray, lam: np.ndarray, table: NoiseTable, tex: Any) -> np.ndarray:
    """(nv, nu) float64 c(s, λ) = s + slope(s)·λ + curl(s)·λ²/w (m): strands run along its level
    curves. slope and curl are 2-octave profiles along s (period FIBRE_DRIFT_PERIOD·noise_scale),
    bounded by FIBRE_LEAN and FIBRE_CURL: slow enough that c grows with s at every λ of the fringe
    (∂c/∂s ≥ 0.51 on the default scene's first 3 cm, so strands never cross)."""
    x = s / (FIBRE_DRIFT_PERIOD * tex.noise_scale)
    slope = _profile(x, FIBRE_ROWS[0], table, 2).astype(np.float64) * FIBRE_LEAN
    curl = _profile(x, FIBRE_ROWS[1], table, 2).astype(np.float64) * FIBRE_CURL
    lam = lam[:, None]
    return s[None, :] + slope[None, :] * lam + curl[None, :] * (lam * lam / tex.fringe_width)


def fibre_field(s: np.ndarray, lam: np.ndarray, table: NoiseTable, tex: Any) -> tuple[np.ndarray, np.ndarray]:
    """Fibre strands S(s, λ) ∈ (−1, 1) and their length factor L(s, λ): two (nv, nu) float32 maps.

    S is anisotropic turbulence in (c, λ) (c = `strand_coordinate`): strands FIBRE_STRETCH times
    longer than wide, leaning and curling along the edge. L = 1 + FIBRE_LENGTH_SPREAD·p(c) is
    constant along a strand (p a 2-octave profile of c), so strands differ in length. s: (nu,) m;
    lam: (nv,) m."""
    across, along = fibre_periods(tex)
    n = octaves_kept(tex.octaves, across, tex.texel_size)
    c = strand_coordinate(s, lam, table, tex)
    strands = _profile(c / across, (lam / along)[:, None], table, n)
    length = _profile(c / (FIBRE_LENGTH_PERIOD * across), FIBRE_ROWS[2], table, 2)
    length *= np.float32(FIBRE_LENGTH_SPREAD)
    length += np.float32(1)
    return strands, length


def edge_alpha(outline: np.ndarray, strands: np.ndarray, lam: np.ndarray, tex: Any,
               length: np.ndarray | None = None) -> np.ndarray:
    """Side 0's α on the (λ, s) grid, rows ascending in λ: (nv, nu) float32 in [0, 1].

    outline: (nu,) o(s) m; strands: (nv, nu) S(s, λ); lam: (nv,) λ m; length: (nv, nu) L, the
    strands' length factor (1 when None). With d = λ − o(s) (positive into side 0's paper),
    h = d + fibre_amount·FIBRE_REACH·w·L·S·(1 − (d / (FIBRE_WINDOW·w·L))²)²₊ and
    α₀ = clamp(½ + h / soft, 0, 1). Side 1's α at the same rest point is 1 − α₀."""
    w = tex.fringe_width
    soft = np.float32(min(EDGE_SOFT_TEXELS * tex.texel_size, w / 8.0))
    d = lam.astype(np.float32)[:, None] - outline[None, :]
    L = np.float32(1) if length is None else length
    q = d / (np.float32(FIBRE_WINDOW * w) * L)
    q *= q
    np.subtract(np.float32(1), q, out=q)
    np.maximum(q, np.float32(0), out=q)
    q *= q
    q *= strands
    q *= np.float32(tex.fibre_amount * FIBRE_REACH * w) * L
    d += q
    d *= np.float32(1) / soft
    d += np.float32(0.5)
    return np.clip(d, np.float32(0), np.float32(1), out=d)
