"""The simulation stage end to end: outputs, determinism, validity after every fracture, pieces."""
from __future__ import annotations

import json

import numpy as np
import pytest

from pipeline.sim import simulate as sim
from pipeline.sim.cracks import sides
from pipeline.sim.mesh import components, mesh_problems, signed_areas
from pipeline.io.ply import read_ply
from pipeline.scene import load_scene
from pipeline.sim.stage import run, simulate
from tests.conftest import DEFAULT_SCENE, ROOT, cli_env, run_cli, scene_with


@pytest.fixture(scope="module")
def default_run(tmp_path_factory):
    """The default scene simulated twice into two folders through the CLI."""
    outs = [tmp_path_factory.mktemp(f"run{i}") for i in range(2)]
    procs = [run_cli("pipeline", "simulate", str(DEFAULT_SCENE), "--out", str(o), check=True) for o in outs]
    return outs, procs


def test_default_scene_writes_every_step_and_logs_each(default_run):
    (out, _), (proc, _) = default_run
    steps = load_scene(DEFAULT_SCENE).simulation.steps
    for k in range(steps + 1):
        assert (out / "sim" / f"step_{k:04d}.ply").is_file()
        assert (out / "sim" / f"step_{k:04d}.cracks.json").is_file()
    assert not (out / "sim" / f"step_{steps + 1:04d}.ply").exists()
    assert (out / "sim" / ".done").is_file()
    for k in range(1, steps + 1):
        assert f"step {k}/{steps}:" in proc.stdout
    assert not list((out / "sim").glob("*.tmp"))


def test_two_runs_give_byte_identical_files(default_run):
    (a, b), _ = default_run
    files = sorted(p.name for p in (a / "sim").iterdir())
    assert files == sorted(p.name for p in (b / "sim").iterdir())
    for name in files:
        assert (a / "sim" / name).read_bytes() == (b / "sim" / name).read_bytes(), name


def test_default_scene_tears_visibly(default_run):
    (out, _), _ = default_run
    steps = load_scene(DEFAULT_SCENE).simulation.steps
    fields, faces = read_ply(out / "sim" / f"step_{steps:04d}.ply")
    record = json.loads((out / "sim" / f"step_{steps:04d}.cracks.json").read_text())
    total = sum(c["s"][-1] - c["s"][0] for c in record["cracks"])
    assert total > 0.1  # metres of crack: across most of the 0.21 m sheet
    n_pieces, _ = components(len(fields["x"]), faces)
    assert n_pieces >= 2
    pos = np.column_stack([fields["x"], fields["y"]])
    for c in record["cracks"]:  # the crack opened: the two sides have moved apart somewhere
        gap = np.linalg.norm(pos[c["sides"][0]] - pos[c["sides"][1]], axis=1)
        if c["s"][-1] - c["s"][0] > 0.05:
            assert gap.max() > 1e-3


def test_step_ply_has_the_contracted_fields(default_run):
    (out, _), _ = default_run
    fields, faces = read_ply(out / "sim" / "step_0005.ply")
    assert list(fields) == ["x", "y", "z", "u", "v", "zeta_max", "sigma_max"]
    assert all(a.dtype == np.float32 for a in fields.values())
    assert faces.shape[1] == 3
    assert (fields["z"] == 0).all()
    assert fields["u"].min() >= 0 and fields["u"].max() <= 1 and fields["v"].min() >= 0 and fields["v"].max() <= 1
    assert fields["zeta_max"].max() > load_scene(DEFAULT_SCENE).material.toughness  # a node broke at step 5
    zero, _ = read_ply(out / "sim" / "step_0000.ply")
    assert (zero["zeta_max"] == 0).all() and (zero["sigma_max"] == 0).all()


def test_crack_records_are_consistent_and_stable_across_steps(default_run):
    (out, _), _ = default_run
    scene = load_scene(DEFAULT_SCENE)
    previous = {}
    for k in range(scene.simulation.steps + 1):
        record = json.loads((out / "sim" / f"step_{k:04d}.cracks.json").read_text())
        fields, faces = read_ply(out / "sim" / f"step_{k:04d}.ply")
        rest = np.column_stack([fields["u"] * scene.sheet.width, fields["v"] * scene.sheet.height])
        assert record["n_vertices"] == len(rest)
        for c in record["cracks"]:
            n = len(c["s"])
            assert np.all(np.diff(c["s"]) > 0)
            assert len(c["rest"]) == n and all(len(side) == n for side in c["sides"])
            assert all(len(e) == n - 1 for e in c["side_edges"])
            for side in c["sides"]:
                np.testing.assert_allclose(rest[side], c["rest"], atol=1e-6)
            arc = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(c["rest"], axis=0), axis=1))])
            np.testing.assert_allclose(arc, np.array(c["s"]) - c["s"][0], atol=1e-12)
            old = previous.get(c["id"])
            if old is not None:  # a growing crack keeps its id, birth step and the s of its old part
                assert c["birth_step"] == old["birth_step"]
                i = c["s"].index(old["s"][0])
                assert c["s"][i:i + len(old["s"])] == old["s"]
                assert c["rest"][i:i + len(old["s"])] == old["rest"]
            previous[c["id"]] = c


@pytest.mark.parametrize("mesh_kind, model, seed", [("grid", "cst", 1), ("jittered", "cst", 2),
                                                     ("jittered", "truss", 3), ("jittered", "cst", 5)])
def test_mesh_is_valid_after_every_fracture(mesh_kind, model, seed):
    scene = scene_with(sheet={"mesh": mesh_kind}, material={"model": model}, simulation={"seed": seed, "steps": 30},
                       name="variant")
    steps = simulate(scene)
    mesh0 = next(steps).state.mesh
    area0 = signed_areas(mesh0.rest, mesh0.tris).sum()
    breaks = 0
    for s in steps:
        k, state, report = s.index, s.state, s.report
        breaks += report.broken is not None
        assert mesh_problems(state.mesh) == [], f"step {k}"
        assert abs(signed_areas(state.mesh.rest, state.mesh.tris).sum() - area0) <= 1e-12 * area0
        assert np.isfinite(report.zeta_max).all() and np.isfinite(report.sigma_max).all()
        for c in state.cracks:
            sides(c, state.mesh)  # every crack edge is still in the mesh, on both sides
        if state.held is not None:  # carried over from the last step: must equal a fresh computation
            fresh, count = sim.held_nodes(state.mesh, state.anchored)
            assert np.array_equal(state.held, fresh) and state.held_pieces == count
    assert breaks > 0


def test_loose_piece_is_held_without_nan_and_reported(tmp_path):
    scene = scene_with("minimal", simulation={"steps": 25})
    lines = []
    held_seen = False
    for s in simulate(scene):
        if s.index == 0:
            continue
        state, report = s.state, s.report
        assert np.isfinite(state.mesh.pos).all()
        held_seen |= report.held_pieces > 0
        fresh, count = sim.held_nodes(state.mesh, state.anchored)
        assert np.array_equal(state.with_held().held, fresh) and state.with_held().held_pieces == count
    n_pieces, _ = components(state.mesh.n_nodes, state.mesh.tris)
    assert n_pieces >= 2 and held_seen
    run(scene, tmp_path, log=lines.append)
    assert any("holding" in line and "loose piece" in line for line in lines)


def test_step_ply_reads_in_trimesh(default_run):
    import trimesh

    (out, _), _ = default_run
    fields, faces = read_ply(out / "sim" / "step_0020.ply")
    mesh = trimesh.load(out / "sim" / "step_0020.ply", process=False)
    assert len(mesh.vertices) == len(fields["x"])
    np.testing.assert_array_equal(mesh.faces, faces)
    np.testing.assert_allclose(mesh.vertices[:, 0], fields["x"])


def test_outputs_have_ordinary_file_permissions(default_run):
    from pipeline.io.atomic import FILE_MODE

    (out, _), _ = default_run
    for p in (out / "sim").iterdir():
        assert p.stat().st_mode & 0o777 == FILE_MODE, p


def test_keeping_freed_blocks_changes_no_result(tmp_path, scene_file):
    """The allocator tuning of `python -m pipeline simulate` (pipeline.sim.heap) gives the same bytes."""
    import subprocess
    import sys

    scene = scene_file()
    code = ("import sys; from pipeline.sim.heap import keep_freed_blocks; from pipeline.scene import load_scene; "
            "from pipeline.sim.stage import run; tune = sys.argv[1] == '1'; "
            "assert keep_freed_blocks() if tune else True; run(load_scene(sys.argv[2]), sys.argv[3], log=lambda s: None)")
    outs = []
    for tune in ("0", "1"):
        out = tmp_path / f"out{tune}"
        subprocess.run([sys.executable, "-c", code, tune, str(scene), str(out)], cwd=ROOT, env=cli_env(),
                       check=True)
        outs.append(sorted((p.name, p.read_bytes()) for p in (out / "sim").glob("step_*")))
    assert outs[0] == outs[1] and len(outs[0]) > 2
