"""The texture stage (pipeline/texture/) on real simulation steps of the default
scene: complementary sides, exact tiling at zero gap, temporal coherence, resolution, area
conservation of the trimmed sheet, bad input and the CLI."""
import json
import shutil

import numpy as np
import pytest
import shapely

from pipeline.texture import CrackLine, StepMesh, bake, bake_step, read_step
from pipeline.texture.inputs import parse_crack_record
from pipeline.texture.ribbons import bake_crack
from pipeline.io.exr import read_exr
from pipeline.io.ply import read_ply
from pipeline.scene import SceneError, load_scene
from pipeline.sim.stage import run
from tests.conftest import DEFAULT_SCENE, run_cli


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    """(scene, out dir) with the default scene simulated into out/sim."""
    d = tmp_path_factory.mktemp("texture")
    scene_path = d / "default.toml"
    shutil.copy(DEFAULT_SCENE, scene_path)
    scene = load_scene(scene_path)
    out = d / "out"
    run(scene, out, log=lambda s: None)
    return scene, out


def last_step(scene):
    return scene.simulation.steps


def baked(sim, step, zero_gap=False):
    scene, out = sim
    mesh, cracks = read_step(scene, out, step)
    if zero_gap:
        mesh = StepMesh(rest=mesh.rest, pos=np.c_[mesh.rest, np.zeros(len(mesh.rest))], tris=mesh.tris)
    return mesh, cracks, bake(scene, mesh, cracks, step)


def tri_area(rest, faces):
    a, b, c = rest[faces[:, 0]], rest[faces[:, 1]], rest[faces[:, 2]]
    return 0.5 * np.abs((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))


def locate(points, verts, faces):
    """For (p, 2) points and a triangle mesh: (p,) index of a containing triangle (−1: none), the
    (p, 3) barycentric weights, and how many triangles contain each point."""
    a, b, c = verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]
    v0, v1 = b - a, c - a
    det = v0[:, 0] * v1[:, 1] - v0[:, 1] * v1[:, 0]
    d = points[:, None, :] - a[None]
    l1 = (d[..., 0] * v1[None, :, 1] - d[..., 1] * v1[None, :, 0]) / det
    l2 = (v0[None, :, 0] * d[..., 1] - v0[None, :, 1] * d[..., 0]) / det
    inside = (l1 >= 0) & (l2 >= 0) & (l1 + l2 <= 1)
    t = np.where(inside.any(axis=1), inside.argmax(axis=1), -1)
    rows = np.arange(len(points))
    w = np.stack([1 - l1[rows, t] - l2[rows, t], l1[rows, t], l2[rows, t]], axis=1)
    return t, w, inside.sum(axis=1)


def alpha_at(points, r):
    """α of ribbon side `r` at rest points (nearest texel through its uv), 0 off the ribbon."""
    t, w, _ = locate(points, r.rest, r.faces)
    uv = np.einsum("pk,pkj->pj", w, r.uv[r.faces[np.maximum(t, 0)]])
    nv, nu = r.alpha.shape
    i = np.clip((uv[:, 0] * nu).astype(int), 0, nu - 1)
    j = np.clip((uv[:, 1] * nv).astype(int), 0, nv - 1)
    return np.where(t >= 0, r.alpha[j, i], 0.0)


def test_the_two_sides_are_complementary_within_one_texel(sim):
    _, _, ts = baked(sim, last_step(sim[0]))
    assert len(ts.cracks) >= 2
    for cb in ts.cracks:
        a0, a1 = cb.sides[0].alpha, cb.sides[1].alpha
        assert a0.shape == a1.shape
        total = a0[::-1] + a1  # side 1's row j is side 0's row nv-1-j: the same rest point
        drawn = total > 0      # texels clipped away (off the sheet, older crack's band) draw nothing
        assert drawn.mean() > 0.5
        assert np.abs(total[drawn] - 1).max() <= 1e-6
        # The outline: per column, side 0's paper and side 1's paper add up to the strip, ± one texel.
        cols = drawn.all(axis=0)
        assert np.abs(a0[:, cols].sum(axis=0) + a1[:, cols].sum(axis=0) - a0.shape[0]).max() <= 1
        # Each side is paper at its inner edge and clear at its outer edge, and the outline varies.
        assert np.all(a0[0, cols] == 1) and np.all(a0[-1, cols] == 0)
        assert np.all(a1[0, cols] == 1) and np.all(a1[-1, cols] == 0)
        assert a0[:, cols].sum(axis=0).std() > 3
        # Fibrous, not a hard step: some texels are partly paper.
        assert ((a0 > 0.05) & (a0 < 0.95)).mean() > 0.001


def test_sheet_and_ribbons_cover_every_point_exactly_once_at_zero_gap(sim):
    scene, _ = sim
    size = np.array([scene.sheet.width, scene.sheet.height])
    mesh, cracks, ts = baked(sim, last_step(scene), zero_gap=True)
    # Zero gap: side 0 and side 1 put texel (i, j) and (i, nv-1-j) at the same current point.
    for cb in ts.cracks:
        r0, r1 = cb.sides
        k2 = 2 * len(cb.quads) + 2  # the joints in order; duplicates of split joints follow them
        np.testing.assert_allclose(r0.pos[:k2].reshape(-1, 2, 3)[:, ::-1], r1.pos[:k2].reshape(-1, 2, 3), atol=1e-7)
        np.testing.assert_array_equal(r0.uv[:k2, 0], r1.uv[:k2, 0])
    band = shapely.union_all([shapely.union_all(shapely.polygons(cb.quads)) for cb in ts.cracks])
    # Sample the neighbourhood of the cracks: points on the polylines plus offsets up to ±1.5 w.
    rng = np.random.default_rng(0)
    w = scene.texture.fringe_width
    on = []
    for c in cracks:
        e = rng.integers(0, len(c.s) - 1, 1500)
        t = rng.uniform(0, 1, (1500, 1))
        on.append(c.rest[e] * (1 - t) + c.rest[e + 1] * t)
    pts = np.concatenate(on) + rng.uniform(-1.5 * w, 1.5 * w, (1500 * len(cracks), 2))
    pts = pts[np.all((pts > 0) & (pts < size), axis=1)]
    # Where two bands overlap the newer crack gives way texel by texel: skip a 2-texel seam there.
    bands = [shapely.union_all(shapely.polygons(cb.quads)) for cb in ts.cracks]
    seams = [shapely.boundary(shapely.intersection(bands[i], bands[j]))
             for i in range(len(bands)) for j in range(i + 1, len(bands))]
    seam = shapely.union_all(seams)
    far = shapely.distance(shapely.points(pts), seam) > 2 * scene.texture.texel_size
    pts = pts[far]
    _, _, n_sheet = locate(pts, ts.sheet.rest, ts.sheet.faces)
    cover = n_sheet + sum(alpha_at(pts, r) for cb in ts.cracks for r in cb.sides)
    in_band = shapely.contains_xy(band, pts[:, 0], pts[:, 1])
    assert in_band.mean() > 0.2 and (~in_band).mean() > 0.2
    assert np.all(n_sheet[in_band] == 0)
    np.testing.assert_allclose(cover, 1.0, atol=1e-6)


def test_sheet_area_plus_ribbon_inner_halves_equals_the_rest_area(sim):
    scene, _ = sim
    W, H = scene.sheet.width, scene.sheet.height
    mesh, cracks, ts = baked(sim, last_step(scene))
    assert tri_area(mesh.rest, mesh.tris).sum() == pytest.approx(W * H, rel=1e-6)
    inner = []
    for cb in ts.cracks:
        for r in cb.sides:
            joint = r.rest.reshape(-1, 2, 2)               # (k, inner/outer, 2)
            mid = joint.mean(axis=1)                      # the crack polyline
            inner.append(shapely.polygons(np.stack([mid[:-1], mid[1:], joint[1:, 0], joint[:-1, 0]], axis=1)))
    halves = shapely.intersection(shapely.union_all(np.concatenate(inner)), shapely.box(0, 0, W, H))
    sheet_area = tri_area(ts.sheet.rest, ts.sheet.faces).sum()
    assert sheet_area < W * H - 0.5 * shapely.area(halves)  # something was cut
    assert sheet_area + shapely.area(halves) == pytest.approx(W * H, rel=1e-9)
    # The trimmed sheet moves with the mesh: new vertices interpolate their triangle's motion.
    assert ts.sheet.clipped > 0 and ts.sheet.kept + ts.sheet.clipped == len(mesh.tris)


def test_old_part_of_a_growing_crack_keeps_its_texels_bit_identical(sim):
    scene, out = sim
    grown = 0
    for k in range(1, last_step(scene)):
        _, _, before = baked(sim, k)
        _, _, after = baked(sim, k + 1)
        old = {cb.sides[0].crack: cb for cb in before.cracks}
        for cb in after.cracks:
            prev = old.get(cb.sides[0].crack)
            if prev is None or prev.sides[0].s_range == cb.sides[0].s_range:
                continue
            grown += 1
            ts = scene.texture.texel_size
            for side in (0, 1):
                a, b = prev.sides[side], cb.sides[side]
                shift = int(round((a.s_range[0] - b.s_range[0]) / ts))
                assert shift >= 0 and b.alpha.shape[1] >= a.alpha.shape[1] + shift
                assert np.array_equal(b.alpha[:, shift:shift + a.alpha.shape[1]], a.alpha)
        if grown >= 3:
            break
    assert grown >= 1


def test_crafted_growth_at_both_ends_keeps_old_texels(sim):
    scene, _ = sim
    mesh, cracks, _ = baked(sim, last_step(scene))
    c = max(cracks, key=lambda c: len(c.s))
    assert len(c.s) >= 5
    short = CrackLine(id=c.id, s=c.s[1:-1], rest=c.rest[1:-1], sides=c.sides[:, 1:-1],
                         edges=c.edges[:, 1:-1], tips=(True, True))
    full, part = bake_crack(c, mesh, scene), bake_crack(short, mesh, scene)
    ts = scene.texture.texel_size
    for side in (0, 1):
        a, b = part.sides[side], full.sides[side]
        shift = int(round((a.s_range[0] - b.s_range[0]) / ts))
        assert shift > 0
        # Texels of quads away from the two grown ends (whose joints changed) are unchanged, bit for bit.
        q_lo = int(np.ceil((short.s[1] - a.s_range[0]) / ts))
        q_hi = int(np.floor((short.s[-2] - a.s_range[0]) / ts))
        assert np.array_equal(b.alpha[:, shift + q_lo:shift + q_hi], a.alpha[:, q_lo:q_hi])


def test_crack_of_length_l_has_about_l_over_texel_size_texels(sim):
    scene, _ = sim
    _, cracks, ts = baked(sim, last_step(scene))
    tex = scene.texture
    for c, cb in zip(sorted(cracks, key=lambda c: c.id), ts.cracks):
        length = c.s[-1] - c.s[0]
        for r in cb.sides:
            nv, nu = r.alpha.shape
            assert abs(nu - length / tex.texel_size) <= 2
            assert nv == round(tex.fringe_width / tex.texel_size)
            s0, s1 = r.s_range
            assert s1 - s0 == pytest.approx(nu * tex.texel_size)
            assert s0 / tex.texel_size == pytest.approx(round(s0 / tex.texel_size), abs=1e-6)
            assert np.all((r.uv[:, 0] >= 0) & (r.uv[:, 0] <= 1))


def test_step_without_cracks_writes_the_step_mesh_as_the_sheet(sim, tmp_path):
    """The render stage reads only the texture set: without cracks its sheet is the step mesh."""
    scene, out = sim
    ts = bake_step(scene, out, 0, log=lambda s: None)
    assert ts.cracks == () and ts.sheet.clipped == 0
    m = json.loads((out / "tex" / "step_0000" / "manifest.json").read_text())
    assert m["ribbons"] == [] and m["sheet"] == "sheet.ply" and m["step"] == 0
    assert sorted(p.name for p in (out / "tex" / "step_0000").iterdir()) == ["manifest.json", "sheet.ply"]
    sheet, faces = read_ply(out / "tex" / "step_0000" / "sheet.ply")
    step, step_faces = read_ply(out / "sim" / "step_0000.ply")
    assert np.array_equal(faces, step_faces)
    for k in ("x", "y", "z", "u", "v"):
        assert sheet[k].tobytes() == step[k].tobytes(), k


def test_bake_is_deterministic_bytes(sim, tmp_path):
    scene, out = sim
    k = last_step(scene)
    bake_step(scene, out, k, log=lambda s: None)
    folder = out / "tex" / f"step_{k:04d}"
    first = {p.name: p.read_bytes() for p in folder.iterdir()}
    bake_step(scene, out, k, log=lambda s: None)  # replaces the folder
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == first
    assert not [p for p in folder.parent.iterdir() if p.name.startswith(".")]


def test_cracks_file_that_disagrees_with_the_mesh_is_a_scene_error(sim):
    scene, out = sim
    k = last_step(scene)
    mesh, _ = read_step(scene, out, k)
    record = json.loads((out / "sim" / f"step_{k:04d}.cracks.json").read_text())
    n = len(mesh.rest)

    def broken(edit):
        r = json.loads(json.dumps(record))
        edit(r["cracks"][0])
        return r

    cases = {
        "outside the step mesh": lambda c: c["sides"][0].__setitem__(1, n + 5),
        "one per value of s": lambda c: c["sides"][1].pop(),
        "from its crack point": lambda c: c["rest"].__setitem__(1, [c["rest"][1][0] + 1e-3, c["rest"][1][1]]),
        "not an edge": lambda c: c["side_edges"][0].__setitem__(0, c["side_edges"][1][0]),
    }
    for expected, edit in cases.items():
        with pytest.raises(SceneError, match=expected):
            parse_crack_record(broken(edit), "x.json", scene, k, mesh)


# --- the command line -------------------------------------------------------------------------

def texture_cli(*args):
    return run_cli("pipeline", "texture", *args, timeout=60)


def test_cli_smoke_on_the_default_scene(sim):
    scene, out = sim
    k = last_step(scene)
    res = texture_cli(scene.path, "--step", k, "--out", out)
    assert res.returncode == 0, res.stderr
    folder = out / "tex" / f"step_{k:04d}"
    m = json.loads((folder / "manifest.json").read_text())
    assert m["step"] == k and m["scene_digest"] == scene.stage_digest("texture") and m["sheet"] == "sheet.ply"
    assert m["texel_size"] == scene.texture.texel_size and m["fringe_width"] == scene.texture.fringe_width
    keys = [(r["crack"], r["side"]) for r in m["ribbons"]]
    assert keys == sorted(keys) and len(keys) >= 2
    listed = {"manifest.json", "sheet.ply"} | {r["mesh"] for r in m["ribbons"]} | {r["alpha"] for r in m["ribbons"]}
    assert {p.name for p in folder.iterdir()} == listed
    for r in m["ribbons"]:
        fields, faces = read_ply(folder / r["mesh"])
        assert set(fields) == {"x", "y", "z", "u", "v"} and all(f.dtype == np.float32 for f in fields.values())
        p = np.c_[fields["x"], fields["y"]].astype(float)
        e1, e2 = p[faces[:, 1]] - p[faces[:, 0]], p[faces[:, 2]] - p[faces[:, 0]]
        a2 = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
        assert np.all(a2 > 0)  # CCW seen from +z in current space
        assert np.all(fields["v"][0::2] == 0) and np.all(fields["v"][1::2] == 1)
        ch, hdr = read_exr(folder / r["alpha"])
        assert list(ch) == ["Y"] and ch["Y"].dtype == np.float32
        assert ch["Y"].shape == (r["texels"][1], r["texels"][0])
        assert hdr["tearsheet_crack"] == str(r["crack"]) and hdr["tearsheet_side"] == str(r["side"])
        assert hdr["tearsheet_scene_digest"] == scene.stage_digest("texture")
        assert float(hdr["tearsheet_texel_size"]) == scene.texture.texel_size
    fields, faces = read_ply(folder / "sheet.ply")
    assert set(fields) == {"x", "y", "z", "u", "v"} and faces.max() < len(fields["x"])


def copy_sim(sim, tmp_path):
    scene, out = sim
    dst = tmp_path / "out"
    shutil.copytree(out / "sim", dst / "sim")
    return scene, dst


def assert_failed_cleanly(res, out, needle):
    assert res.returncode != 0
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], res.stderr
    assert "Traceback" not in res.stderr
    assert not (out / "tex").exists()


def test_cli_missing_step_file_fails_with_one_line_and_no_output(sim, tmp_path):
    scene, out = copy_sim(sim, tmp_path)
    k = last_step(scene)
    (out / "sim" / f"step_{k:04d}.ply").unlink()
    assert_failed_cleanly(texture_cli(scene.path, "--step", k, "--out", out), out, "no such step file")


def test_cli_cracks_file_that_disagrees_with_the_mesh_fails_cleanly(sim, tmp_path):
    scene, out = copy_sim(sim, tmp_path)
    k = last_step(scene)
    path = out / "sim" / f"step_{k:04d}.cracks.json"
    record = json.loads(path.read_text())
    record["cracks"][0]["sides"][0][0] = record["n_vertices"] + 3
    path.write_text(json.dumps(record))
    assert_failed_cleanly(texture_cli(scene.path, "--step", k, "--out", out), out, "outside the step mesh")
    record["cracks"][0]["sides"][0][0] = 0
    record["cracks"][0]["sides"][1].pop()
    path.write_text(json.dumps(record))
    assert_failed_cleanly(texture_cli(scene.path, "--step", k, "--out", out), out, "one per value of s")


def test_ribbons_and_trimmed_sheet_move_with_the_paper(sim):
    scene, _ = sim
    mesh, cracks, ts = baked(sim, last_step(scene))
    from pipeline.texture import ribbon as rb
    F, c = rb.affine_maps(mesh.rest, mesh.pos, mesh.tris)
    # A ribbon's joint midpoint is the crack point, carried by that side's triangles: the side's vertex.
    opened = 0.0
    for crack, cb in zip(sorted(cracks, key=lambda c: c.id), ts.cracks):
        for side, r in enumerate(cb.sides):
            k2 = 2 * len(crack.s)  # the joints in order; duplicates of split joints follow them
            mid = r.pos[:k2].reshape(-1, 2, 3).mean(axis=1)
            np.testing.assert_allclose(mid[[0, -1]], mesh.pos[crack.edges[side][[0, -1], [0, 1]]], atol=1e-6)
        k2 = 2 * len(crack.s)
        opened = max(opened, np.abs(cb.sides[0].pos[:k2]
                                    - cb.sides[1].pos[:k2].reshape(-1, 2, 3)[:, ::-1].reshape(-1, 3)).max())
    assert opened > 1e-4  # the step is open, so the sides really move apart
    # Every trimmed-sheet vertex sits where its source triangle's affine map puts its rest point.
    sh = ts.sheet
    cent = sh.rest[sh.faces].mean(axis=1)
    src, _, _ = locate(cent, mesh.rest, mesh.tris)
    assert np.all(src >= 0)
    for k in range(3):
        v = sh.faces[:, k]
        np.testing.assert_allclose(rb.apply_map(F[src], c[src], sh.rest[v]), sh.pos[v], atol=1e-6)


def test_ribbon_is_not_stretched_across_a_gap_where_another_crack_split_its_side(sim):
    """In the default scene cracks branch from crack 0 and the pieces separate: a side whose joint
    has two copies on two pieces must not get one averaged vertex in the middle of the gap."""
    scene, _ = sim
    step = last_step(scene)
    mesh, cracks, texset = baked(sim, step)
    broken = [c for c in cracks for side in (0, 1) if np.any(c.edges[side, :-1, 1] != c.edges[side, 1:, 0])]
    assert broken, "the default scene should have a side split by a junction"
    for crack in texset.cracks:
        for rib in crack.sides:
            cur = rib.pos[:, :2]
            ratio = tri_area(cur, rib.faces) / tri_area(rib.rest, rib.faces)
            assert ratio.min() > 0.5 and ratio.max() < 2.0, (rib.name, ratio.min(), ratio.max())
