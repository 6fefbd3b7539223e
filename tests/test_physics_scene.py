"""Scene keys of the physics beyond the paper: defaults, and one-line errors naming file and key."""
from __future__ import annotations

import pytest

from pipeline.scene import SceneError, load_scene, parse_scene_text
from tests.conftest import DEFAULT_SCENE, scene_with

DEFAULT_TEXT = DEFAULT_SCENE.read_text()


def test_new_keys_default_to_the_papers_method():
    s = load_scene(DEFAULT_SCENE)
    m = s.material
    assert (m.fibre_angle, m.stiffness_ratio, m.toughness_ratio, m.formation_amplitude) == (0.0, 1.0, 1.0, 0.0)
    assert m.criterion == "paper" and s.simulation.max_breaks_per_step == 1
    assert s.loads.grip == () and all(f.keys is None and f.radius == 0.0 for f in s.loads.force)


@pytest.mark.parametrize("edit, key, expected", [
    (('model = "cst"', 'model = "cst"\nstiffness_ratio = 0.0'), "[material].stiffness_ratio", "0.05 ≤ stiffness_ratio ≤ 20"),
    (('model = "cst"', 'model = "cst"\ntoughness_ratio = -1.0'), "[material].toughness_ratio", "0.05 ≤ toughness_ratio"),
    (('model = "cst"', 'model = "cst"\nformation_amplitude = 3.0'), "[material].formation_amplitude", "≤ 2"),
    (('model = "cst"', 'model = "cst"\nformation_length = 0.0'), "[material].formation_length", "> 0"),
    (('model = "cst"', 'model = "cst"\ncriterion = "energy"'), "[material].criterion", '"paper", "length_scaled"'),
    (('model = "cst"', 'model = "cst"\nfibre_angle = "md"'), "[material].fibre_angle", "a number"),
    (('model = "cst"', 'model = "cst"\nreference_length = -1.0'), "[material].reference_length", "> 0"),
    (("seed = 1", "seed = 1\nmax_breaks_per_step = 0"), "[simulation].max_breaks_per_step", "1 ≤ max_breaks_per_step"),
    (("force = [20.0, 0.0]", "force = [20.0, 0.0]\nkeys = [[0, 0.0], [0, 1.0]]"), "[[loads.force]][2].keys", "[t, scale] pairs"),
    (("force = [20.0, 0.0]", "force = [20.0, 0.0]\nkeys = [1.0, 2.0]"), "[[loads.force]][2].keys", "[t, scale] pairs"),
    (("force = [20.0, 0.0]", "force = [20.0, 0.0]\nradius = -0.01"), "[[loads.force]][2].radius", "≥ 0"),
    (("force = [20.0, 0.0]", "force = [20.0, 0.0]\nramp = 1"), "[[loads.force]][2].ramp", "unknown key"),
    (("[simulation]", "[[loads.grip]]\nat = [0.1, 0.1]\n\n[simulation]"), "[[loads.grip]][1].displacement", "missing"),
    (("[simulation]", "[[loads.grip]]\nat = [0.1, 0.1]\ndisplacement = [1.0]\n\n[simulation]"),
     "[[loads.grip]][1].displacement", "a list of 2 or 3 numbers"),
    (("[simulation]", "[[loads.grip]]\nat = [0.1, 0.1]\ndisplacement = [0.0, 0.0]\nkeys = 3\n\n[simulation]"),
     "[[loads.grip]][1].keys", "[t, scale] pairs"),
    (("[simulation]", "[[loads.grip]]\nat = [0.1, 0.9]\ndisplacement = [0.0, 0.0]\n\n[simulation]"),
     "[[loads.grip]][1].at", "a point on the sheet"),
])
def test_bad_physics_value_names_file_key_and_expectation(edit, key, expected):
    text = DEFAULT_TEXT.replace(*edit, 1)  # bad TOML on purpose: the parser's own messages
    assert text != DEFAULT_TEXT
    with pytest.raises(SceneError) as exc:
        parse_scene_text(text, "scenes/x.toml")
    msg = str(exc.value)
    assert msg.startswith("scenes/x.toml: ") and key in msg and expected in msg and "\n" not in msg


def test_grips_count_as_anchors():
    # the second fixed point becomes a grip that holds its node still
    gripped = scene_with(loads={"fixed": [{"at": [0.099, 0.0]}],
                                "grip": [{"at": [0.198, 0.0], "displacement": [0.0, -1e-4]}]}, name="g")
    assert len(gripped.loads.grip) == 1 and len(gripped.loads.fixed) == 1
    with pytest.raises(SceneError, match=r"1 fixed point\(s\)|0 fixed point\(s\) and 1 grip"):
        gripped.replace({"loads": {"fixed": None}})
