"""Scene parsing: defaults, validation errors that name the file and key, and the CLI's one line."""
from __future__ import annotations

import re

import pytest

from pipeline.scene import SECTIONS, SceneError, key_table_markdown, load_scene, parse_scene_text
from tests.conftest import DEFAULT_SCENE, MINIMAL_SCENE, ROOT, scene_with


def test_default_scene_loads_with_defaults_filled_in():
    s = load_scene(DEFAULT_SCENE)
    assert s.name == "default"
    assert s.texture.octaves == 5
    assert s.texture.texel_size == pytest.approx(25e-6)
    assert len(s.loads.fixed) == 2 and len(s.loads.force) == 2
    assert len(s.digest) == 64


@pytest.mark.parametrize("edit, key, expected", [
    (("[material]", "[material]\npoisson_ratio = 0.7"), "[material].poisson_ratio", "0 ≤ ν < 0.5"),
    (("[material]", "[material]\nyoungs_modulus = -1.0"), "[material].youngs_modulus", "E > 0"),
    (("[material]", "[material]\nyoungs_modulus = \"stiff\""), "[material].youngs_modulus", "a number"),
    (("[material]", "[material]\nmodel = \"beam\""), "[material].model", '"cst", "truss"'),
    (("[sheet]", "[sheet]\ncolour = 1"), "[sheet].colour", "unknown key"),
    (("[sheet]", "[sheet]\nmesh = 3"), "[sheet].mesh", "a string"),
    (("[simulation]", "[simulation]\nsteps_typo = 3"), "[simulation].steps_typo", "unknown key"),
    (("steps = 3", "steps = 2.5"), "[simulation].steps", "an integer"),
    (("at = [0.05, 0.0]", "at = [0.5, 0.0]"), "[[loads.fixed]][1].at", "a point on the sheet"),
    (("force = [10.0, 0.0]", "force = [10.0]"), "[[loads.force]][2].force", "a list of 2 or 3 numbers"),
    (("[material]", "[render]\ncamera_target = [0.1, 0.1]\n\n[material]"), "[render].camera_target",
     "a list of 3 numbers (m)"),
    (("[material]", "[farm]\npartition = \"a,b\"\n\n[material]"), "[farm].partition", "one partition name"),
    (("[material]", "[texture]\ntexel_size = 0.0015\n\n[material]"), "[texture].texel_size = 0.0015, "
     "[texture].fringe_width = 0.002", "expected texel_size ≤ fringe_width / 2"),
])
def test_bad_value_names_file_key_and_expectation(edit, key, expected):
    text = MINIMAL_SCENE.replace(*edit, 1)  # bad TOML on purpose: the parser's own messages
    assert text != MINIMAL_SCENE
    with pytest.raises(SceneError) as exc:
        parse_scene_text(text, "scenes/x.toml")
    msg = str(exc.value)
    assert msg.startswith("scenes/x.toml: ")
    assert key in msg and expected in msg
    assert "\n" not in msg


def test_the_grip_path_and_loads_table_errors_name_every_accepted_form():
    """The messages list what is accepted: all three forms of a grip path point, all load kinds."""
    import tomllib

    from pipeline.scene import parse_scene

    text = MINIMAL_SCENE + "\n[[loads.grip]]\nat = [0.1, 0.1]\npath = [[0, 0.0]]\n"
    with pytest.raises(SceneError) as exc:
        parse_scene_text(text, "s.toml")
    assert "[[loads.grip]][1].path = [[0, 0.0]]" in str(exc.value)
    assert "[t, dx, dy], [t, dx, dy, dz] or [t, dx, dy, dz, rx, ry, rz]" in str(exc.value)
    mapping = {**tomllib.loads(MINIMAL_SCENE), "loads": 3}
    with pytest.raises(SceneError, match=re.escape("[loads] must be a table of [[loads.fixed]], "
                                                   "[[loads.force]], [[loads.grip]] entries")):
        parse_scene(mapping, "x")


def test_unknown_section_is_an_error():
    with pytest.raises(SceneError, match=r"\[lighting\]: unknown section"):
        parse_scene_text(MINIMAL_SCENE + "\n[lighting]\nx = 1\n", "s.toml")


def test_too_few_fixed_points_is_an_error():
    text = MINIMAL_SCENE.replace("[[loads.fixed]]\nat = [0.15, 0.0]\n", "", 1)
    assert text != MINIMAL_SCENE
    with pytest.raises(SceneError, match=r"\[\[loads.fixed\]\]: 1 fixed point\(s\), expected at least 2"):
        parse_scene_text(text, "s.toml")


def test_reflectance_plus_transmittance_above_one_is_an_error():
    text = MINIMAL_SCENE + "\n[render]\nreflectance = [0.9, 0.9, 0.9]\ntransmittance = [0.2, 0.05, 0.05]\n"
    with pytest.raises(SceneError, match=r"\[render\]\.reflectance = \[0.9, 0.9, 0.9\], \[render\]\.transmittance = "
                       r"\[0.2, 0.05, 0.05\], expected reflectance \+ transmittance ≤ 1"):
        parse_scene_text(text, "s.toml")


def test_key_table_lists_every_declared_key():
    table = key_table_markdown()
    for section, keys in SECTIONS.items():
        for k in keys:
            assert f"`[{section}] {k.name}`" in table


def test_readme_key_table_matches_the_declarations():
    readme = (ROOT / "README.md").read_text()
    assert key_table_markdown() in readme, "README key table is stale: paste `python -m pipeline keys`"


@pytest.mark.parametrize("edit, key", [
    (("at = [0.125, 0.1]", "at = [0.15, 0.0]"), "[[loads.force]][2].at"),  # force on a fixed node
    (("at = [0.15, 0.0]", "at = [0.051, 0.001]"), "[[loads.fixed]]"),  # both fixed snap to one node
    (("poisson_ratio", "poisson_ratio"), None),
])
def test_simulate_cli_bad_input_is_one_line_and_writes_nothing(cli, scene_file, tmp_path, edit, key):
    # bad scene files on purpose: what the CLI says about them
    text = MINIMAL_SCENE.replace(*edit, 1) if key else MINIMAL_SCENE.replace("[material]", "[material]\npoisson_ratio = 0.5")
    assert text != MINIMAL_SCENE
    path = scene_file(text)
    out = tmp_path / "out"
    proc = cli("pipeline", "simulate", str(path), "--out", str(out))
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and str(path) in lines[0]
    assert (key or "[material].poisson_ratio") in lines[0]
    assert "Traceback" not in proc.stderr
    assert not out.exists()


def test_missing_scene_file_is_one_line(cli, tmp_path):
    proc = cli("pipeline", "simulate", str(tmp_path / "nope.toml"))
    assert proc.returncode == 2
    assert re.fullmatch(r"error: .*nope\.toml: no such scene file\n", proc.stderr)


def test_digest_ignores_layout_comments_and_farm_settings_but_not_content():
    scene = parse_scene_text(MINIMAL_SCENE, "a.toml")
    base = scene.digest
    relaid = "# a comment\n" + MINIMAL_SCENE.replace("width = 0.2", "width   =   0.2")  # layout: text on purpose
    assert relaid != "# a comment\n" + MINIMAL_SCENE
    assert parse_scene_text(relaid, "b.toml").digest == base
    assert scene.replace({"farm": {"cpus_per_task": 4, "partition": "gpu"}}, name="c").digest == base
    assert scene.replace({"simulation": {"seed": 8}}, name="d").digest != base


def test_farm_section_is_validated():
    with pytest.raises(SceneError, match=r"\[farm\].cpus_per_task = 0, expected 1 ≤ cpus_per_task"):
        parse_scene_text(MINIMAL_SCENE + "\n[farm]\ncpus_per_task = 0\n", "s.toml")
    scene = scene_with("minimal", farm={"retries": 2})
    assert scene.farm.retries == 2 and scene.farm.cpus_per_task == 1
