"""The Makefile DAG: stages rerun exactly when what they read changed — their scene sections
(per-stage digests) or any Python file their command imports (derived, pipeline/stagedeps.py) —
its targets spell the build layout of pipeline.io.layout, and `make help` lists the entry points."""
from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys

import pytest

from pipeline.io.layout import Layout
from pipeline.stagedeps import STAGES, stage_files
from tests.conftest import MINIMAL_SCENE, ROOT, make

pytestmark = pytest.mark.skipif(shutil.which("make") is None, reason="needs make")

TINY_RENDER = "\n[render]\nwidth = 24\nheight = 16\nspp = 1\n"


def ran(proc: subprocess.CompletedProcess) -> set[str]:
    """Which stage commands a make run executed."""
    out = proc.stdout
    return {stage for stage, cmd in (("simulate", "-m pipeline simulate"), ("texture", "-m pipeline texture"),
                                     ("render", "-m render frame")) if cmd in out}


def test_help_lists_every_entry_point():
    out = make("help").stdout
    for target in ("setup", "test", "sim", "textures", "frames", "preview", "previews", "bench", "references",
                   "farm", "clean"):
        assert f"\n{target} " in "\n" + out or out.startswith(f"{target} "), target


def test_make_sim_is_idempotent_and_follows_the_simulation_sections(tmp_path):
    scene = tmp_path / "mini.toml"
    scene.write_text(MINIMAL_SCENE)
    out = tmp_path / "out"
    args = (f"SCENE={scene}", f"OUT={out}")
    first = make("sim", *args)
    assert "step 3/3" in first.stdout
    assert Layout(out).step_mesh(3).is_file()
    assert make("-q", "sim", *args, check=False).returncode == 0  # up to date
    assert ran(make("sim", *args)) == set()
    scene.write_text(MINIMAL_SCENE.replace("toughness = 2.0", "toughness = 2.5"))
    assert make("-q", "sim", *args, check=False).returncode == 1  # a [material] edit: sim reruns
    assert "step 3/3" in make("sim", *args).stdout


@pytest.mark.slow
def test_each_stage_reruns_only_for_the_sections_it_reads(tmp_path):
    scene = tmp_path / "mini.toml"
    text = MINIMAL_SCENE + TINY_RENDER
    scene.write_text(text)
    out = tmp_path / "out"
    layout = Layout(out)
    args = (f"SCENE={scene}", f"OUT={out}")
    assert ran(make("frames", *args)) == {"simulate", "texture", "render"}
    digests = {s: json.loads(layout.manifest(3).read_text())["scene_digest"] for s in ("texture",)}

    def edit(new_text: str) -> set[str]:
        scene.write_text(new_text)
        st = scene.stat()
        os.utime(scene, ns=(st.st_atime_ns, st.st_mtime_ns + 2_000_000_000))  # newer than every output
        return ran(make("frames", *args))

    frame = layout.frame(2).read_bytes()
    text = text.replace("spp = 1", "spp = 2")
    assert edit(text) == {"render"}  # camera/film only: re-render, no simulate, no bake
    assert layout.frame(2).read_bytes() != frame
    assert json.loads(layout.manifest(3).read_text())["scene_digest"] == digests["texture"]
    text += "\n[texture]\nfringe_width = 0.003\n"
    assert edit(text) == {"texture", "render"}  # re-bake and re-render, no simulate
    text += "\n[farm]\nretries = 2\n"
    assert edit(text) == set()  # [farm] changes no output
    assert edit(text.replace("seed = 7", "seed = 8")) == {"simulate", "texture", "render"}


@pytest.mark.parametrize("changed, reruns", [
    ("pipeline/sim/rows.py", {"sim"}), ("pipeline/sim/heap.py", {"sim"}), ("pipeline/sim/assembly.py", {"sim"}),
    ("pipeline/scene.py", {"sim"}), ("pipeline/texture/edge.py", set()), ("render/paper.py", set()),
])
def test_touching_a_file_a_stage_imports_reruns_it(tmp_path, changed, reruns):
    scene = tmp_path / "mini.toml"
    scene.write_text(MINIMAL_SCENE)
    args = (f"SCENE={scene}", f"OUT={tmp_path / 'out'}")
    make("sim", *args)
    # -W: as if `changed` had just been modified (nothing is touched)
    code = make("-q", "-W", changed, "sim", *args, check=False).returncode
    assert code == (1 if reruns else 0), changed


def _imported_by(tmp_path, module: str, argv: list[str]) -> set[str]:
    """The project source files that running `python -m module argv...` imported."""
    code = ("import atexit, runpy, sys\n"
            "def report():\n"
            "    files = sorted(m.__file__ for m in list(sys.modules.values()) if getattr(m, '__file__', None))\n"
            f"    open({str(tmp_path / 'imports.txt')!r}, 'w').write('\\n'.join(files))\n"
            "atexit.register(report)\n"
            f"sys.argv = [{module!r}] + {argv!r}\n"
            f"runpy.run_module({module!r}, run_name='__main__', alter_sys=True)\n")
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, text=True, capture_output=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    files = (tmp_path / "imports.txt").read_text().splitlines()
    root = str(ROOT) + os.sep
    return {f[len(root):] for f in files if f.startswith(root) and "/.venv/" not in f and not f.startswith(root + "tests")}


def test_derived_dependencies_cover_everything_each_stage_command_imports(tmp_path):
    scene = tmp_path / "mini.toml"
    scene.write_text(MINIMAL_SCENE + TINY_RENDER)
    out = str(tmp_path / "out")
    commands = {"simulate": ("pipeline", ["simulate", str(scene), "--out", out]),
                "texture": ("pipeline", ["texture", str(scene), "--step", "3", "--out", out]),
                "render": ("render", ["frame", str(scene), "--step", "3", "--out", out])}
    assert set(commands) == set(STAGES)
    for stage, (module, argv) in commands.items():
        imported = _imported_by(tmp_path, module, argv)
        derived = {str(p.relative_to(ROOT)) for p in stage_files(stage)}
        assert imported <= derived, f"{stage}: imports {sorted(imported - derived)} that the Makefile does not list"
        assert imported, stage
    # and the stages stay apart: the simulation never imports texture or render code, and so on
    assert not any(f.startswith(("pipeline/texture", "render")) for f in stage_files_rel("simulate"))
    assert not any(f.startswith(("pipeline/sim/", "render")) for f in stage_files_rel("texture"))
    assert not any(f.startswith(("pipeline/sim/", "pipeline/texture")) for f in stage_files_rel("render"))


def stage_files_rel(stage: str) -> list[str]:
    return [str(p.relative_to(ROOT)) for p in stage_files(stage)]


def test_makefile_targets_spell_the_layout_module():
    text = (ROOT / "Makefile").read_text()
    layout = Layout("$(OUT)")
    for path in (layout.sim_done, layout.manifest(0), layout.frame(0), layout.digest("render")):
        pattern = re.sub(r"(step|frame)_0000", r"\1_%", str(path)).replace("/render", "/%")
        assert pattern + ":" in text, pattern
