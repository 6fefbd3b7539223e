"""ENGINE=openjd: the shot as an Open Job Description job template (specification 2023-09, what AWS
Deadline Cloud runs): a Simulate step, a Texture step with one task per step, a Render step with one
task per frame after it. Each task is a `python -m farm task ...` run from the repository on the
worker (job parameter RepoDir). `openjd check` validates the template; `openjd run` runs it here."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any, Callable

from .jobs import REPO_ROOT
from .settings import FarmError, FarmSettings

SPEC = "jobtemplate-2023-09"
STEP_NAMES = {"simulate": "Simulate", "texture": "Texture", "render": "Render"}
TASK_PARAMS = {"texture": "Step", "render": "Frame"}


def _task_action(stage: str, settings: FarmSettings) -> dict:
    args = ["-m", "farm", "task", stage, "{{Param.SceneFile}}", "--out", "{{Param.OutDir}}",
            "--threads", "{{Param.Threads}}", "--retries", "{{Param.Retries}}"]
    if stage in TASK_PARAMS:
        args += ["--step", f"{{{{Task.Param.{TASK_PARAMS[stage]}}}}}"]
    action: dict[str, Any] = {"command": "{{Param.RepoDir}}/.venv/bin/python", "args": args}
    if settings.time_limit:
        action["timeout"] = settings.time_limit * 60
    return action


def _host_requirements(settings: FarmSettings) -> dict:
    amounts = [{"name": "amount.worker.vcpu", "min": settings.cpus_per_task}]
    if settings.mem:
        amounts.append({"name": "amount.worker.memory", "min": settings.mem})
    return {"amounts": amounts}


def job_parameters(scene_path: Path, out: Path) -> dict[str, str]:
    """Values of the template's PATH parameters on this machine (`openjd run -p`): OpenJD allows no
    absolute paths, nor paths out of the template's folder, as defaults, so these are required."""
    return {"RepoDir": str(REPO_ROOT), "SceneFile": str(Path(scene_path).resolve()),
            "OutDir": str(Path(out).resolve())}


def job_template(scene: Any, scene_path: Path, settings: FarmSettings) -> dict:
    """The job template of `scene` (a dict; dump it as JSON or YAML). RepoDir, SceneFile and OutDir
    have no defaults: a farm gives them (Deadline's submitter, or `openjd run -p`)."""
    steps = scene.simulation.steps
    parameters = [
        {"name": "RepoDir", "type": "PATH", "objectType": "DIRECTORY", "dataFlow": "NONE", "description": "the tearsheet checkout on the worker, set up with `make setup`"},
        {"name": "SceneFile", "type": "PATH", "objectType": "FILE", "dataFlow": "IN", "description": "the scene TOML file (on shared storage)"},
        {"name": "OutDir", "type": "PATH", "objectType": "DIRECTORY", "dataFlow": "OUT", "description": "the build folder (on shared storage)"},
        {"name": "Threads", "type": "INT", "minValue": 1, "default": settings.cpus_per_task,
         "description": "render threads per task"},
        {"name": "Retries", "type": "INT", "minValue": 0, "default": settings.retries,
         "description": "extra attempts of a failing task before it fails"},
    ]
    job_steps = []
    for stage, name in STEP_NAMES.items():
        step: dict[str, Any] = {"name": name, "script": {"actions": {"onRun": _task_action(stage, settings)}}}
        if stage in TASK_PARAMS:
            step["parameterSpace"] = {"taskParameterDefinitions": [
                {"name": TASK_PARAMS[stage], "type": "INT", "range": f"0-{steps}"}]}
        if job_steps:
            step["dependencies"] = [{"dependsOn": job_steps[-1]["name"]}]
        step["hostRequirements"] = _host_requirements(settings)
        job_steps.append(step)
    return {
        "specificationVersion": SPEC,
        "name": f"tearsheet {scene.name}",
        "description": f"Simulate, texture and render {Path(scene_path).name} (frames 0-{steps}).",
        "parameterDefinitions": parameters,
        "jobEnvironments": [{"name": "TearsheetRepo", "description": "import the farm package from RepoDir",
                             "variables": {"PYTHONPATH": "{{Param.RepoDir}}"}}],
        "steps": job_steps,
    }


def write_template(template: dict, path: Path) -> Path:
    """Write `template` as JSON (also valid YAML, so `.yaml` names work too)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(template, indent=2) + "\n", encoding="utf-8")
    return path


def openjd_command() -> str:
    """The `openjd` CLI: beside this interpreter (the venv) or on PATH."""
    beside = Path(sys.executable).with_name("openjd")
    found = str(beside) if beside.is_file() else shutil.which("openjd")
    if not found:
        raise FarmError("openjd: not found; install the Open Job Description CLI: pip install openjd-cli")
    return found


def check(path: Path) -> None:
    """`openjd check PATH`; FarmError with its message when the template is invalid."""
    proc = subprocess.run([openjd_command(), "check", str(path)], text=True, capture_output=True, timeout=120)
    if proc.returncode != 0:
        raise FarmError(f"openjd check {path}: {(proc.stdout + proc.stderr).strip()}")


def run_argv(path: Path, step: str = "Render", task_params: dict[str, int] | None = None,
             job_params: dict[str, str] | None = None, run_dependencies: bool = True) -> list[str]:
    """The `openjd run` command line for `step` (all its tasks, or the one given by `task_params`)."""
    argv = [openjd_command(), "run", str(path), "--step", step]
    argv.append("--run-dependencies" if run_dependencies else "--no-run-dependencies")
    for k, v in (job_params or {}).items():
        argv += ["-p", f"{k}={v}"]
    for k, v in (task_params or {}).items():
        argv += ["--task-param", f"{k}={v}"]
    return argv


def run_local(path: Path, log_file: Path, log: Callable[[str], None] = print, **kwargs: Any) -> int:
    """`openjd run` here (see `run_argv`), its output appended to `log_file`; the exit code."""
    argv = run_argv(path, **kwargs)
    log_file.parent.mkdir(parents=True, exist_ok=True)
    log(f"openjd: {' '.join(argv[1:])} (log {log_file})")
    with open(log_file, "a", encoding="utf-8") as f:
        return subprocess.run(argv, stdout=f, stderr=subprocess.STDOUT).returncode
