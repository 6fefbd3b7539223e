"""Mitered ribbon geometry (pipeline/texture/ribbon.py): shared joint edges, no overlaps, bounded sharp bends."""
import numpy as np
import pytest
import shapely

from pipeline.texture import ribbon as rb
from pipeline.tolerances import TOL

W = 2e-3  # fringe width (m)


def polyline(turns_deg, lengths, start=(0.0, 0.0)):
    """A polyline that turns left by each angle in turns_deg (degrees) between edges of `lengths` (m)."""
    heading, p = 0.0, [np.array(start, float)]
    for i, length in enumerate(lengths):
        if i:
            heading += np.radians(turns_deg[i - 1])
        p.append(p[-1] + length * np.array([np.cos(heading), np.sin(heading)]))
    return np.array(p)


ZIGZAG = polyline([40, -60, 25, -35, 50, -20], [6e-3, 4e-3, 7e-3, 5e-3, 6e-3, 4e-3, 8e-3])
ARC = polyline([8] * 12, [3e-3] * 13)


def strip(points):
    J = rb.joint_offsets(points, W / 2)
    return points - J, points + J


def quads_of(points):
    lower, upper = strip(points)
    return shapely.polygons(rb.quad_polygons(lower, upper))


@pytest.mark.parametrize("points", [ZIGZAG, ARC], ids=["zigzag", "arc"])
def test_consecutive_quads_share_their_joint_edge_exactly(points):
    lower, upper = strip(points)
    faces = rb.strip_faces(lower, upper)
    k = len(points)
    for q in range(k - 2):
        edge = {2 * q + 2, 2 * q + 3}  # joint q+1: its lower and upper vertex
        this = [set(f) for f in faces[2 * q:2 * q + 2]]
        nxt = [set(f) for f in faces[2 * q + 2:2 * q + 4]]
        assert sum(edge <= f for f in this) == 1 and sum(edge <= f for f in nxt) == 1
    # The quads' outlines use the very same coordinates at the joint.
    poly = rb.quad_polygons(lower, upper)
    assert np.array_equal(poly[:-1, 1], poly[1:, 0]) and np.array_equal(poly[:-1, 2], poly[1:, 3])


def test_miter_puts_the_joint_on_both_offset_lines():
    p = ZIGZAG
    lower, upper = strip(p)
    for i in range(1, len(p) - 1):
        for a, b in ((p[i - 1], p[i]), (p[i], p[i + 1])):
            d = (b - a) / np.linalg.norm(b - a)
            n = np.array([-d[1], d[0]])
            assert np.dot(upper[i] - a, n) == pytest.approx(W / 2, rel=1e-9)
            assert np.dot(lower[i] - a, n) == pytest.approx(-W / 2, rel=1e-9)


@pytest.mark.parametrize("points", [ZIGZAG, ARC], ids=["zigzag", "arc"])
def test_no_two_quads_of_a_side_overlap(points):
    quads = quads_of(points)
    assert np.all(shapely.is_valid(quads))
    area = shapely.area(quads)
    for i in range(len(quads)):
        for j in range(i + 1, len(quads)):
            assert shapely.area(shapely.intersection(quads[i], quads[j])) <= 1e-9 * min(area[i], area[j])
    # Together they tile the strip: the union's area is the sum.
    assert shapely.area(shapely.union_all(quads)) == pytest.approx(area.sum(), rel=1e-9)


@pytest.mark.parametrize("bend_deg", [170.0, 10.0])
@pytest.mark.parametrize("lengths", [(10e-3, 10e-3), (3e-3, 12e-3), (1.5e-3, 1.5e-3)])
def test_sharp_and_gentle_bends_give_valid_bounded_quads(bend_deg, lengths):
    # bend_deg is the angle between the two edges at the joint: 170° is nearly straight, 10° a hairpin.
    turn = 180.0 - bend_deg
    for sign in (1, -1):
        p = polyline([sign * turn], list(lengths))
        lower, upper = strip(p)
        quads = shapely.polygons(rb.quad_polygons(lower, upper))
        assert np.all(shapely.is_valid(quads)) and np.all(shapely.area(quads) > 0)
        faces = rb.strip_faces(lower, upper)
        pts = np.empty((2 * len(p), 2))
        pts[0::2], pts[1::2] = lower, upper
        a2 = rb.signed_area2(pts[faces[:, 0]], pts[faces[:, 1]], pts[faces[:, 2]])
        assert np.all(a2 > 0)
        # Both triangles of a quad fill it: no triangle leaves its quad.
        assert a2.reshape(-1, 2).sum(axis=1) / 2 == pytest.approx(shapely.area(quads), rel=1e-9)
        # Bounded: no vertex further than the miter limit from its joint, and none past the next joint.
        reach = np.linalg.norm(upper - p, axis=1)
        assert np.all(np.isfinite(reach)) and np.all(reach <= TOL.miter_limit * W / 2 * (1 + 1e-12))
        assert np.all(np.linalg.norm(lower - p, axis=1) <= TOL.miter_limit * W / 2 * (1 + 1e-12))


def test_affine_maps_reproduce_the_vertices():
    rest = np.array([[0, 0], [1, 0], [0, 1], [1, 1]], float)
    pos = np.array([[0.1, 0, 0], [1.2, 0.1, 0], [0, 0.9, 0.2], [1.0, 1.1, 0.0]])
    tris = np.array([[0, 1, 2], [1, 3, 2]])
    F, c = rb.affine_maps(rest, pos, tris)
    for t in range(2):
        np.testing.assert_allclose(rb.apply_map(F[[t] * 3], c[[t] * 3], rest[tris[t]]), pos[tris[t]], atol=1e-12)


def test_half_edge_triangles_finds_the_triangle_holding_the_directed_edge():
    tris = np.array([[0, 1, 2], [1, 3, 2]])
    t = rb.half_edge_triangles(tris, np.array([0, 2, 1, 2]), np.array([1, 1, 2, 0]), 4)
    assert t.tolist() == [0, 1, 0, 0]
    assert rb.half_edge_triangles(tris, np.array([1]), np.array([0]), 4).tolist() == [-1]
