"""The ribbons of a step, in memory (pure: no I/O): per crack both sides' mitered strips mapped to
current space with their alpha maps, older cracks first so a band never draws paper twice, and the
sheet with the bands cut away."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from pipeline.scene import Scene
from pipeline.texture import ribbon as rb
from pipeline.texture.edge import crack_tables, edge_alpha, fibre_field, outline_profile, texel_grid, TexelGrid
from pipeline.texture.inputs import CrackLine, StepMesh, side_triangles
from pipeline.texture.sheet import TrimmedSheet, band_geometry, trim_sheet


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
    strands, length = fibre_field(s, lam, fibre_table, tex)
    A = edge_alpha(outline_profile(s, outline_table, tex), strands, lam, tex, length)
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
                                faces=rb.orient_ccw(rest, faces), alpha=np.ascontiguousarray(alpha),
                                s_range=(s0, s1)))
    return CrackBake(sides=(sides[0], sides[1]), quads=rb.quad_polygons(lower, upper))


@dataclass(frozen=True, eq=False)
class TextureSet:
    """Everything one step's texture folder holds, in memory."""

    step: int
    cracks: tuple[CrackBake, ...]
    sheet: TrimmedSheet


def bake(scene: Scene, mesh: StepMesh, cracks: list[CrackLine], step: int) -> TextureSet:
    """The texture set of a step (pure: no I/O). `mesh.rest` in m."""
    baked: list[CrackBake] = []
    taken = None
    for c in sorted(cracks, key=lambda c: c.id):  # ids grow with birth: older cracks first
        baked.append(bake_crack(c, mesh, scene, taken))
        taken = band_geometry([b.quads for b in baked])
    # Without cracks the sheet is the step mesh itself: the render stage reads nothing but this set.
    sheet = (trim_sheet(mesh.rest, mesh.pos, mesh.tris, taken) if baked
             else TrimmedSheet(rest=mesh.rest, pos=mesh.pos, faces=mesh.tris, clipped=0, kept=len(mesh.tris)))
    return TextureSet(step=step, cracks=tuple(baked), sheet=sheet)
