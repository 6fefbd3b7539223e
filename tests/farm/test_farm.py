"""The render farm without a cluster: settings, the task wrapper (skip valid outputs, retry once,
report with the log, a SIGKILLed render rerun to the same bytes), ENGINE=local and ENGINE=openjd
(`openjd check`, `openjd run` of the whole job and of one task) against the local frames."""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import pytest

from farm import jobs, openjd, settings, slurm
from farm.settings import FarmError, FarmSettings
from pipeline.io.exr import read_exr
from pipeline.scene import load_scene
from tests.conftest import ROOT, scene_with, write_scene
from tests.farm.helpers import FAKE_JOB, FRAMES, SCENE, explain, farm_env, frame_bytes, frame_path, run_farm

needs_openjd = pytest.mark.skipif(
    not (Path(sys.executable).with_name("openjd").is_file() or shutil.which("openjd")),
    reason="needs the Open Job Description CLI: pip install 'openjd-cli>=0.8' (make setup installs it)")
needs_make = pytest.mark.skipif(shutil.which("make") is None, reason="needs make")


# --- settings -----------------------------------------------------------------------------------

def test_settings_default_without_a_farm_section():
    assert settings.from_scene(load_scene(SCENE)) == FarmSettings()


def test_settings_read_the_scene_farm_section_and_cli_flags_win():
    scene = SimpleNamespace(farm=SimpleNamespace(partition="render", time_limit=30, cpus_per_task=4,
                                                 mem=2048, retries=2))
    assert settings.from_scene(scene) == FarmSettings("render", 30, 4, 2048, 2)
    assert settings.resolve(scene, cpus_per_task=8, mem="4G", partition=None) == FarmSettings("render", 30, 8, 4096, 2)


@pytest.mark.parametrize("bad", [{"cpus_per_task": 0}, {"retries": -1}, {"time_limit": -5},
                                 {"mem": "lots"}, {"partition": "a b"}, {"retries": 50},
                                 {"cpus_per_task": 9999}])
def test_settings_out_of_range_are_errors_naming_the_key(bad):
    """The flags take the ranges the scene's [farm] keys take (retries ≤ 10, cpus_per_task ≤ 4096)."""
    with pytest.raises(FarmError, match=next(iter(bad))):
        settings.resolve(SimpleNamespace(), **bad)


def test_parse_mem_understands_slurm_sizes():
    assert [settings.parse_mem(v) for v in ("512", "512M", "4G", "1T", 300)] == [512, 512, 4096, 1048576, 300]


def test_cli_rejects_bad_settings_in_one_line():
    proc = run_farm("run", SCENE, "--engine", "local", "--cpus-per-task", "0")
    assert proc.returncode == 2 and proc.stderr.strip().count("\n") == 0, explain(proc)
    assert "cpus_per_task" in proc.stderr


# --- SLURM batch scripts (no cluster needed) ------------------------------------------------------

def test_slurm_batch_script_carries_the_resources_and_one_task_per_step(tmp_path):
    s = FarmSettings(partition="gpu", time_limit=20, cpus_per_task=3, mem=1500, retries=1)
    text = slurm.batch_script(s, "render", SCENE, tmp_path, "tearsheet-render-x", steps=7)
    for line in ("#SBATCH --array=0-7", "#SBATCH --partition=gpu", "#SBATCH --time=20",
                 "#SBATCH --cpus-per-task=3", "#SBATCH --mem=1500M", "#SBATCH --kill-on-invalid-dep=yes"):
        assert line in text.splitlines()
    assert '--threads 3 --retries 1 --step "$SLURM_ARRAY_TASK_ID"' in text
    plain = slurm.batch_script(FarmSettings(), "simulate", SCENE, tmp_path, "s", steps=None)
    assert "--array" not in plain and "--partition" not in plain and "--step" not in plain


# --- the task wrapper ---------------------------------------------------------------------------

def _copy_inputs(src: Path, dst: Path) -> None:
    """A build folder holding `src`'s simulation and textures but no frames."""
    for part in ("sim", "tex"):
        shutil.copytree(src / part, dst / part)


def test_task_skips_a_valid_frame_and_rerenders_an_invalid_one(local_out, tmp_path):
    _copy_inputs(local_out, tmp_path)
    target = frame_path(tmp_path, 1)
    target.parent.mkdir(parents=True)
    shutil.copyfile(frame_path(local_out, 1), target)
    before = target.stat().st_mtime_ns
    proc = run_farm("task", "render", SCENE, "--step", 1, "--out", tmp_path)
    assert proc.returncode == 0 and "skipped" in proc.stdout, explain(proc)
    assert target.stat().st_mtime_ns == before
    for junk in (b"not an exr", frame_path(local_out, 0).read_bytes()[:100]):
        target.write_bytes(junk)
        proc = run_farm("task", "render", SCENE, "--step", 1, "--out", tmp_path)
        assert proc.returncode == 0 and "skipped" not in proc.stdout, explain(proc)
        assert target.read_bytes() == frame_path(local_out, 1).read_bytes()


def test_frame_from_another_scene_version_is_not_valid(local_out, tmp_path):
    scene = load_scene(SCENE)
    assert jobs.frame_is_valid(frame_path(local_out, 0), scene.digest)
    assert not jobs.frame_is_valid(frame_path(local_out, 0), "0" * 64)
    assert not jobs.frame_is_valid(tmp_path / "missing.exr", scene.digest)


def test_a_failing_task_is_retried_once_then_reported_with_its_log(local_out, tmp_path):
    _copy_inputs(local_out, tmp_path)
    env = farm_env(TEARSHEET_FARM_JOB=FAKE_JOB, FARM_FAKE_FAIL="render:0", FARM_FAKE_FAIL_ONCE="render:2")
    for step in FRAMES:
        run_farm("task", "render", SCENE, "--step", step, "--out", tmp_path, env=env)
    frames = frame_bytes(tmp_path)
    assert sorted(frames) == [1, 2]
    assert frames[2] == frame_path(local_out, 2).read_bytes()  # succeeded on its retry
    logs = jobs.logs_dir(tmp_path)
    assert (logs / "render_0002.log").read_text().count("attempt 2/2") == 1
    log0 = (logs / "render_0000.log").read_text()
    assert "attempt 1/2" in log0 and "attempt 2/2" in log0 and "fails (FARM_FAKE_FAIL)" in log0
    proc = run_farm("report", SCENE, "--out", tmp_path)
    assert proc.returncode == 1, explain(proc)
    assert f"missing: frame 0: render not done; log {logs / 'render_0000.log'}" in proc.stderr
    assert "frame 1" not in proc.stderr and "frame 2" not in proc.stderr


def _heavier_scene(tmp_path: Path) -> Path:
    """farm_tiny rendered at 640x480, 64 spp: a render that takes seconds, so it can be killed."""
    heavy = scene_with(load_scene(SCENE), render={"width": 640, "height": 480, "spp": 64}, name="farm_heavy")
    return write_scene(heavy, tmp_path / "farm_heavy.toml")


@pytest.mark.slow
def test_a_render_killed_mid_frame_leaves_nothing_and_its_rerun_gives_the_same_bytes(tmp_path):
    scene = _heavier_scene(tmp_path)
    reference, killed = tmp_path / "reference", tmp_path / "killed"
    for out in (reference, killed):
        for stage, step in (("simulate", None), ("texture", 1)):
            proc = run_farm("task", stage, scene, *(["--step", step] if step is not None else []), "--out", out)
            assert proc.returncode == 0, explain(proc)
    proc = run_farm("task", "render", scene, "--step", 1, "--out", reference)
    assert proc.returncode == 0, explain(proc)

    argv = [sys.executable, "-m", "farm", "task", "render", str(scene), "--step", "1", "--out", str(killed)]
    task = subprocess.Popen(argv, cwd=ROOT, env=farm_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, start_new_session=True)
    try:
        for line in task.stdout:
            if "rendering" in line:
                break
        time.sleep(0.3)
        assert task.poll() is None, "the render finished before it could be killed"
        os.killpg(task.pid, signal.SIGKILL)  # the task and its render child, as a scheduler does
    finally:
        task.wait(timeout=30)
        task.stdout.close()
    frames = killed / "frames"
    assert not frame_path(killed, 1).exists()
    assert not frames.exists() or not list(frames.iterdir())

    stale = frames / ".frame_0001.exr.killed.tmp"  # what a kill during the write would leave
    stale.parent.mkdir(exist_ok=True)
    stale.write_bytes(b"half a frame")
    proc = run_farm("task", "render", scene, "--step", 1, "--out", killed)
    assert proc.returncode == 0, explain(proc)
    assert sorted(p.name for p in frames.iterdir()) == ["frame_0001.exr"]
    assert frame_path(killed, 1).read_bytes() == frame_path(reference, 1).read_bytes()


# --- ENGINE=local ---------------------------------------------------------------------------------

@needs_make
def test_local_engine_renders_every_frame_valid(local_out):
    digest = load_scene(SCENE).digest
    assert all(jobs.frame_is_valid(frame_path(local_out, k), digest) for k in FRAMES)
    _, header = read_exr(frame_path(local_out, 2))
    assert header["scene_digest"] == digest and header["step"] == "2"


# --- ENGINE=openjd --------------------------------------------------------------------------------

@needs_openjd
def test_openjd_template_passes_openjd_check_with_a_step_per_stage(tmp_path):
    path = tmp_path / "job.yaml"
    proc = run_farm("openjd-template", SCENE, "-o", path, "--cpus-per-task", 2, "--time-limit", 10)
    assert proc.returncode == 0 and "passes `openjd check`" in proc.stdout, explain(proc)
    template = json.loads(path.read_text())
    assert template["specificationVersion"] == "jobtemplate-2023-09"
    steps = {s["name"]: s for s in template["steps"]}
    assert list(steps) == ["Simulate", "Texture", "Render"]
    assert steps["Texture"]["dependencies"] == [{"dependsOn": "Simulate"}]
    assert steps["Render"]["dependencies"] == [{"dependsOn": "Texture"}]
    for name, param in (("Texture", "Step"), ("Render", "Frame")):
        (p,) = steps[name]["parameterSpace"]["taskParameterDefinitions"]
        assert (p["name"], p["type"], p["range"]) == (param, "INT", "0-2")
    assert steps["Render"]["script"]["actions"]["onRun"]["timeout"] == 600
    assert str(ROOT) not in path.read_text()  # no machine paths: the farm gives them
    check = subprocess.run([openjd.openjd_command(), "check", str(path)], capture_output=True, text=True)
    assert check.returncode == 0, check.stdout + check.stderr


def test_openjd_template_refuses_the_flags_it_cannot_honour(tmp_path):
    """OutDir is the farm's job parameter and partitions are SLURM's: the template command takes
    neither --out nor --partition (it had accepted and ignored both), and writes nothing."""
    for flag in (("--out", tmp_path / "b"), ("--partition", "gpu")):
        path = tmp_path / "job.json"
        proc = run_farm("openjd-template", SCENE, "-o", path, "--no-check", *flag)
        assert proc.returncode == 2 and f"unrecognized arguments: {flag[0]}" in proc.stderr, explain(proc)
        assert not path.exists()


@needs_openjd
def test_openjd_run_of_one_render_task_matches_the_local_frame(local_out, tmp_path):
    template = tmp_path / "job.json"
    assert run_farm("openjd-template", SCENE, "-o", template, "--no-check").returncode == 0
    out = tmp_path / "out"
    _copy_inputs(local_out, out)
    argv = openjd.run_argv(template, step="Render", task_params={"Frame": 1}, run_dependencies=False,
                           job_params=openjd.job_parameters(SCENE, out))
    proc = subprocess.run(argv, cwd=tmp_path, env=farm_env(), capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, explain(proc)
    assert frame_bytes(out) == {1: frame_path(local_out, 1).read_bytes()}


@pytest.mark.slow
@needs_openjd
def test_openjd_engine_renders_the_shot_like_the_local_engine(local_out, tmp_path):
    proc = run_farm("run", SCENE, "--engine", "openjd", "--out", tmp_path)
    assert proc.returncode == 0, explain(proc)
    assert frame_bytes(tmp_path) == frame_bytes(local_out)
    assert json.loads((tmp_path / "farm" / "openjd" / "job.params.json").read_text())["OutDir"] == str(tmp_path)
