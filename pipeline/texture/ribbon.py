"""Ribbon geometry of the torn edges: mitered quad strips along a crack polyline (paper §3.4, Fig. 9),
the deformation maps that carry them from rest to current space, and their triangulation.

A ribbon straddles its crack: joint i of the polyline p_0 … p_{k−1} (rest space, m) carries the
segment p_i + λ·J_i / (w/2), λ ∈ [−w/2, w/2], where λ is the offset along the polyline's left normal
(positive into side 0's paper) and J_i the joint's miter vector. At an interior joint J_i lies on
the bisector of the two edges' normals with the length that puts both offset lines at distance w/2
(their intersection, the miter), bounded twice so that no quad spikes or folds:
- |J_i| ≤ TOL.miter_limit · w/2 (a sharp corner narrows the strip instead of growing a spike);
- its component along each adjacent edge ≤ TOL.miter_edge_fraction × the shorter adjacent edge, so the
  two ends of one quad never cross and every quad is a simple quadrilateral.
End joints are square caps (J ⟂ the end edge). Quad q spans joints q and q+1; consecutive quads
share their joint segment exactly (the same two vertices). The band of a crack, the union of its
quads, is what the texture stage cuts out of the sheet, so ribbons and sheet tile the rest plane.

Both sides of a crack use the same rest quads (side 0 with v = 0 at λ = +w/2, side 1 at λ = −w/2),
split by the same diagonal, so their texels coincide in rest space and their alpha maps can be
exact complements.
"""
from __future__ import annotations

import numpy as np

from pipeline.tolerances import TOL



def _left_normals(d: np.ndarray) -> np.ndarray:
    return np.stack([-d[:, 1], d[:, 0]], axis=1)


def joint_offsets(points: np.ndarray, half_width: float) -> np.ndarray:
    """Miter vectors J of a polyline's joints.

    points: (k, 2) float64, k ≥ 2, rest positions (m) with distinct neighbours.
    half_width: w/2 (m). Returns (k, 2) float64 (m): the joint segment i runs from points[i] − J[i]
    (λ = −w/2, right) to points[i] + J[i] (λ = +w/2, left)."""
    p = np.asarray(points, dtype=np.float64)
    e = np.diff(p, axis=0)
    length = np.linalg.norm(e, axis=1)
    d = e / length[:, None]
    n = _left_normals(d)
    J = np.empty_like(p)
    J[0] = half_width * n[0]
    J[-1] = half_width * n[-1]
    if len(p) > 2:
        na, nb = n[:-1], n[1:]
        m = na + nb
        m_len = np.linalg.norm(m, axis=1)
        # An exact reversal has no bisector: fall back to the incoming direction (degenerate but finite).
        straight_back = m_len <= TOL.same_point
        m = np.where(straight_back[:, None], d[:-1], m / np.where(straight_back, 1.0, m_len)[:, None])
        cos_half = np.einsum("ij,ij->i", m, nb)          # m·n = cos(φ/2), φ the turn angle
        sin_half = np.abs(np.einsum("ij,ij->i", m, d[1:]))  # |m·d| = sin(φ/2)
        scale = 1.0 / np.maximum(cos_half, 1.0 / TOL.miter_limit)
        shortest = np.minimum(length[:-1], length[1:])
        along_cap = TOL.miter_edge_fraction * shortest / (half_width * np.maximum(sin_half, TOL.same_point))
        J[1:-1] = (half_width * np.minimum(scale, along_cap))[:, None] * m
    return J


def signed_area2(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Twice the signed area of triangles (a, b, c), each (m, 2) (positive: counter-clockwise)."""
    return (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])


def strip_diagonals(lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """Which diagonal splits each quad of a strip into two valid triangles.

    lower, upper: (k, 2) float64, the λ = −w/2 and λ = +w/2 ends of each joint (rest space).
    Returns (k−1,) bool: True for lower_q–upper_{q+1}, used unless it leaves the quad (a reflex
    corner), False for upper_q–lower_{q+1}; a simple quadrilateral always has one of the two inside."""
    a, b, c, d = lower[:-1], lower[1:], upper[1:], upper[:-1]
    abc, acd = signed_area2(a, b, c), signed_area2(a, c, d)
    orient = np.sign(abc + acd)  # the shoelace area of the quad
    return (orient * abc > 0) & (orient * acd > 0)


def strip_faces(lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """Two counter-clockwise (rest space) triangles per quad of a strip, split by `strip_diagonals`.

    lower, upper: (k, 2) float64 as in `strip_diagonals`. Vertex 2i is lower[i], 2i+1 is upper[i].
    Returns (2(k−1), 3) int64; faces 2q and 2q+1 come from quad q."""
    k = len(lower)
    q = np.arange(k - 1)
    a, b, c, d = 2 * q, 2 * q + 2, 2 * q + 3, 2 * q + 1  # lower_q, lower_{q+1}, upper_{q+1}, upper_q
    pts = np.empty((2 * k, 2))
    pts[0::2], pts[1::2] = lower, upper
    ok_ac = strip_diagonals(lower, upper)
    t1 = np.where(ok_ac[:, None], np.stack([a, b, c], 1), np.stack([a, b, d], 1))
    t2 = np.where(ok_ac[:, None], np.stack([a, c, d], 1), np.stack([b, c, d], 1))
    faces = np.stack([t1, t2], axis=1).reshape(-1, 3)
    return orient_ccw(pts, faces)


def orient_ccw(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """`faces` (m, 3) with the vertex order of every triangle whose signed area in `points` (n, ≥2;
    x, y used) is negative reversed, so all are counter-clockwise seen from +z."""
    p = np.asarray(points)[:, :2]
    neg = signed_area2(p[faces[:, 0]], p[faces[:, 1]], p[faces[:, 2]]) < 0
    return np.where(neg[:, None], faces[:, [0, 2, 1]], faces)


def quad_polygons(lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """Rest-space outlines of a strip's quads: (k−1, 4, 2) float64, counter-clockwise or not, in the
    order lower_q, lower_{q+1}, upper_{q+1}, upper_q."""
    return np.stack([lower[:-1], lower[1:], upper[1:], upper[:-1]], axis=1)


def affine_maps(rest: np.ndarray, pos: np.ndarray, tris: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each triangle's affine map from rest to current space, x = F r + c.

    rest: (n, 2) float64 (m); pos: (n, 3) float64 (m); tris: (m, 3) int64.
    Returns F (m, 3, 2) and c (m, 3), float64. Degenerate rest triangles get the map of their first
    vertex (F = 0)."""
    r0, r1, r2 = rest[tris[:, 0]], rest[tris[:, 1]], rest[tris[:, 2]]
    x0, x1, x2 = pos[tris[:, 0]], pos[tris[:, 1]], pos[tris[:, 2]]
    R = np.stack([r1 - r0, r2 - r0], axis=2)  # (m, 2, 2), columns are edge vectors
    X = np.stack([x1 - x0, x2 - x0], axis=2)  # (m, 3, 2)
    det = R[:, 0, 0] * R[:, 1, 1] - R[:, 0, 1] * R[:, 1, 0]
    ok = np.abs(det) > TOL.same_point * np.maximum(np.einsum("mij,mij->m", R, R), TOL.same_point)
    inv = np.stack([np.stack([R[:, 1, 1], -R[:, 0, 1]], 1), np.stack([-R[:, 1, 0], R[:, 0, 0]], 1)], 1)
    inv = inv / np.where(ok, det, 1.0)[:, None, None]
    F = np.einsum("mij,mjk->mik", X, inv) * ok[:, None, None]
    c = x0 - np.einsum("mij,mj->mi", F, r0)
    return F, c


def half_edge_triangles(tris: np.ndarray, a: np.ndarray, b: np.ndarray, n_vertices: int) -> np.ndarray:
    """Index of the triangle that holds the directed edge a[i] → b[i] counter-clockwise, −1 if none.

    tris: (m, 3) int64; a, b: (k,) int64 vertex indices. Returns (k,) int64."""
    he_a = tris.reshape(-1)
    he_b = tris[:, [1, 2, 0]].reshape(-1)
    keys = he_a * n_vertices + he_b
    order = np.argsort(keys, kind="stable")
    sk = keys[order]
    want = np.asarray(a, dtype=np.int64) * n_vertices + np.asarray(b, dtype=np.int64)
    i = np.minimum(np.searchsorted(sk, want), len(sk) - 1)
    found = sk[i] == want
    return np.where(found, order[i] // 3, -1)


def joint_maps(F: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-joint maps from per-edge maps F (k−1, 3, 2), c (k−1, 3): an end joint takes its edge's
    map, an interior joint the mean of its two edges' maps (one map per joint, so consecutive quads
    share their joint edge in current space too). Returns (k, 3, 2), (k, 3)."""
    Fj = np.concatenate([F[:1], 0.5 * (F[:-1] + F[1:]), F[-1:]])
    cj = np.concatenate([c[:1], 0.5 * (c[:-1] + c[1:]), c[-1:]])
    return Fj, cj


def apply_map(F: np.ndarray, c: np.ndarray, r: np.ndarray) -> np.ndarray:
    """x = F r + c for (k, 3, 2), (k, 3), (k, 2) → (k, 3)."""
    return np.einsum("kij,kj->ki", F, r) + c


def strip_points(lower: np.ndarray, upper: np.ndarray, diagonal: np.ndarray, quad: np.ndarray,
                 a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rest points of strip texture coordinates under the strip's piecewise-linear (per triangle) map.

    lower, upper: (k, 2); diagonal: (k−1,) bool from `strip_diagonals`; quad: int array, the quad of
    each sample; a ∈ [0, 1]: position along the quad (0 at joint q); b ∈ [0, 1]: across (0 at
    lower, 1 at upper); quad, a, b broadcast together. Returns (..., 2) float64 (m)."""
    p00, p01 = lower[quad], upper[quad]
    p10, p11 = lower[quad + 1], upper[quad + 1]
    a, b = np.asarray(a)[..., None], np.asarray(b)[..., None]
    main = diagonal[quad][..., None]
    # Diagonal (0,0)–(1,1): triangle (00, 10, 11) below it, (00, 01, 11) above.
    below = a >= b
    on_main = np.where(below, p00 + a * (p10 - p00) + b * (p11 - p10), p00 + b * (p01 - p00) + a * (p11 - p01))
    # Diagonal (0,1)–(1,0): triangle (00, 10, 01) below it, (11, 01, 10) above.
    near = a + b <= 1
    on_anti = np.where(near, p00 + a * (p10 - p00) + b * (p01 - p00),
                       p11 + (1 - a) * (p01 - p11) + (1 - b) * (p10 - p11))
    return np.where(main, on_main, on_anti)
