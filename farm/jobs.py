"""The farm's unit of work, one task: a stage's job command for one step, skipped when its output
already exists and is valid, retried when it fails, its output logged to OUT/farm/logs/.

The job commands are the stages' own (`python -m pipeline simulate|texture`, `python -m render
frame`); a render gets `--threads` = the task's CPU count.
Test hook: the environment variable TEARSHEET_FARM_JOB, when set, replaces every job command by
that command line followed by `STAGE SCENE --step N --out DIR`."""
from __future__ import annotations

import json
import os
import shlex
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from pipeline.io.atomic import remove_stale_temps as remove_stale_temps_in
from pipeline.io.exr import ExrError, read_exr
from pipeline.io.layout import Layout

REPO_ROOT = Path(__file__).resolve().parents[1]
STAGES = ("simulate", "texture", "render")
JOB_ENV_VAR = "TEARSHEET_FARM_JOB"
# Thread pools besides Dr.Jit's that a job may start (numpy's BLAS in the texture stage), and the
# simulation's trial-break workers (pipeline.sim.shell.workers): each as many as the task's cores.
THREAD_ENV_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "TEARSHEET_SIM_WORKERS")


@dataclass(frozen=True)
class Task:
    """One job: `stage` of scene file `scene_path` for `step` (None for simulate) in build folder `out`."""

    stage: str
    scene_path: Path
    out: Path
    step: int | None = None

    @property
    def label(self) -> str:
        return self.stage if self.step is None else f"{self.stage}_{self.step:04d}"


def logs_dir(out: str | Path) -> Path:
    return Layout(out).farm_logs


def log_path(task: Task) -> Path:
    """Where `task`'s job output goes (appended, one block per attempt)."""
    return logs_dir(task.out) / f"{task.label}.log"


def output_path(task: Task) -> Path:
    """The file whose presence marks `task` as done (written last, atomically, by its stage)."""
    layout = Layout(task.out)
    if task.stage == "simulate":
        return layout.sim_done
    if task.stage == "texture":
        return layout.manifest(task.step)
    return layout.frame(task.step)


def _json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def frame_is_valid(path: str | Path, scene_digest: str) -> bool:
    """True when `path` opens as an EXR whose `scene_digest` header attribute is `scene_digest`."""
    if not Path(path).is_file():
        return False  # (OpenEXR would print its own message for a missing file)
    try:
        _, header = read_exr(path)
    except (ExrError, OSError):
        return False
    return header.get("scene_digest") == scene_digest


def output_is_valid(task: Task, scene: Any) -> bool:
    """True when `task`'s output exists and was made from this version of the scene sections its
    stage reads (the stage's digest: a camera edit leaves the simulation and textures valid)."""
    path = output_path(task)
    digest = scene.stage_digest(task.stage)
    if task.stage == "render":
        return frame_is_valid(path, digest)
    record = _json(path)
    if not isinstance(record, dict) or record.get("scene_digest") != digest:
        return False
    if task.stage == "simulate":
        return record.get("steps") == scene.simulation.steps
    return record.get("step") == task.step


def job_argv(task: Task, threads: int) -> list[str]:
    """The command line of `task`'s job (the stage's own CLI, or the TEARSHEET_FARM_JOB hook)."""
    where = [str(task.scene_path)] + ([] if task.step is None else ["--step", str(task.step)]) + ["--out", str(task.out)]
    hook = os.environ.get(JOB_ENV_VAR, "").strip()
    if hook:
        return shlex.split(hook) + [task.stage] + where
    if task.stage == "render":
        return [sys.executable, "-m", "render", "frame"] + where + ["--threads", str(threads)]
    return [sys.executable, "-m", "pipeline", task.stage] + where


def remove_stale_temps(task: Task) -> list[Path]:
    """Delete what a killed earlier attempt of `task` left beside its output: the stages write a
    temporary `.NAME.*.tmp` (a step file, a whole texture folder, a frame) and rename it into place
    (a texture folder swap also parks the old folder in `.NAME.old.*`), and a SIGKILL skips their
    clean-up. A task owns its output, so besides the temporaries whose writer is gone
    (pipeline.io.atomic.remove_stale_temps, which every stage also runs itself) this removes those
    of other machines and unnamed ones; a writer still running on this machine is left alone.
    Returns what was deleted."""
    if task.stage == "simulate":
        return remove_stale_temps_in(Layout(task.out).sim_dir, None, untagged=True)
    unit = output_path(task) if task.stage == "render" else output_path(task).parent
    return remove_stale_temps_in(unit.parent, unit.name, untagged=True)


def _attempt(argv: list[str], env: dict[str, str], log_file: Any, echo: Callable[[str], None]) -> int:
    """Run `argv`, copying its merged stdout/stderr line by line to `log_file` and `echo`."""
    with subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env,
                          text=True, errors="replace", bufsize=1) as proc:
        for line in proc.stdout:
            log_file.write(line)
            log_file.flush()
            echo(line.rstrip("\n"))
        return proc.wait()


def run_task(task: Task, scene: Any, threads: int = 1, retries: int = 1,
             echo: Callable[[str], None] = print) -> int:
    """Run `task` unless its output is valid; up to 1 + `retries` attempts. Returns 0 when the
    output is valid at the end, else the last attempt's exit code (1 when it exited 0 but left no
    valid output). Every attempt is appended to `log_path(task)`."""
    log = log_path(task)
    log.parent.mkdir(parents=True, exist_ok=True)
    if output_is_valid(task, scene):
        line = f"--- {task.label}: {output_path(task)} exists and is valid, skipped"
        with open(log, "a", encoding="utf-8") as log_file:
            log_file.write(line + "\n")
        echo(line)
        return 0
    env = dict(os.environ, **{k: str(threads) for k in THREAD_ENV_VARS})
    argv = job_argv(task, threads)
    rc = 1
    for attempt in range(1, retries + 2):
        removed = remove_stale_temps(task)
        with open(log, "a", encoding="utf-8") as log_file:
            header = f"--- {task.label} attempt {attempt}/{retries + 1} on {os.uname().nodename}: {shlex.join(argv)}"
            if removed:
                header += f"\n--- removed {len(removed)} stale temporary file(s) of a killed attempt"
            log_file.write(header + "\n")
            echo(header)
            rc = _attempt(argv, env, log_file, echo)
            valid = output_is_valid(task, scene)
            verdict = "ok" if rc == 0 and valid else (f"exit code {rc}" if rc else "exit code 0 but no valid output")
            log_file.write(f"--- {task.label} attempt {attempt}: {verdict}\n")
        if rc == 0 and valid:
            return 0
        echo(f"{task.label}: attempt {attempt} failed ({verdict}); log {log}")
        rc = rc or 1
    return rc


@dataclass(frozen=True)
class Failure:
    """Frames without a valid EXR, and the first stage on their way that has no valid output."""

    frames: tuple[int, ...]
    stage: str
    log: Path

    def line(self, verdict: str = "failed") -> str:
        which = f"frame {self.frames[0]}" if len(self.frames) == 1 else f"frames {self.frames[0]}-{self.frames[-1]}"
        log = f"log {self.log}" if self.log.is_file() else f"no log yet (the task has not run; {self.log})"
        return f"{which}: {self.stage} {verdict}; {log}"


def failures(scene: Any, scene_path: Path, out: Path) -> list[Failure]:
    """Every frame 0..steps of `scene` without a valid EXR in `out`, with the stage to blame (one
    entry for all frames when the simulation is the culprit)."""
    steps = range(scene.simulation.steps + 1)
    sim = Task("simulate", scene_path, out)
    if not output_is_valid(sim, scene):
        return [Failure(tuple(steps), sim.stage, log_path(sim))]
    result = []
    for step in steps:
        render = Task("render", scene_path, out, step)
        if output_is_valid(render, scene):
            continue
        texture = Task("texture", scene_path, out, step)
        culprit = texture if not output_is_valid(texture, scene) else render
        result.append(Failure((step,), culprit.stage, log_path(culprit)))
    return result


def _ranges(steps: list[int]) -> str:
    """"0-3, 7, 9-10" for [0, 1, 2, 3, 7, 9, 10]."""
    parts, start = [], None
    for i, k in enumerate(steps):
        if start is None:
            start = k
        if i + 1 == len(steps) or steps[i + 1] != k + 1:
            parts.append(str(start) if start == k else f"{start}-{k}")
            start = None
    return ", ".join(parts)


def version_groups(scene: Any, out: Path) -> list[tuple[str, str]]:
    """The frames of `scene` in `out`, grouped by the versions in their headers (`*_version`
    attributes): [(frame ranges, "name version ..."), ...], one entry when every frame was made by
    the same install. Frames that are missing or unreadable are left out (`failures` reports them)."""
    groups: dict[str, list[int]] = {}
    for step in range(scene.simulation.steps + 1):
        path = output_path(Task("render", Path(), out, step))
        if not path.is_file():
            continue
        try:
            _, header = read_exr(path)
        except (ExrError, OSError):
            continue
        versions = " ".join(f"{k[:-len('_version')]} {v}" for k, v in sorted(header.items()) if k.endswith("_version"))
        groups.setdefault(versions or "(no versions recorded)", []).append(step)
    return [(_ranges(steps), versions) for versions, steps in sorted(groups.items(), key=lambda g: g[1][0])]
