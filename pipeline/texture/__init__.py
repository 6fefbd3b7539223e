"""The texture stage: torn-edge ribbons, their alpha maps and the trimmed sheet of one step
(paper §3.4 "Texture of the torn edge"; `python -m pipeline texture SCENE --step N`).

Reads OUT/sim/step_NNNN.{ply,cracks.json}, writes OUT/tex/step_NNNN/ (contract in DESIGN.md and
docs/texture.md): per crack and side a ribbon mesh `crack_CCCC_sideS.ply` and its alpha map
`crack_CCCC_sideS.exr`, the sheet with the crack bands cut away `sheet.ply` (steps with cracks), and
`manifest.json`, written last.

How the two edges of a crack tile exactly (the design choice, issue 3):
- Each side's ribbon straddles the crack polyline: offsets λ ∈ [−w/2, w/2] about it (w the fringe
  width), one mitered quad per crack edge (pipeline/ribbon.py). Both sides use the same rest quads;
  side 0's v runs from λ = +w/2 (inside its own paper, left of the polyline walked in increasing s)
  to λ = −w/2, side 1's the other way.
- One field per crack, in rest coordinates (s, λ) (s the rest arc length, stable as the crack
  grows): the outline λ = o(s), a 5-octave turbulence profile (paper eq. 9), bounded to
  |o| < OUTLINE_AMPLITUDE·w; fibre strands, a second turbulence stretched FIBRE_STRETCH times along
  the edge normal, push the outline back and forth within FIBRE_WINDOW·w of it, scaled by
  `fibre_amount`; each strand leans, curls and reaches its own length (`edge.strand_coordinate`); a soft step of EDGE_SOFT_TEXELS texels makes α fractional on thin strands. Side 0's
  α is that field A(s, λ), side 1's is 1 − A at the same rest point, so α₀ + α₁ = 1 on every
  texel (up to one float32 rounding) and at zero gap the two ribbons cover the band exactly once.
  Both are 0 outside the sheet rectangle, and where the band overlaps the band of an older crack (at
  a junction or a branch the older crack draws the paper, so no spot is paper twice).
- The sheet under the band would then be doubled, so the stage also writes the step mesh with the
  band cut out exactly (pipeline/texture_sheet.py); the render stage draws `sheet.ply` instead of
  the step mesh when the manifest names one.
- Ribbon vertices move with the side's own triangles along the crack (the mean of the two adjacent
  edges' affine maps at an interior joint), so a side's ribbon follows its paper when the crack opens.
- Noise is seeded by (scene seed + seed_offset, crack id) and evaluated at texel centres
  s = (k + ½)·texel_size for absolute integers k, so a crack's old texels stay bit-identical in later
  steps and the frames do not flicker. Octaves finer than 2 texels are dropped (pbrt's clamp).
"""

from pipeline.texture.inputs import CrackLine, StepMesh, read_step
from pipeline.texture.ribbons import TextureSet, bake
from pipeline.texture.stage import bake_step, write_texture_set

__all__ = ["CrackLine", "StepMesh", "TextureSet", "bake", "bake_step", "read_step", "write_texture_set"]
