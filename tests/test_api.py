"""The Python API (pipeline/__init__.py): scenes from files or mappings with the file's checks,
derived scenes, per-stage digests, the one simulation loop, and the README's example."""
from __future__ import annotations

import json
import re
import subprocess
import sys

import numpy as np
import pytest

import pipeline
from pipeline.io.layout import Layout
from pipeline.io.ply import read_ply
from tests.conftest import DEFAULT_SCENE as DEFAULT, MINIMAL_SCENE, ROOT, cli_env, run_cli


def mini(tmp_path, text: str = MINIMAL_SCENE):
    path = tmp_path / "mini.toml"
    path.write_text(text)
    return path


# --- scenes ---------------------------------------------------------------------------------------

def test_a_mapping_parses_to_the_same_scene_as_its_file():
    from_file = pipeline.load_scene(DEFAULT)
    from_mapping = pipeline.parse_scene(from_file.document(), "default", str(DEFAULT))
    assert from_mapping == from_file
    assert from_mapping.digests == from_file.digests


@pytest.mark.parametrize("section, key, value, message", [
    ("material", "poisson_ratio", 0.7, "[material].poisson_ratio = 0.7, expected 0 ≤ ν < 0.5"),
    ("sheet", "resolution", 1, "[sheet].resolution = 1, expected 2 ≤ resolution ≤ 1000"),
    ("sheet", "colour", "red", "[sheet].colour: unknown key"),
    ("simulation", "steps", "ten", "[simulation].steps = \"ten\", expected an integer"),
])
def test_mapping_and_replace_errors_are_the_files_errors(tmp_path, section, key, value, message):
    doc = pipeline.load_scene(DEFAULT).document()
    doc[section][key] = value
    with pytest.raises(pipeline.SceneError) as from_mapping:
        pipeline.parse_scene(doc, "x", "scenes/x.toml")
    with pytest.raises(pipeline.SceneError) as from_replace:
        pipeline.load_scene(DEFAULT).replace({section: {key: value}})
    original, line = DEFAULT.read_text(), f"{key} = {json.dumps(value)}"
    if re.search(rf"^{key} = ", original, flags=re.M):  # the same edit made in a file
        text = re.sub(rf"^{key} = .*$", line, original, count=1, flags=re.M)
    else:
        text = original.replace(f"[{section}]\n", f"[{section}]\n{line}\n", 1)
    path = tmp_path / "x.toml"
    path.write_text(text)
    with pytest.raises(pipeline.SceneError) as from_file:
        pipeline.load_scene(path)
    assert message in str(from_mapping.value)
    assert str(from_mapping.value).replace("scenes/x.toml", str(path)) == str(from_file.value)
    assert str(from_replace.value) == str(from_mapping.value).replace("scenes/x.toml", str(DEFAULT))


def test_replace_merges_tables_replaces_arrays_and_removes_keys_with_none():
    base = pipeline.load_scene(DEFAULT)
    doc_before = base.document()
    finer = base.replace({"sheet": {"resolution": 48}}, name="r48")
    assert finer.sheet.resolution == 48 and finer.sheet.width == base.sheet.width  # merged, not replaced
    assert finer.name == "r48" and base.sheet.resolution == 24 and base.document() == doc_before
    one_force = base.replace({"loads": {"force": [{"at": [0.1, 0.21], "force": [1.0, 0.0]}]}})
    assert len(one_force.loads.force) == 1 and len(one_force.loads.fixed) == 2
    back_to_default = base.replace({"material": {"toughness": None}})
    assert back_to_default.material.toughness == 1.0  # the documented default
    assert "toughness" not in back_to_default.document()["material"]


def test_tuples_are_accepted_and_to_toml_round_trips(tmp_path):
    base = pipeline.load_scene(ROOT / "scenes" / "ramp_grip.toml")
    lit = base.replace({"render": {"background": (1.0, 0.5, 0.25)}, "sheet": {"resolution": 12}})
    assert lit.render.background == (1.0, 0.5, 0.25)
    path = lit.write(tmp_path / "lit.toml")
    again = pipeline.load_scene(path)
    assert again.digests == lit.digests and again.loads == lit.loads and again.render == lit.render


def test_a_derived_scene_equals_the_edited_file(tmp_path):
    edited = mini(tmp_path, MINIMAL_SCENE.replace("resolution = 8", "resolution = 10"))
    derived = pipeline.parse_scene_text(MINIMAL_SCENE, str(edited)).replace({"sheet": {"resolution": 10}})
    assert derived.digests == pipeline.load_scene(edited).digests


def test_stage_digests_cover_only_the_sections_each_stage_reads():
    base = pipeline.load_scene(DEFAULT)

    def changed(changes: dict) -> set[str]:
        other = base.replace(changes)
        return {stage for stage in ("simulate", "texture", "render")
                if other.stage_digest(stage) != base.stage_digest(stage)}

    assert changed({"render": {"spp": 16}}) == {"render"}
    assert changed({"texture": {"octaves": 3}}) == {"texture", "render"}
    assert changed({"farm": {"retries": 3}}) == set()
    for section, key, value in (("sheet", "resolution", 12), ("material", "toughness", 3.0),
                                ("simulation", "seed", 2)):
        assert changed({section: {key: value}}) == {"simulate", "texture", "render"}, section
    assert changed({"loads": {"fixed": [{"at": [0.0, 0.0]}, {"at": [0.297, 0.0]}]}}) == {"simulate", "texture",
                                                                                          "render"}
    assert base.digest == base.stage_digest("render")


# --- the simulation loop ------------------------------------------------------------------------

def test_simulate_yields_every_step_with_its_arrays_and_matches_the_cli_files(tmp_path):
    path = mini(tmp_path, MINIMAL_SCENE.replace("toughness = 2.0", "toughness = 0.5"))
    scene = pipeline.load_scene(path)
    cli_out, api_out = tmp_path / "cli", tmp_path / "api"
    run_cli("pipeline", "simulate", str(path), "--out", str(cli_out), check=True)
    steps = list(pipeline.simulate(scene))
    assert [s.index for s in steps] == list(range(scene.simulation.steps + 1))
    assert any(s.cracks for s in steps), "the scene should tear"
    for s in steps:
        n = len(s.rest)
        assert s.positions.shape == (n, 3) and s.positions.dtype == np.float64 and not s.positions[:, 2].any()
        assert s.rest.shape == (n, 2) and s.rest.dtype == np.float64
        assert s.triangles.shape[1] == 3 and np.issubdtype(s.triangles.dtype, np.integer)
        assert s.triangles.max() < n
        pipeline.write_step(scene, s, api_out)
        layout_cli, layout_api = Layout(cli_out), Layout(api_out)
        assert layout_api.step_mesh(s.index).read_bytes() == layout_cli.step_mesh(s.index).read_bytes()
        assert layout_api.step_cracks(s.index).read_bytes() == layout_cli.step_cracks(s.index).read_bytes()
        assert json.loads(layout_cli.step_cracks(s.index).read_text())["cracks"] == json.loads(json.dumps(s.cracks))
        fields, faces = read_ply(layout_cli.step_mesh(s.index))
        assert np.array_equal(faces, s.triangles)
        assert np.array_equal(fields["x"], s.positions[:, 0].astype(np.float32))
    assert set(steps[1].seconds) >= {"solve", "tensor", "remesh"}


def test_a_stage_refuses_inputs_made_from_other_sections_it_reads(tmp_path):
    path = mini(tmp_path)
    out = tmp_path / "out"
    run_cli("pipeline", "simulate", str(path), "--out", str(out), check=True)
    # another [render] or [texture] leaves the simulation valid for the texture stage
    path.write_text(MINIMAL_SCENE + "\n[render]\nspp = 4\n[texture]\noctaves = 3\n")
    run_cli("pipeline", "texture", str(path), "--step", "1", "--out", str(out), check=True)
    # another [simulation] does not
    path.write_text(MINIMAL_SCENE.replace("seed = 7", "seed = 9") + "\n[render]\nspp = 4\n[texture]\noctaves = 3\n")
    proc = run_cli("pipeline", "texture", str(path), "--step", "1", "--out", str(out))
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1
    assert "simulated from another version" in proc.stderr and "scene_digest differs" in proc.stderr


def test_import_pipeline_and_render_start_nothing_heavy():
    code = ("import sys, pipeline, render; heavy = [m for m in ('numpy', 'scipy', 'mitsuba', 'drjit') "
            "if m in sys.modules]; print(heavy)")
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    assert proc.stdout.strip() == "[]"
    assert {"load_scene", "parse_scene", "simulate", "write_step", "bake_step", "run_simulation"} <= set(dir(pipeline))


@pytest.mark.slow
def test_readme_python_example_runs_as_written(tmp_path):
    """The README's Python example, verbatim, in a folder holding a copy of scenes/default.toml."""
    readme = (ROOT / "README.md").read_text()
    match = re.search(r"## Python API.*?```python\n(.*?)```", readme, flags=re.S)
    assert match, "README has a '## Python API' section with a python example"
    (tmp_path / "scenes").mkdir()
    (tmp_path / "scenes" / "default.toml").write_text(DEFAULT.read_text())
    proc = subprocess.run([sys.executable, "-c", match.group(1)], cwd=tmp_path, capture_output=True, text=True,
                          timeout=600, env=cli_env())
    assert proc.returncode == 0, proc.stderr[-3000:]
    layout = Layout(tmp_path / "build" / "r48")
    assert layout.sim_done.is_file() and layout.manifest(40).is_file() and layout.frame(40).is_file()
