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
  `fibre_amount`; a soft step of EDGE_SOFT_TEXELS texels makes α fractional on thin strands. Side 0's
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
from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import shapely

from . import ribbon as rb
from .exrio import write_exr
from .fileio import write_json
from .noise import NoiseTable, noise_table, octaves_kept, turbulence, turbulence_grid
from .plyio import PlyError, read_ply, write_ply
from .scene import Scene, SceneError
from .texture_sheet import TrimmedSheet, band_geometry, trim_sheet
from .tolerances import TOL

# --- appearance constants (fractions of the fringe width w unless said otherwise) ---------------
OUTLINE_AMPLITUDE = 0.25   # |o(s)| < this · w
FIBRE_WINDOW = 0.25        # fibre strands reach at most this · w from the outline
FIBRE_REACH = 0.8          # strand displacement at the outline: this · w · fibre_amount (at most)
FIBRE_PERIOD = 0.05        # fibre octave 0 period across the strands: this · noise_scale
FIBRE_STRETCH = 12.0       # strands are this many times longer (along the normal) than wide
EDGE_SOFT_TEXELS = 2.5     # width of the α ramp at the outline, texels (at most w / 8)
TURBULENCE_MEAN = 0.35     # mean and spread of 5-octave turbulence, measured; centre the outline
TURBULENCE_SPREAD = 0.28
OUTLINE_ROW = 0.3183       # lattice row the 1D outline profile is read along (off the lattice lines)


# --- inputs -------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class StepMesh:
    """A step mesh: rest (n, 2) float64 m (u·W, v·H); pos (n, 3) float64 m; tris (m, 3) int64."""

    rest: np.ndarray
    pos: np.ndarray
    tris: np.ndarray


@dataclass(frozen=True, eq=False)
class CrackLine:
    """One crack of a step: s (k,) float64 rest arc length (m, increasing); rest (k, 2) float64 m;
    sides (2, k) int64 vertex indices (0: left of increasing s, 1: right); edges (2, k−1, 2) int64,
    the exact mesh edge (vertex at s_i, vertex at s_{i+1}) of each crack edge on either side (the
    record's `side_edges`, or consecutive `sides` in records without it); tips (start, end)."""

    id: int
    s: np.ndarray
    rest: np.ndarray
    sides: np.ndarray
    edges: np.ndarray
    tips: tuple[bool, bool]


def step_name(step: int) -> str:
    return f"step_{step:04d}"


def read_step_mesh(path: Path) -> StepMesh:
    """The step PLY at `path` (SceneError naming the file if it is missing or unusable)."""
    if not path.is_file():
        raise SceneError(f"{path}: no such step file (run `python -m pipeline simulate` first)")
    try:
        fields, faces = read_ply(path)
    except (PlyError, OSError) as exc:
        raise SceneError(f"{path}: cannot read step mesh: {exc}") from None
    missing = [k for k in ("x", "y", "z", "u", "v") if k not in fields]
    if missing:
        raise SceneError(f"{path}: step mesh lacks vertex field(s) {', '.join(missing)}")
    n = len(fields["x"])
    if faces.size and (faces.min() < 0 or faces.max() >= n):
        raise SceneError(f"{path}: a face refers to a vertex outside 0..{n - 1}")
    pos = np.stack([fields[k].astype(np.float64) for k in ("x", "y", "z")], axis=1)
    uv = np.stack([fields["u"], fields["v"]], axis=1).astype(np.float64)
    return StepMesh(rest=uv, pos=pos, tris=faces.astype(np.int64))


def _scaled(mesh: StepMesh, size: np.ndarray) -> StepMesh:
    return StepMesh(rest=mesh.rest * size, pos=mesh.pos, tris=mesh.tris)


def side_triangles(mesh: StepMesh, edges: np.ndarray, side: int) -> np.ndarray:
    """(k−1,) int64: the triangle on `side` of each crack edge (edges (2, k−1, 2) as in CrackLine),
    −1 where the mesh has none. Side 0's triangles hold the edge counter-clockwise in increasing s
    (left of the polyline), side 1's in decreasing s."""
    a, b = edges[side, :, 0], edges[side, :, 1]
    if side == 1:
        a, b = b, a
    return rb.half_edge_triangles(mesh.tris, a, b, len(mesh.rest))


def parse_crack_record(record: Any, where: str, scene: Scene, step: int, mesh: StepMesh) -> list[CrackLine]:
    """Validate a cracks JSON document against the scene and the step mesh (rest in m).

    Raises SceneError(f"{where}: ...") naming the first disagreement."""
    def bad(msg: str) -> SceneError:
        return SceneError(f"{where}: {msg}")

    if not isinstance(record, dict):
        raise bad("expected a JSON object")
    for key in ("step", "scene_digest", "sheet", "n_vertices", "cracks"):
        if key not in record:
            raise bad(f"missing key {key!r}")
    if record["step"] != step:
        raise bad(f"step = {record['step']!r}, expected {step}")
    if record["scene_digest"] != scene.digest:
        raise bad(f"simulated from another version of {scene.path} (scene_digest differs); rerun simulate")
    size = np.array([scene.sheet.width, scene.sheet.height])
    sheet = record["sheet"]
    if (not isinstance(sheet, list) or len(sheet) != 2
            or not np.allclose(np.asarray(sheet, dtype=float), size, rtol=1e-9, atol=0)):
        raise bad(f"sheet = {sheet!r}, expected [{size[0]:g}, {size[1]:g}] from the scene")
    n = len(mesh.rest)
    if record["n_vertices"] != n:
        raise bad(f"n_vertices = {record['n_vertices']!r}, but the step mesh has {n} vertices")
    if not isinstance(record["cracks"], list):
        raise bad("cracks must be a list")
    tol = TOL.rest_match * float(np.hypot(*size))
    lines: list[CrackLine] = []
    for c in record["cracks"]:
        try:
            cid = int(c["id"])
            s = np.asarray(c["s"], dtype=np.float64)
            rest = np.asarray(c["rest"], dtype=np.float64)
            sides_list = c["sides"]
            if (not isinstance(sides_list, list) or len(sides_list) != 2
                    or any(not isinstance(x, list) or len(x) != len(c["s"]) for x in sides_list)):
                lengths = [len(x) if isinstance(x, list) else "?" for x in sides_list] \
                    if isinstance(sides_list, list) else "?"
                raise bad(f"crack {c['id']}: sides must be two lists of {len(c['s'])} vertex indices "
                          f"(one per value of s), got lengths {lengths}")
            sides = np.asarray(sides_list)
            tips = tuple(bool(t) for t in c["tips"])
            edges = np.asarray(c["side_edges"]) if "side_edges" in c else None
        except SceneError:
            raise
        except (KeyError, TypeError, ValueError) as exc:
            raise bad(f"a crack record is malformed ({type(exc).__name__}: {exc})") from None
        name = f"crack {cid}"
        k = len(s)
        if s.ndim != 1 or k < 2 or not np.all(np.isfinite(s)) or np.any(np.diff(s) <= 0):
            raise bad(f"{name}: s must be ≥ 2 finite, strictly increasing arc lengths")
        if rest.shape != (k, 2):
            raise bad(f"{name}: {len(rest)} rest points for {k} values of s")
        if sides.shape != (2, k) or not np.issubdtype(sides.dtype, np.integer):
            raise bad(f"{name}: sides must be two lists of {k} integer vertex indices (one per value of s)")
        if len(tips) != 2:
            raise bad(f"{name}: tips must be two booleans")
        if edges is None:
            edges = np.stack([np.stack([sd[:-1], sd[1:]], axis=1) for sd in sides])
        if edges.shape != (2, k - 1, 2) or not np.issubdtype(edges.dtype, np.integer):
            raise bad(f"{name}: side_edges must be two lists of {k - 1} vertex pairs (one per crack edge)")
        for what, idx in (("sides", sides), ("side_edges", edges)):
            if idx.min() < 0 or idx.max() >= n:
                raise bad(f"{name}: {what} has vertex index {int(idx.max() if idx.max() >= n else idx.min())} "
                          f"outside the step mesh's 0..{n - 1}")
        off = max(np.linalg.norm(mesh.rest[sides] - rest[None], axis=2).max(),
                  np.linalg.norm(mesh.rest[edges[:, :, 0]] - rest[None, :-1], axis=2).max(),
                  np.linalg.norm(mesh.rest[edges[:, :, 1]] - rest[None, 1:], axis=2).max())
        if off > tol:
            raise bad(f"{name}: a side vertex lies {off:.3g} m from its crack point in rest space")
        ds = np.linalg.norm(np.diff(rest, axis=0), axis=1)
        if np.abs(np.diff(s) - ds).max() > tol:
            raise bad(f"{name}: arc lengths s disagree with the rest points by "
                      f"{np.abs(np.diff(s) - ds).max():.3g} m")
        edges = edges.astype(np.int64)
        for side in (0, 1):
            t = side_triangles(mesh, edges, side)
            if np.any(t < 0):
                i = int(np.flatnonzero(t < 0)[0])
                raise bad(f"{name}: edge {i} of side {side} is not an edge of a triangle on that side")
        if any(x.id == cid for x in lines):
            raise bad(f"{name}: listed twice")
        lines.append(CrackLine(id=cid, s=s, rest=rest, sides=sides.astype(np.int64), edges=edges, tips=tips))
    return lines


def read_step(scene: Scene, out_dir: str | Path, step: int) -> tuple[StepMesh, list[CrackLine]]:
    """Step `step`'s mesh (rest in m) and validated cracks from OUT/sim/ (SceneError on bad input)."""
    if not 0 <= step <= scene.simulation.steps:
        raise scene.error("[simulation].steps", f"step {step} is not one of the scene's steps 0..{scene.simulation.steps}")
    sim = Path(out_dir) / "sim"
    mesh_path, cracks_path = sim / f"{step_name(step)}.ply", sim / f"{step_name(step)}.cracks.json"
    mesh = read_step_mesh(mesh_path)
    if not cracks_path.is_file():
        raise SceneError(f"{cracks_path}: no such step file (run `python -m pipeline simulate` first)")
    try:
        record = json.loads(cracks_path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise SceneError(f"{cracks_path}: not a readable JSON file ({exc})") from None
    mesh = _scaled(mesh, np.array([scene.sheet.width, scene.sheet.height]))
    return mesh, parse_crack_record(record, str(cracks_path), scene, step, mesh)


# --- the torn-edge field ------------------------------------------------------------------------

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
    t = turbulence(s / tex.noise_scale, OUTLINE_ROW, table, n)
    x = (t - np.float32(TURBULENCE_MEAN)) * np.float32(1.0 / TURBULENCE_SPREAD)
    return _soft_unit(x) * np.float32(OUTLINE_AMPLITUDE * tex.fringe_width)


def fibre_periods(tex: Any) -> tuple[float, float]:
    """Octave-0 periods (m) of the fibre turbulence across the strands (along s) and along them."""
    across = FIBRE_PERIOD * tex.noise_scale
    return across, FIBRE_STRETCH * across


def fibre_field(s: np.ndarray, lam: np.ndarray, table: NoiseTable, tex: Any) -> np.ndarray:
    """Fibre strands S(s, λ) ∈ (−1, 1): (nv, nu) float32 anisotropic turbulence, strands elongated
    along the edge normal. s: (nu,) m; lam: (nv,) m."""
    across, along = fibre_periods(tex)
    n = octaves_kept(tex.octaves, across, tex.texel_size)
    t = turbulence_grid(s / across, lam / along, table, n)
    t -= np.float32(TURBULENCE_MEAN)
    t *= np.float32(1.0 / TURBULENCE_SPREAD)
    return _soft_unit(t)


def edge_alpha(outline: np.ndarray, strands: np.ndarray, lam: np.ndarray, tex: Any) -> np.ndarray:
    """Side 0's α on the (λ, s) grid, rows ascending in λ: (nv, nu) float32 in [0, 1].

    outline: (nu,) o(s) m; strands: (nv, nu) S(s, λ); lam: (nv,) λ m. With d = λ − o(s) (positive
    into side 0's paper), h = d + fibre_amount·FIBRE_REACH·w·S·(1 − (d / (FIBRE_WINDOW·w))²)²₊ and
    α₀ = clamp(½ + h / soft, 0, 1). Side 1's α at the same rest point is 1 − α₀."""
    w = tex.fringe_width
    window = np.float32(FIBRE_WINDOW * w)
    soft = np.float32(min(EDGE_SOFT_TEXELS * tex.texel_size, w / 8.0))
    d = lam.astype(np.float32)[:, None] - outline[None, :]
    q = d * (np.float32(1) / window)
    q *= q
    np.subtract(np.float32(1), q, out=q)
    np.maximum(q, np.float32(0), out=q)
    q *= q
    q *= strands
    q *= np.float32(tex.fibre_amount * FIBRE_REACH * w)
    d += q
    d *= np.float32(1) / soft
    d += np.float32(0.5)
    return np.clip(d, np.float32(0), np.float32(1), out=d)


# --- ribbons ------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class RibbonSide:
    """One side's ribbon: rest (2k, 2) m, pos (2k, 3) m, uv (2k, 2) float64, faces (2k−2, 3) int64
    (CCW in current space); alpha (nv, nu) float32, row 0 at the inner edge (v near 0)."""

    crack: int
    side: int
    rest: np.ndarray
    pos: np.ndarray
    uv: np.ndarray
    faces: np.ndarray
    alpha: np.ndarray
    s_range: tuple[float, float]

    @property
    def name(self) -> str:
        return f"crack_{self.crack:04d}_side{self.side}"


@dataclass(frozen=True, eq=False)
class CrackBake:
    """Both ribbons of a crack and its band quads (q, 4, 2) in rest space (m)."""

    sides: tuple[RibbonSide, RibbonSide]
    quads: np.ndarray


def texel_mask(grid: TexelGrid, s_joints: np.ndarray, lower: np.ndarray, upper: np.ndarray,
               size: np.ndarray, taken: shapely.Geometry | None) -> np.ndarray:
    """(nv, nu) bool, rows ascending in λ: which texels may hold paper.

    A texel's rest point (under the strip's per-triangle map) must lie on the sheet [0, W] × [0, H]
    and outside `taken`, the bands of the cracks baked before this one (where two bands overlap, at
    a junction, the older crack draws the paper, so it is never doubled). Only the columns of quads
    that reach outside the sheet or into `taken` are tested."""
    mask = np.ones((grid.nv, grid.nu), dtype=bool)
    quads = rb.quad_polygons(lower, upper)  # (q, 4, 2)
    lo, hi = quads.min(axis=1), quads.max(axis=1)
    leaves = np.any(lo < 0, axis=1) | np.any(hi > size, axis=1)
    overlap = None
    if taken is not None and not shapely.is_empty(taken):
        overlap = shapely.intersection(shapely.union_all(shapely.polygons(quads)), taken)
        if shapely.area(overlap) > 0:
            olo, ohi = np.array(shapely.bounds(overlap)).reshape(2, 2)
            leaves |= np.all(hi >= olo, axis=1) & np.all(lo <= ohi, axis=1)
        else:
            overlap = None
    if not leaves.any():
        return mask
    s = grid.s_centres()
    quad = np.clip(np.searchsorted(s_joints, s, side="right") - 1, 0, len(s_joints) - 2)
    cols = np.flatnonzero(leaves[quad])
    q = quad[cols]
    a = np.clip((s[cols] - s_joints[q]) / (s_joints[q + 1] - s_joints[q]), 0.0, 1.0)
    b = (np.arange(grid.nv) + 0.5) / grid.nv
    p = rb.strip_points(lower, upper, rb.strip_diagonals(lower, upper), q[None, :], a[None, :], b[:, None])
    ok = np.all((p >= 0) & (p <= size), axis=2)
    if overlap is not None:
        ok &= ~shapely.contains_xy(overlap, p[..., 0], p[..., 1])
    mask[:, cols] = ok
    return mask


def split_broken_joints(edges: np.ndarray, t: np.ndarray, F: np.ndarray, c: np.ndarray, rest: np.ndarray,
                        pos: np.ndarray, uv: np.ndarray, faces: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Unshare the joints of one side's strip where the side's two edges use different copies of
    the joint's rest point (another crack split that point, so the two quads lie on different
    pieces): there quad j−1 ends with its own triangle's map and quad j starts with a duplicate pair
    of vertices mapped by its triangle, instead of one averaged joint stretched across the gap.

    edges: (k−1, 2) the side's crack edges; t: (k−1,) their triangles; F, c: per-triangle affine
    maps; rest, pos, uv: (2k, ·) strip vertices (2j inner, 2j+1 outer at joint j); faces (2(k−1), 3).
    """
    broken = np.flatnonzero(edges[:-1, 1] != edges[1:, 0]) + 1  # interior joints j
    if len(broken) == 0:
        return rest, pos, uv, faces
    n = len(rest)
    dup = np.stack([2 * broken, 2 * broken + 1], axis=1).ravel()  # the joints' vertex pairs
    before = np.repeat(t[broken - 1], 2)
    after = np.repeat(t[broken], 2)
    pos = pos.copy()
    pos[dup] = rb.apply_map(F[before], c[before], rest[dup])
    new_pos = rb.apply_map(F[after], c[after], rest[dup])
    quad_faces = np.concatenate([2 * broken, 2 * broken + 1])  # faces of quad j
    faces = faces.copy()
    lookup = np.full(n, -1)
    lookup[dup] = n + np.arange(len(dup))
    sub = faces[quad_faces]
    faces[quad_faces] = np.where(lookup[sub] >= 0, lookup[sub], sub)
    return (np.concatenate([rest, rest[dup]]), np.concatenate([pos, new_pos]),
            np.concatenate([uv, uv[dup]]), faces)


def bake_crack(crack: CrackLine, mesh: StepMesh, scene: Scene, taken: shapely.Geometry | None = None) -> CrackBake:
    """The two ribbons of `crack` on `mesh` (rest in m): geometry, current positions, alpha maps.
    `taken`: the union of the bands of older cracks (rest space), where this crack draws no paper."""
    tex = scene.texture
    size = np.array([scene.sheet.width, scene.sheet.height])
    half = 0.5 * tex.fringe_width
    p = crack.rest
    J = rb.joint_offsets(p, half)
    lower, upper = p - J, p + J
    faces_lambda = rb.strip_faces(lower, upper)  # vertex 2i = lower (λ = −w/2), 2i+1 = upper
    grid = texel_grid(float(crack.s[0]), float(crack.s[-1]), tex.texel_size, tex.fringe_width)
    s, lam = grid.s_centres(), grid.lambda_rows()
    outline_table, fibre_table = crack_tables(scene, crack.id)
    A = edge_alpha(outline_profile(s, outline_table, tex), fibre_field(s, lam, fibre_table, tex), lam, tex)
    inside = texel_mask(grid, crack.s, lower, upper, size, taken)
    alpha_lambda = {0: np.where(inside, A, np.float32(0)), 1: np.where(inside, np.float32(1) - A, np.float32(0))}
    s0, s1 = grid.s_range
    u = (crack.s - s0) / (s1 - s0)
    F, c = rb.affine_maps(mesh.rest, mesh.pos, mesh.tris)
    sides = []
    for side in (0, 1):
        # Side 0's inner edge (v = 0) is λ = +w/2, side 1's λ = −w/2; rows ascend in v.
        inner, outer = (upper, lower) if side == 0 else (lower, upper)
        t = side_triangles(mesh, crack.edges, side)
        Fj, cj = rb.joint_maps(F[t], c[t])
        rest = np.empty((2 * len(p), 2))
        rest[0::2], rest[1::2] = inner, outer
        pos = np.empty((2 * len(p), 3))
        pos[0::2], pos[1::2] = rb.apply_map(Fj, cj, inner), rb.apply_map(Fj, cj, outer)
        uv = np.empty((2 * len(p), 2))
        uv[0::2, 0] = uv[1::2, 0] = u
        uv[0::2, 1], uv[1::2, 1] = 0.0, 1.0
        faces = faces_lambda if side == 1 else faces_lambda ^ 1  # swap each joint's two vertices
        rest, pos, uv, faces = split_broken_joints(crack.edges[side], t, F, c, rest, pos, uv, faces)
        alpha = alpha_lambda[side] if side == 1 else alpha_lambda[side][::-1]
        sides.append(RibbonSide(crack=crack.id, side=side, rest=rest, pos=pos, uv=uv,
                                faces=rb.orient_ccw(pos, faces), alpha=np.ascontiguousarray(alpha),
                                s_range=(s0, s1)))
    return CrackBake(sides=(sides[0], sides[1]), quads=rb.quad_polygons(lower, upper))


@dataclass(frozen=True, eq=False)
class TextureSet:
    """Everything one step's texture folder holds, in memory."""

    step: int
    cracks: tuple[CrackBake, ...]
    sheet: TrimmedSheet | None


def bake(scene: Scene, mesh: StepMesh, cracks: list[CrackLine], step: int) -> TextureSet:
    """The texture set of a step (pure: no I/O). `mesh.rest` in m."""
    baked: list[CrackBake] = []
    taken = None
    for c in sorted(cracks, key=lambda c: c.id):  # ids grow with birth: older cracks first
        baked.append(bake_crack(c, mesh, scene, taken))
        taken = band_geometry([b.quads for b in baked])
    sheet = trim_sheet(mesh.rest, mesh.pos, mesh.tris, taken) if baked else None
    return TextureSet(step=step, cracks=tuple(baked), sheet=sheet)


# --- output -------------------------------------------------------------------------------------

def _f32(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float32)


def write_texture_set(scene: Scene, texset: TextureSet, folder: Path) -> dict:
    """Write the files of `texset` into the (empty) `folder`, the manifest last; returns it."""
    tex = scene.texture
    size = np.array([scene.sheet.width, scene.sheet.height])
    entries = []
    for cb in texset.cracks:
        for r in cb.sides:
            write_ply(folder / f"{r.name}.ply",
                      {"x": _f32(r.pos[:, 0]), "y": _f32(r.pos[:, 1]), "z": _f32(r.pos[:, 2]),
                       "u": _f32(r.uv[:, 0]), "v": _f32(r.uv[:, 1])}, r.faces)
            write_exr(folder / f"{r.name}.exr", {"Y": r.alpha},
                      {"tearsheet_crack": str(r.crack), "tearsheet_side": str(r.side),
                       "tearsheet_texel_size": repr(float(tex.texel_size)),
                       "tearsheet_scene_digest": scene.digest})
            entries.append({"crack": r.crack, "side": r.side, "mesh": f"{r.name}.ply", "alpha": f"{r.name}.exr",
                            "texels": [int(r.alpha.shape[1]), int(r.alpha.shape[0])],
                            "s_range": [float(r.s_range[0]), float(r.s_range[1])]})
    sheet_name = None
    if texset.sheet is not None:
        sh = texset.sheet
        uv = sh.rest / size
        write_ply(folder / "sheet.ply", {"x": _f32(sh.pos[:, 0]), "y": _f32(sh.pos[:, 1]), "z": _f32(sh.pos[:, 2]),
                                         "u": _f32(uv[:, 0]), "v": _f32(uv[:, 1])}, sh.faces)
        sheet_name = "sheet.ply"
    manifest = {"step": texset.step, "scene_digest": scene.digest, "texel_size": float(tex.texel_size),
                "fringe_width": float(tex.fringe_width), "sheet": sheet_name,
                "ribbons": sorted(entries, key=lambda e: (e["crack"], e["side"]))}
    write_json(folder / "manifest.json", manifest)
    return manifest


def _replace_folder(tmp: Path, final: Path) -> None:
    """Move the finished folder `tmp` to `final`, replacing an older one."""
    if final.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{final.name}.old.", dir=final.parent))
        os.replace(final, old / final.name)
        os.replace(tmp, final)
        shutil.rmtree(old)
    else:
        os.replace(tmp, final)


def bake_step(scene: Scene, out_dir: str | Path, step: int, log: Callable[[str], None] = print) -> TextureSet:
    """Bake step `step` of `scene`: read OUT/sim/step_NNNN.*, write OUT/tex/step_NNNN/.

    The folder is assembled under a temporary name beside it and renamed into place at the end, so a
    failed bake leaves neither a manifest nor stray files. Bad input raises SceneError (one line)."""
    t0 = time.perf_counter()
    mesh, cracks = read_step(scene, out_dir, step)
    texset = bake(scene, mesh, cracks, step)
    tex_dir = Path(out_dir) / "tex"
    made_tex_dir = not tex_dir.exists()
    tex_dir.mkdir(parents=True, exist_ok=True)
    final = tex_dir / step_name(step)
    tmp = Path(tempfile.mkdtemp(prefix=f".{final.name}.", suffix=".tmp", dir=tex_dir))
    try:
        umask = os.umask(0)
        os.umask(umask)
        tmp.chmod(0o777 & ~umask)  # mkdtemp makes it private; the folder is an ordinary output
        write_texture_set(scene, texset, tmp)
        _replace_folder(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        if made_tex_dir:
            try:
                tex_dir.rmdir()
            except OSError:
                pass
        raise
    texels = sum(r.alpha.size for cb in texset.cracks for r in cb.sides)
    sheet = texset.sheet
    trimmed = f", sheet: {sheet.clipped} triangle(s) clipped, {len(sheet.faces)} in all" if sheet else ", no sheet.ply"
    log(f"texture {final}: {len(texset.cracks)} crack(s), {2 * len(texset.cracks)} ribbon(s), "
        f"{texels / 1e6:.2f} Mtexel{trimmed}, {time.perf_counter() - t0:.3f} s")
    return texset


# --- benchmark ----------------------------------------------------------------------------------

def bench_turbulence(n_texels: int = 2_000_000, octaves: int = 5, repeats: int = 3) -> float:
    """Throughput (Mtexel/s, best of `repeats`) of an `octaves`-octave turbulence bake on a texel
    grid of the default scene's settings: 80 rows across a 2 mm fringe of 25 µm texels, octave 0
    with the outline's period (4 mm) along s and FIBRE_STRETCH times that across (all 5 octaves
    are above the 2-texel clamp)."""
    from .scene import Texture

    tex = Texture()
    grid = texel_grid(0.0, n_texels / max(int(round(tex.fringe_width / tex.texel_size)), 1) * tex.texel_size,
                      tex.texel_size, tex.fringe_width)
    xs, ys = grid.s_centres() / tex.noise_scale, grid.lambda_rows() / (FIBRE_STRETCH * tex.noise_scale)
    table = noise_table(0, 0, 1)
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        turbulence_grid(xs, ys, table, octaves)
        best = min(best, time.perf_counter() - t0)
    return grid.nu * grid.nv / best / 1e6
