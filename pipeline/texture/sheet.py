"""The trimmed sheet: the step mesh with the crack bands cut away, so that ribbons and sheet tile the
paper exactly once (texture stage, see pipeline/texture.py).

Each ribbon straddles its crack, so the sheet under the ribbons' inner halves would be doubled. This
module removes the band (the union of all ribbon quads, rest space) from the mesh: triangles that do
not meet it pass through unchanged; each triangle that does is clipped in rest space (polygon
difference), re-triangulated (constrained Delaunay) and its new vertices carried to current space by
that triangle's own affine rest → current map, so the trimmed sheet deforms exactly like the mesh.
New vertices on an edge shared by two clipped triangles are welded (same rest and current point).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from pipeline.texture.ribbon import affine_maps, apply_map, orient_ccw, signed_area2
from pipeline.tolerances import TOL


@dataclass(frozen=True, eq=False)
class TrimmedSheet:
    """rest: (n, 2) float64 (m); pos: (n, 3) float64 (m); faces: (m, 3) int64, counter-clockwise in
    rest space. clipped: how many source triangles met the band; kept: how many passed through."""

    rest: np.ndarray
    pos: np.ndarray
    faces: np.ndarray
    clipped: int
    kept: int


def band_geometry(quads: list[np.ndarray]) -> shapely.Geometry:
    """The union of ribbon quads, each array (q, 4, 2) float64 rest-space outlines (m)."""
    polys = shapely.polygons(np.concatenate(quads)) if quads else np.array([], dtype=object)
    polys = np.where(shapely.is_valid(polys), polys, shapely.make_valid(polys))
    return shapely.union_all(polys)


def _weld(points: np.ndarray, tol: float) -> np.ndarray:
    """Representative index (first occurrence) of every point within `tol` of another: (n,) int64."""
    n = len(points)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    pairs = cKDTree(points).query_pairs(tol, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n)) if len(pairs) else \
        coo_matrix((n, n))
    _, label = connected_components(graph, directed=False)
    first = np.full(label.max() + 1, n, dtype=np.int64)
    np.minimum.at(first, label, np.arange(n))
    return first[label]


def trim_sheet(rest: np.ndarray, pos: np.ndarray, tris: np.ndarray, band: shapely.Geometry) -> TrimmedSheet:
    """The mesh (rest (n, 2) m, pos (n, 3) m, tris (m, 3) CCW in rest) minus `band` (rest space).

    Untouched vertices keep their order; unused vertices are dropped; clipped pieces are appended.
    Slivers below TOL.min_area_fraction of the mean triangle area are dropped."""
    scale = float(np.ptp(rest, axis=0).max()) if len(rest) else 1.0
    tol = TOL.same_point * max(scale, 1.0) * 10.0
    area2 = signed_area2(rest[tris[:, 0]], rest[tris[:, 1]], rest[tris[:, 2]])
    min_area2 = TOL.min_area_fraction * float(np.abs(area2).mean()) if len(tris) else 0.0
    tri_polys = shapely.polygons(rest[tris])
    shapely.prepare(band)
    meets = shapely.intersects(tri_polys, band)
    meets[meets] = shapely.area(shapely.intersection(tri_polys[meets], band)) > 0.5 * min_area2
    hit = np.flatnonzero(meets)
    keep = tris[~meets]
    if len(hit):
        pieces = shapely.constrained_delaunay_triangles(shapely.difference(tri_polys[hit], band))
        parts, owner = shapely.get_parts(pieces, return_index=True)
        triangle = shapely.get_num_coordinates(parts) == 4  # closed rings of 4: triangles only
        parts, owner = parts[triangle], owner[triangle]
        corners = shapely.get_coordinates(shapely.get_exterior_ring(parts)).reshape(-1, 4, 2)[:, :3]
        src = hit[owner]
        a2 = signed_area2(corners[:, 0], corners[:, 1], corners[:, 2])
        big = np.abs(a2) > min_area2
        corners, src = corners[big], src[big]
    else:
        corners, src = np.zeros((0, 3, 2)), np.zeros(0, dtype=np.int64)
    # Corners that are corners of their source triangle stay that mesh vertex.
    src_rest = rest[tris[src]]  # (p, 3, 2)
    dist = np.linalg.norm(corners[:, :, None, :] - src_rest[:, None, :, :], axis=3)  # (p, 3 corners, 3 src)
    is_old = dist.min(axis=2) <= tol
    old_index = tris[src][np.arange(len(src))[:, None], dist.argmin(axis=2)]
    F, c = affine_maps(rest, pos, tris[src]) if len(src) else (np.zeros((0, 3, 2)), np.zeros((0, 3)))
    new_rest = corners[~is_old]
    which = np.nonzero(~is_old)[0]
    new_pos = apply_map(F[which], c[which], new_rest) if len(which) else np.zeros((0, 3))
    rep = _weld(np.concatenate([new_rest, new_pos], axis=1), tol)
    uniq, new_id = np.unique(rep, return_inverse=True)
    n = len(rest)
    corner_index = np.where(is_old, old_index, 0)
    corner_index[~is_old] = n + new_id
    faces = np.concatenate([keep, corner_index.reshape(-1, 3)])
    all_rest = np.concatenate([rest, new_rest[uniq]])
    all_pos = np.concatenate([pos, new_pos[uniq]])
    used, faces_c = np.unique(faces, return_inverse=True)
    faces_c = faces_c.reshape(-1, 3)
    out_rest = all_rest[used]
    return TrimmedSheet(rest=out_rest, pos=all_pos[used], faces=orient_ccw(out_rest, faces_c),
                        clipped=len(hit), kept=len(keep))
