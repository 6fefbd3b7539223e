"""The torn fringe as real geometry: a ribbon's alpha map cut into triangles at α = ½ (marching
squares, filled), mapped to current space through the ribbon's own triangles, with the split depth
and its paper optics per vertex. No Mitsuba here: plain arrays.

Why geometry and not a `mask`: where a crack is closed or barely open both sides' ribbons lie in
one plane. A ray through one ribbon's transparent texel restarts (1 + max|p|)·8.9e-5 scene units
beyond it and misses the other ribbon in the same plane, so the tip rendered as a dark slot; and
Mitsuba's shadow rays treat masked geometry as solid. Cut geometry has neither problem: the two
sides' paper regions are complementary in rest space (α₀ + α₁ = 1), so they tile the band with no
overlap and no gap, and every surface a ray meets is paper.

Split depth (how far the sheet has split through its thickness): 1 on the torn outline, falling
linearly to 0 at `split_width` inside the paper (distance to the nearest clear texel), and tapered
to 0 over the inner quarter of the ribbon, so the fringe meets the uncut sheet without a step. Thinner
paper reflects less and transmits more (Kubelka–Munk, `thin_paper`); loosened fibres scatter more
per unit mass (`LOOSE_SCATTER`), so the fringe is lighter than the sheet and glows against a back
light.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

ISO = 0.5  # α at the outline: a texel is paper when α ≥ ½
# At split depth 1 the paper keeps this fraction of its thickness (mass) ...
EDGE_THICKNESS = 0.4
# ... and its fibres scatter this many times more per unit mass (loosened, more fibre–air
# interfaces): the edge scatters as much as the sheet but absorbs 0.4 as much, so it reflects and
# transmits more (default paper, green: R 0.75, T 0.19 → 0.79, 0.17 at depth ½, 0.77, 0.20 at 1).
LOOSE_SCATTER = 2.5
# Barycentric slack when locating a point in the ribbon's uv triangles (float rounding).
LOCATE_SLACK = 1e-7


@dataclass(frozen=True)
class FringeMesh:
    """Cut fringe of one ribbon: `positions` (n, 3) float64 m, `normals` (n, 3) or None, `uv`
    (n, 2) float64 (the ribbon's), `depth` (n,) float64 split depth in [0, 1], `faces` (m, 3) int64."""

    positions: np.ndarray
    normals: np.ndarray | None
    uv: np.ndarray
    depth: np.ndarray
    faces: np.ndarray


def kubelka_munk_coefficients(r: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per channel (a, SX) of a layer with reflectance r and transmittance t over black
    (Kubelka–Munk: a = (1 + R² − T²) / 2R, b = √(a² − 1), SX = arcoth((1 − aR) / bR) / b)."""
    r = np.clip(np.asarray(r, np.float64), 1e-4, None)
    t = np.clip(np.asarray(t, np.float64), 1e-4, None)
    a = (1.0 + r * r - t * t) / (2.0 * r)
    b = np.sqrt(np.maximum(a * a - 1.0, 1e-12))
    sx = np.arctanh(np.clip(b * r / (1.0 - a * r), -1 + 1e-12, 1 - 1e-12)) / b
    return a, sx


def thin_paper(r: np.ndarray, t: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) reflectance and transmittance of paper (r, t: 3 floats) split to `depth` (n,) ∈ [0, 1]:
    mass fraction m = 1 − (1 − EDGE_THICKNESS)·d, scattering per mass × (1 + (LOOSE_SCATTER − 1)·d),
    absorption per mass unchanged (Kubelka–Munk layer over black). depth 0 gives back (r, t)."""
    a, sx = kubelka_munk_coefficients(r, t)
    kx = (a - 1.0) * sx  # K·X of the full sheet
    d = np.asarray(depth, np.float64)[:, None]
    mass = 1.0 - (1.0 - EDGE_THICKNESS) * d
    s = sx[None, :] * mass * (1.0 + (LOOSE_SCATTER - 1.0) * d)
    k = kx[None, :] * mass
    a2 = 1.0 + k / s
    b2 = np.sqrt(a2 * a2 - 1.0)
    denom = a2 * np.sinh(b2 * s) + b2 * np.cosh(b2 * s)
    return np.sinh(b2 * s) / denom, b2 / denom


def _grid_coordinates(n: int) -> np.ndarray:
    """(n + 2,) sample positions in [0, 1]: 0, the n texel centres, 1 (clamped lookup at the ends)."""
    return np.concatenate([[0.0], (np.arange(n) + 0.5) / n, [1.0]])


STRETCH_LIMIT = 4.0
INNER_TAPER = 0.25  # split depth ramps in over this fraction of the ribbon's width from its inner edge


def uv_jacobians(mesh_uv: np.ndarray, positions: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(m, 3, 2) ∂x/∂(u, v) of each ribbon triangle (0 for a triangle degenerate in uv)."""
    t = mesh_uv[faces]
    x = positions[faces]
    duv = np.stack([t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]], axis=2)  # (m, 2, 2): columns are uv edges
    dx = np.stack([x[:, 1] - x[:, 0], x[:, 2] - x[:, 0]], axis=2)  # (m, 3, 2)
    det = duv[:, 0, 0] * duv[:, 1, 1] - duv[:, 0, 1] * duv[:, 1, 0]
    ok = np.abs(det) > 1e-300
    inv = np.stack([np.stack([duv[:, 1, 1], -duv[:, 0, 1]], 1), np.stack([-duv[:, 1, 0], duv[:, 0, 0]], 1)], 1)
    inv = inv / np.where(ok, det, 1.0)[:, None, None]
    return np.einsum("mij,mjk->mik", dx, inv) * ok[:, None, None]


def torn_across(cut_faces: np.ndarray, uv: np.ndarray, pos: np.ndarray, tri_of: np.ndarray, mesh_uv: np.ndarray,
                mesh_positions: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(k,) bool: cut triangles with an edge longer in current space than STRETCH_LIMIT × the
    length the ribbon's maps (at either end of the edge) give its uv edge."""
    J = uv_jacobians(mesh_uv, mesh_positions, faces)
    scale = np.linalg.norm(J, axis=(1, 2))[tri_of]  # Frobenius norm ≥ the largest stretch
    bad = np.zeros(len(cut_faces), bool)
    for i, j in ((0, 1), (1, 2), (2, 0)):
        a, b = cut_faces[:, i], cut_faces[:, j]
        duv = np.linalg.norm(uv[b] - uv[a], axis=1)
        dx = np.linalg.norm(pos[b] - pos[a], axis=1)
        bad |= dx > STRETCH_LIMIT * duv * np.maximum(scale[a], scale[b]) + 1e-12
    return bad


def split_depth(alpha: np.ndarray, texel_size: float, split_width: float) -> np.ndarray:
    """(nv, nu) split depth of the texels: 1 − distance to the nearest clear texel / split_width,
    clipped to [0, 1] (texels are square, `texel_size` m)."""
    paper = alpha >= ISO
    if paper.all():
        return np.zeros(alpha.shape)
    dist = ndimage.distance_transform_edt(paper) * texel_size
    return np.clip(1.0 - (dist - 0.5 * texel_size) / split_width, 0.0, 1.0)


def locate(uv_points: np.ndarray, mesh_uv: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each point (p, 2) the triangle of `faces` (m, 3) in `mesh_uv` (n, 2) that holds it and its
    barycentric weights: (p,) int64, (p, 3) float64. A point outside every triangle (rounding) takes
    the triangle it is least outside of; of equally good triangles, the first.

    Candidates are the triangles whose u range (± LOCATE_SLACK) holds the point: with the points
    sorted by u, each triangle's candidates are one contiguous range of ranks, so the candidate list
    sorts by rank in one merge of sorted runs, and the best triangle per point is a segmented max."""
    tri = mesh_uv[faces]  # (m, 3, 2)
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    det = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    inv = np.where(np.abs(det) > 0, 1.0 / np.where(det == 0, 1.0, det), 0.0)
    # w1 = k1·(u, v) + k1₀, w2 = k2·(u, v) + k2₀ per triangle (0 for a triangle degenerate in uv).
    k1 = np.stack([c[:, 1] - a[:, 1], a[:, 0] - c[:, 0]], 1) * inv[:, None]
    k2 = np.stack([a[:, 1] - b[:, 1], b[:, 0] - a[:, 0]], 1) * inv[:, None]
    k10, k20 = -(k1 * a).sum(1), -(k2 * a).sum(1)
    order = np.argsort(uv_points[:, 0], kind="stable")
    us = uv_points[order, 0]
    lo = np.searchsorted(us, tri[:, :, 0].min(axis=1) - LOCATE_SLACK, side="left")
    hi = np.searchsorted(us, tri[:, :, 0].max(axis=1) + LOCATE_SLACK, side="right")
    counts = hi - lo
    t_of = np.repeat(np.arange(len(faces)), counts)
    rank = np.arange(len(t_of)) + np.repeat(lo - np.concatenate([[0], np.cumsum(counts)[:-1]]), counts)
    by_rank = np.argsort(rank, kind="stable")  # merges the triangles' sorted runs; ties keep triangle order
    t_of, rank = t_of[by_rank], rank[by_rank]
    tri_of = np.zeros(len(uv_points), np.int64)
    bary = np.tile([1.0, 0.0, 0.0], (len(uv_points), 1))
    if len(rank) == 0:
        return tri_of, bary
    q = uv_points[order[rank]]
    w1 = k1[t_of, 0] * q[:, 0] + k1[t_of, 1] * q[:, 1] + k10[t_of]
    w2 = k2[t_of, 0] * q[:, 0] + k2[t_of, 1] * q[:, 1] + k20[t_of]
    w = np.stack([1.0 - w1 - w2, w1, w2], axis=1)
    score = np.where(inv[t_of] != 0, w.min(axis=1), -np.inf)
    new_point = np.concatenate([[True], rank[1:] != rank[:-1]])
    group = np.cumsum(new_point) - 1
    best = np.maximum.reduceat(score, np.flatnonzero(new_point))
    # Per point, the first candidate that reaches its best score.
    pick = np.flatnonzero(score == best[group])
    pick = pick[np.concatenate([[True], group[pick][1:] != group[pick][:-1]])]
    points = order[rank[pick]]
    tri_of[points] = t_of[pick]
    bary[points] = w[pick]
    return tri_of, bary


def cut_fringe(alpha: np.ndarray, mesh_uv: np.ndarray, mesh_positions: np.ndarray, faces: np.ndarray,
               texel_size: float, split_width: float, mesh_normals: np.ndarray | None = None) -> FringeMesh | None:
    """The paper part (α ≥ ½) of a ribbon as triangles: alpha (nv, nu) (row 0 ↔ v ≈ 0, column 0 ↔
    u ≈ 0, bilinear between texel centres, clamped at the ends, as the renderer looked it up), the
    ribbon's uv (n, 2), positions (n, 3) m, faces (m, 3), optional normals (n, 3). None when no
    texel is paper. Corner and crossing vertices are shared between cells, so the cut is watertight."""
    nv, nu = alpha.shape
    a = np.pad(np.asarray(alpha, np.float64), 1, mode="edge")  # (nv + 2, nu + 2) samples
    if not (a >= ISO).any():
        return None
    us, vs = _grid_coordinates(nu), _grid_coordinates(nv)
    depth_grid = np.pad(split_depth(alpha, texel_size, split_width), 1, mode="edge")
    # Taper to 0 at the ribbon's inner edge (v = 0), where it meets the uncut sheet: no step there.
    depth_grid *= np.clip(vs / INNER_TAPER, 0.0, 1.0)[:, None]
    R, C = a.shape
    inside = a >= ISO
    # Crossings on horizontal edges (r, c)-(r, c+1) and vertical edges (r, c)-(r+1, c).
    h_cross = inside[:, :-1] != inside[:, 1:]
    v_cross = inside[:-1, :] != inside[1:, :]
    n_corner = R * C
    h_id = np.full(h_cross.shape, -1)
    h_id[h_cross] = n_corner + np.arange(h_cross.sum())
    v_id = np.full(v_cross.shape, -1)
    v_id[v_cross] = n_corner + h_cross.sum() + np.arange(v_cross.sum())
    hr, hc = np.nonzero(h_cross)
    th = (ISO - a[hr, hc]) / (a[hr, hc + 1] - a[hr, hc])
    vr, vc = np.nonzero(v_cross)
    tv = (ISO - a[vr, vc]) / (a[vr + 1, vc] - a[vr, vc])
    gu, gv = np.meshgrid(us, vs)
    uv_all = np.concatenate([
        np.stack([gu.ravel(), gv.ravel()], 1),
        np.stack([us[hc] + th * (us[hc + 1] - us[hc]), vs[hr]], 1),
        np.stack([us[vc], vs[vr] + tv * (vs[vr + 1] - vs[vr])], 1)])
    depth_all = np.concatenate([depth_grid.ravel(), np.ones(len(hr) + len(vr))])
    # Cells (r, c) with corners counter-clockwise in uv: (r, c), (r, c+1), (r+1, c+1), (r+1, c); each
    # corner is followed by the crossing on the edge to the next one (8 slots, −1 = none).
    corner_id = np.arange(n_corner).reshape(R, C)
    corners = [corner_id[:-1, :-1], corner_id[:-1, 1:], corner_id[1:, 1:], corner_id[1:, :-1]]
    corner_in = [inside[:-1, :-1], inside[:-1, 1:], inside[1:, 1:], inside[1:, :-1]]
    edges = [h_id[:-1, :], v_id[:, 1:], h_id[1:, :], v_id[:, :-1]]
    # The texel grid runs past the ribbon's ends (u ∈ [0, 1] ⊇ the ribbon's u range): clamp there, so
    # cells beyond an end cap collapse onto it (and are dropped) instead of extrapolating.
    mesh_uv = np.asarray(mesh_uv, np.float64)
    uv_loc = np.clip(uv_all, mesh_uv.min(axis=0), mesh_uv.max(axis=0))
    tri_all, bary_all = locate(uv_loc, mesh_uv, faces)
    # Full cells (all four corners paper) inside one ribbon triangle merge into runs along u: the
    # map is linear there, so the run's edges pass through the corners its neighbours use.
    tri_c = tri_all[:n_corner].reshape(R, C)
    full = inside[:-1, :-1] & inside[:-1, 1:] & inside[1:, 1:] & inside[1:, :-1]
    same = ((tri_c[:-1, :-1] == tri_c[:-1, 1:]) & (tri_c[:-1, :-1] == tri_c[1:, 1:])
            & (tri_c[:-1, :-1] == tri_c[1:, :-1]))
    mergeable = full & same
    cont = np.zeros_like(mergeable)
    cont[:, 1:] = mergeable[:, 1:] & mergeable[:, :-1] & (tri_c[:-1, 1:-1] == tri_c[:-1, :-2])
    start = mergeable & ~cont
    rr, c0 = np.nonzero(start)
    run_id = np.cumsum(start.ravel()) - 1  # run of each mergeable cell (row-major order)
    run_len = np.bincount(run_id[mergeable.ravel()], minlength=len(rr))
    c1 = c0 + run_len
    a0, b0 = corner_id[rr, c0], corner_id[rr, c1]
    b1, a1 = corner_id[rr + 1, c1], corner_id[rr + 1, c0]
    runs = np.concatenate([np.stack([a0, b0, b1], 1), np.stack([a0, b1, a1], 1)])
    slots = []
    for i in range(4):
        slots.append(np.where(corner_in[i], corners[i], -1).ravel())
        slots.append(edges[i].ravel())
    slots = np.stack(slots, axis=1)  # (cells, 8)
    # Saddle cells (two opposite corners paper) join their corners when the cell centre (mean of the
    # corners) is paper, else keep two corner triangles: with α and 1 − α the two sides choose
    # opposite ways, so they tile the cell without overlap.
    cin = np.stack([c.ravel() for c in corner_in], axis=1)
    centre_in = (a[:-1, :-1] + a[:-1, 1:] + a[1:, 1:] + a[1:, :-1]).ravel() >= 4 * ISO
    split02 = cin[:, 0] & cin[:, 2] & ~cin[:, 1] & ~cin[:, 3] & ~centre_in
    split13 = cin[:, 1] & cin[:, 3] & ~cin[:, 0] & ~cin[:, 2] & ~centre_in
    saddles = np.concatenate([slots[split02][:, [0, 1, 7]], slots[split02][:, [4, 5, 3]],
                              slots[split13][:, [2, 3, 1]], slots[split13][:, [6, 7, 5]]])
    valid = slots >= 0
    n_valid = valid.sum(axis=1)
    keep = (n_valid >= 3) & ~mergeable.ravel() & ~split02 & ~split13
    slots, valid, n_valid = slots[keep], valid[keep], n_valid[keep]
    # Compact each cell's valid slots to the front, keeping their (counter-clockwise) order: the
    # vertices lie on the cell's boundary in order, so they form a convex polygon: fan it.
    order = np.argsort(~valid, axis=1, kind="stable")
    poly = np.take_along_axis(slots, order, axis=1)
    tris = [runs, saddles]
    for k in range(1, 5):
        has = n_valid >= k + 2
        tris.append(np.stack([poly[has, 0], poly[has, k], poly[has, k + 1]], axis=1))
    faces_cut = np.concatenate(tris)
    used, faces_cut = np.unique(faces_cut, return_inverse=True)
    faces_cut = faces_cut.reshape(-1, 3)
    uv_used = uv_all[used]
    tri_of, bary = tri_all[used], bary_all[used]
    corner_vertices = faces[tri_of]  # (p, 3)
    pos = np.einsum("pk,pkd->pd", bary, np.asarray(mesh_positions, np.float64)[corner_vertices])
    normals = None
    if mesh_normals is not None:
        normals = np.einsum("pk,pkd->pd", bary, np.asarray(mesh_normals, np.float64)[corner_vertices])
        normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    # Drop triangles that collapse in current space (clipped at a ribbon end, squeezed at a fold):
    # below 1e-4 of a texel's area they show nothing, and in float32 their normals are NaN.
    e1 = pos[faces_cut[:, 1]] - pos[faces_cut[:, 0]]
    e2 = pos[faces_cut[:, 2]] - pos[faces_cut[:, 0]]
    area = np.linalg.norm(np.cross(e1, e2), axis=1)
    faces_cut = faces_cut[area > 2e-4 * texel_size * texel_size]
    # A cell that straddles a broken joint (the ribbon's two quads there lie on different pieces)
    # would stretch across the gap between them: drop triangles whose edges are longer in current
    # space than the ribbon's own map stretches their uv edges (× STRETCH_LIMIT).
    faces_cut = faces_cut[~torn_across(faces_cut, uv_used, pos, tri_of, mesh_uv, np.asarray(mesh_positions, np.float64), faces)]
    if len(faces_cut) == 0:
        return None
    return FringeMesh(positions=pos, normals=normals, uv=uv_used, depth=depth_all[used], faces=faces_cut)
