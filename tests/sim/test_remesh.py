"""Local remeshing after a break (paper §3.3): the mesh stays valid for any valence, at boundary
nodes, at crack tips and when the crack line passes near a vertex."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.sim.mesh import (Mesh, boundary_half_edges, components, grid_mesh, jittered_mesh, make_mesh,
                           mesh_problems, signed_areas)
from pipeline.sim.remesh import break_node
from pipeline.tolerances import TOL


def wheel(k: int, phase: float = 0.1) -> Mesh:
    """A centre node of valence k inside two rings of k nodes (the centre is interior)."""
    a1 = 2 * np.pi * np.arange(k) / k + phase
    a2 = a1 + np.pi / k
    pts = np.vstack([[0.0, 0.0], np.column_stack([np.cos(a1), np.sin(a1)]),
                     3.0 * np.column_stack([np.cos(a2), np.sin(a2)])])
    r1 = 1 + np.arange(k)
    r2 = 1 + k + np.arange(k)
    nxt = np.roll(np.arange(k), -1)
    tris = np.vstack([np.column_stack([np.zeros(k, int), r1, r1[nxt]]),
                      np.column_stack([r1, r2, r1[nxt]]),
                      np.column_stack([r1[nxt], r2, r2[nxt]])])
    return make_mesh(pts, tris)


def deformed(mesh: Mesh, seed: int = 0) -> Mesh:
    """The same mesh with a small, orientation-preserving current displacement."""
    rng = np.random.default_rng(seed)
    scale = 0.01 * np.sqrt(np.abs(signed_areas(mesh.rest, mesh.tris)).mean())
    return mesh.with_(pos=mesh.rest + rng.normal(scale=scale, size=mesh.rest.shape))


def assert_valid_after_break(before: Mesh, result) -> None:
    after = result.mesh
    assert mesh_problems(after) == []
    a0 = signed_areas(before.rest, before.tris).sum()
    assert abs(signed_areas(after.rest, after.tris).sum() - a0) <= 1e-12 * abs(a0)
    # Every crack edge is now a boundary edge on both sides (two half-edges between the two points).
    bnd = boundary_half_edges(after.tris)
    groups = {tuple(x) for x in np.sort(after.origin[bnd], axis=1).tolist()}
    for cut in result.cuts:
        key = tuple(sorted((int(after.origin[cut.start]), int(after.origin[cut.end]))))
        assert key in groups
        hits = np.sort(after.origin[bnd], axis=1)
        assert (hits == np.array(key)).all(axis=1).sum() == 2
    # The old vertices keep their indices and rest positions.
    np.testing.assert_array_equal(after.rest[: before.n_nodes], before.rest)


@pytest.mark.parametrize("valence", [3, 4, 5, 6, 7, 8])
@pytest.mark.parametrize("angle", [0.0, 0.37, 1.3, 2.2])
def test_interior_break_keeps_mesh_valid_for_any_valence(valence, angle):
    mesh = deformed(wheel(valence))
    d = np.array([np.cos(angle), np.sin(angle)])
    result = break_node(mesh, 0, d)
    assert result is not None
    assert_valid_after_break(mesh, result)
    assert len(result.cuts) == 2  # an interior node cracks both ways
    assert np.count_nonzero(result.mesh.origin == 0) == 2  # the node was duplicated once
    assert not any(c.end_split for c in result.cuts)  # both ends are interior tips
    # every star triangle went to exactly one of the two copies
    star_before = np.count_nonzero((mesh.tris == 0).any(axis=1))
    t = result.mesh.tris
    copies = np.flatnonzero(result.mesh.origin == 0)
    per_copy = [np.count_nonzero((t == c).any(axis=1)) for c in copies]
    assert all(n > 0 for n in per_copy) and sum(per_copy) >= star_before


@pytest.mark.parametrize("angle", [0.05, 0.6, 1.2])
def test_boundary_node_cracks_into_the_sheet(angle):
    mesh = deformed(grid_mesh(1.0, 0.5, 8), seed=1)
    node = int(np.flatnonzero(np.isclose(mesh.rest[:, 1], 0.5) & np.isclose(mesh.rest[:, 0], 0.5))[0])
    d = np.array([np.cos(angle), np.sin(angle)])  # even nearly along the edge it turns inward
    result = break_node(mesh, node, d)
    assert result is not None
    assert_valid_after_break(mesh, result)
    assert len(result.cuts) == 1
    end = result.cuts[0].end
    assert result.mesh.rest[end, 1] < 0.5  # into the sheet, not along or out of it


def test_crack_line_near_a_vertex_goes_through_it():
    mesh = wheel(5, phase=0.0)
    target = 1  # first ring vertex, at angle 0; the opposite half-line meets an edge mid-way
    eps = 0.5 * TOL.snap_fraction * (2 * np.pi / 5)  # well within the snap tolerance
    d = np.array([np.cos(eps * 0.3), np.sin(eps * 0.3)])
    result = break_node(mesh, 0, d)
    assert_valid_after_break(mesh, result)
    ends = {c.end for c in result.cuts}
    assert target in ends  # no new vertex next to it, so no sliver
    assert result.mesh.n_nodes == mesh.n_nodes + 2  # one copy of the centre + one new vertex opposite


def test_no_sliver_triangles_after_many_breaks():
    mesh = deformed(jittered_mesh(1.0, 1.0, 8, 0.3, np.random.default_rng(2)), seed=3)
    rng = np.random.default_rng(9)
    min_area_before = np.abs(signed_areas(mesh.rest, mesh.tris)).min()
    interior = [v for v in range(mesh.n_nodes) if 0.2 < mesh.rest[v, 0] < 0.8 and 0.2 < mesh.rest[v, 1] < 0.8]
    for v in rng.choice(interior, 6, replace=False):
        a = rng.uniform(0, np.pi)
        result = break_node(mesh, int(v), np.array([np.cos(a), np.sin(a)]))
        if result is None:
            continue
        assert_valid_after_break(mesh, result)
        mesh = result.mesh
    # splits keep at least the snap fraction of the split triangle on either side
    assert np.abs(signed_areas(mesh.rest, mesh.tris)).min() >= TOL.snap_fraction * min_area_before * 0.5


def test_tip_continues_forward_only():
    mesh = deformed(grid_mesh(1.0, 1.0, 10), seed=4)
    centre = int(np.flatnonzero(np.isclose(mesh.rest, [0.5, 0.5]).all(axis=1))[0])
    r1 = break_node(mesh, centre, np.array([1.0, 0.05]))
    tip = max(r1.cuts, key=lambda c: r1.mesh.rest[c.end, 0]).end  # the tip towards +x
    r2 = break_node(r1.mesh, tip, np.array([1.0, -0.1]))
    assert_valid_after_break(r1.mesh, r2)
    assert len(r2.cuts) == 1
    new_end = r2.cuts[0].end
    assert r2.mesh.rest[new_end, 0] > r2.mesh.rest[tip, 0]  # forward, away from the crack
    assert np.count_nonzero(r2.mesh.origin == r2.mesh.origin[tip]) == 2


def test_crack_reaching_the_boundary_separates_a_piece():
    mesh = grid_mesh(1.0, 0.4, 10)
    d = np.array([0.0, 1.0])
    node = int(np.flatnonzero(np.isclose(mesh.rest, [0.5, 0.4]).all(axis=1))[0])
    pieces0, _ = components(mesh.n_nodes, mesh.tris)
    for _ in range(10):
        result = break_node(mesh, node, d)
        assert_valid_after_break(mesh, result)
        mesh = result.mesh
        (cut,) = result.cuts
        if cut.end_split:  # reached the bottom edge
            break
        node = cut.end
    assert cut.end_split
    pieces, _ = components(mesh.n_nodes, mesh.tris)
    assert pieces == pieces0 + 1


def test_crack_meeting_another_crack_joins_it_at_a_vertex():
    mesh = grid_mesh(1.0, 1.0, 10)
    at = lambda x, y: int(np.flatnonzero(np.isclose(mesh.rest, [x, y]).all(axis=1))[0])  # noqa: E731
    r1 = break_node(mesh, at(0.5, 0.5), np.array([0.0, 1.0]))  # vertical crack through the centre
    r2 = break_node(r1.mesh, at(0.3, 0.5), np.array([1.0, 0.0]))  # horizontal, interior: runs into it
    assert_valid_after_break(r1.mesh, r2)
    r3 = break_node(r2.mesh, max(r2.cuts, key=lambda c: r2.mesh.rest[c.end, 0]).end, np.array([1.0, 0.0]))
    assert_valid_after_break(r2.mesh, r3)
    assert any(c.end_split for c in r3.cuts)  # joined the first crack: its vertex was split too
    assert all(np.isin(r3.mesh.origin[[c.end for c in r3.cuts]], r3.mesh.origin[:r2.mesh.n_nodes]))


def test_breaks_leave_the_earlier_mesh_and_its_incidence_unchanged():
    """The persistent mesh: a break shares storage with the mesh it came from, which keeps its
    arrays; the carried vertex incidence and group sizes equal a fresh build after every break."""
    from pipeline.sim.mesh import Topology, jittered_mesh

    m0 = jittered_mesh(0.3, 0.2, 14, 0.3, np.random.default_rng(5))
    before = [a.copy() for a in (m0.rest, m0.pos, m0.tris, m0.origin)]
    m = m0
    m.triangles_at(0)  # build the incidence once; the breaks carry it
    for node in (60, 61, 62, 100):
        r = break_node(m, node, np.array([0.3, 1.0]))
        if r is None:
            continue
        m = r.mesh
        fresh = Topology.build(m.tris, m.origin, m.n_nodes)
        for v in range(m.n_nodes):
            assert m.triangles_at(v) == fresh.triangles_at(v)
        np.testing.assert_array_equal(m.topology().group_size.array(), fresh.group_size.array())
        assert not mesh_problems(m)
    assert m.n_nodes > m0.n_nodes
    for a, b in zip(before, (m0.rest, m0.pos, m0.tris, m0.origin)):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(AttributeError):
        m0.tris = m.tris
    with pytest.raises(ValueError):
        m0.tris[0, 0] = 1  # the arrays are read-only
    with pytest.raises(TypeError, match="unknown"):
        m0.with_(position=m0.pos)


def test_a_vertex_that_outgrows_its_incidence_slots_gets_a_rebuilt_incidence():
    from pipeline.sim.mesh import Mesh, Topology, grid_mesh
    from pipeline.sim.rows import Rows

    m = grid_mesh(0.3, 0.2, 8)
    full = Topology.build(m.tris, m.origin, m.n_nodes)
    width = int(np.bincount(m.tris.ravel()).max())  # no spare slot: the first vertex that gains a triangle overflows
    m = Mesh(m.rest, m.pos, m.tris, m.origin, Topology(Rows.of(full.incident.array()[:, :width]), full.group_size, width))
    overflowed = False
    for node in range(10, m.n_nodes, 7):  # breaks until one overflows
        r = break_node(m, node, np.array([0.3, 1.0]))
        if r is None:
            continue
        overflowed |= r.mesh._topology is None
        m = r.mesh
        fresh = Topology.build(m.tris, m.origin, m.n_nodes)
        assert all(m.triangles_at(v) == fresh.triangles_at(v) for v in range(m.n_nodes))
        if overflowed:
            break
    assert overflowed
