"""Command line of the render farm: `python -m farm {run,openjd-template,task,report} ...`.

`run` exits 0 when every frame of the shot has a valid EXR, 1 when frames failed (each reported
with its log file) or the wait timed out, 2 on bad input; errors are one line on stderr."""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from pipeline.cli import run_command
from pipeline.io.layout import Layout, default_out
from pipeline.scene import SceneError, load_scene

from . import jobs, local, openjd, slurm
from .settings import FarmError, FarmSettings, resolve

ENGINES = ("local", "slurm", "openjd")


def _log(line: str) -> None:
    print(line, flush=True)


def _paths(args: argparse.Namespace) -> tuple[Any, Path, Path]:
    """The scene, its absolute path and the absolute build folder (farm machines share paths)."""
    scene = load_scene(args.scene)
    out = Path(args.out) if getattr(args, "out", None) else default_out(scene.name)
    return scene, Path(args.scene).resolve(), out.resolve()


def _settings(args: argparse.Namespace, scene: Any) -> FarmSettings:
    return resolve(scene, partition=getattr(args, "partition", None), time_limit=args.time_limit,
                   cpus_per_task=args.cpus_per_task, mem=args.mem, retries=args.retries)


def _report(scene: Any, scene_path: Path, out: Path, started: float, verdict: str = "failed") -> int:
    """Print the frames without a valid EXR (`verdict`: "failed" after a run, "not done" for a
    report that may come while jobs still run); 1 when there are any."""
    failed = jobs.failures(scene, scene_path, out)
    n = scene.simulation.steps + 1
    for f in failed:
        print(f"{'failed' if verdict == 'failed' else 'missing'}: {f.line(verdict)}", file=sys.stderr, flush=True)
    valid = n - sum(len(f.frames) for f in failed)
    groups = jobs.version_groups(scene, out)
    if len(groups) > 1:  # frames of one shot from different installs need not match byte for byte
        print("warning: the frames were made by different versions: "
              + "; ".join(f"frames {frames}: {versions}" for frames, versions in groups), file=sys.stderr, flush=True)
    _log(f"farm: {valid}/{n} frame(s) valid in {Layout(out).frames_dir} ({time.monotonic() - started:.1f} s)")
    return 1 if failed else 0


def _run(args: argparse.Namespace) -> int:
    started = time.monotonic()
    scene, scene_path, out = _paths(args)
    settings = _settings(args, scene)
    logs = jobs.logs_dir(out)
    if args.engine == "local":
        rc = local.run(scene_path, out, args.jobs, logs / "local.log", log=_log)
        if rc != 0:
            _log(f"local: make exited {rc}; log {logs / 'local.log'}")
    elif args.engine == "openjd":
        path = openjd.write_template(openjd.job_template(scene, scene_path, settings),
                                     Layout(out).farm_dir / "openjd" / "job.template.json")
        params = openjd.write_template(openjd.job_parameters(scene_path, out), path.with_name("job.params.json"))
        openjd.check(path)
        _log(f"openjd: {path} passes `openjd check`; this machine's parameters: {params}")
        if not args.wait:
            _log(f"openjd: not run (--no-wait); submit {path} to Deadline Cloud or run it with `openjd run`")
            return 0
        rc = openjd.run_local(path, logs / "openjd.log", log=_log,
                              job_params=openjd.job_parameters(scene_path, out))
        if rc != 0:
            _log(f"openjd: run exited {rc}; log {logs / 'openjd.log'}")
    else:
        submission = slurm.submit(scene, scene_path, out, settings, log=_log)
        if not args.wait:
            _log(f"slurm: jobs {' '.join(submission.ids)} submitted; check later with "
                 f"`python -m farm report {args.scene} --out {out}`")
            return 0
        if not slurm.wait(submission, args.timeout, log=_log):
            print(f"error: slurm: jobs {' '.join(submission.ids)} still queued after {args.timeout:g} s "
                  f"(left running; `scancel {' '.join(submission.ids)}` stops them)", file=sys.stderr)
            _report(scene, scene_path, out, started)
            return 1
    return _report(scene, scene_path, out, started)


def _openjd_template(args: argparse.Namespace) -> int:
    scene, scene_path, _ = _paths(args)
    path = openjd.write_template(openjd.job_template(scene, scene_path, _settings(args, scene)), args.output)
    if args.check:
        openjd.check(path)
    _log(f"openjd: wrote {path}" + (" (passes `openjd check`)" if args.check else ""))
    return 0


def _task(args: argparse.Namespace) -> int:
    scene, scene_path, out = _paths(args)
    if (args.stage == "simulate") != (args.step is None):
        raise FarmError(f"task {args.stage}: " + ("takes no --step" if args.stage == "simulate" else "needs --step N"))
    if args.step is not None and not 0 <= args.step <= scene.simulation.steps:
        raise FarmError(f"--step {args.step}: expected 0..{scene.simulation.steps}")
    task = jobs.Task(args.stage, scene_path, out, args.step)
    return jobs.run_task(task, scene, threads=args.threads, retries=args.retries, echo=_log)


def _report_cmd(args: argparse.Namespace) -> int:
    scene, scene_path, out = _paths(args)
    return _report(scene, scene_path, out, time.monotonic(), verdict="not done")


def _settings_flags(p: argparse.ArgumentParser, partition: bool = True) -> None:
    """The farm settings' flags; `partition` False where no SLURM job is made (an OpenJD template)."""
    d = FarmSettings()
    if partition:
        p.add_argument("--partition", help="SLURM partition (default: the scene's [farm] or the cluster's default)")
    p.add_argument("--time-limit", type=int, metavar="MIN", help="wall-clock limit per task in minutes (0: none)")
    p.add_argument("--cpus-per-task", type=int, metavar="C", help=f"cores per task = render threads (default {d.cpus_per_task})")
    p.add_argument("--mem", metavar="M", help="memory per task: MiB or a size like 4G (default: cluster's)")
    p.add_argument("--retries", type=int, metavar="R", help=f"extra attempts of a failing task (default {d.retries})")


def _scene_flags(p: argparse.ArgumentParser, out: bool = True) -> None:
    """SCENE and --out; `out` False where the build folder is not ours to choose (an OpenJD
    template leaves OutDir to the farm: a job parameter without a default)."""
    p.add_argument("scene", help="scene TOML file")
    if out:
        p.add_argument("--out", type=Path, help="build folder (default build/<scene name>); on shared storage for a farm")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m farm", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("run", help="simulate, texture and render every step of SCENE on ENGINE")
    _scene_flags(s)
    s.add_argument("--engine", choices=ENGINES, default="local", help="where the jobs run (default local)")
    _settings_flags(s)
    s.add_argument("--wait", action=argparse.BooleanOptionalAction, default=True,
                   help="wait for the jobs and report failed frames (default); --no-wait: submit and exit")
    s.add_argument("--timeout", type=float, metavar="S", help="slurm: give up waiting after S seconds (default: none)")
    s.add_argument("--jobs", "-j", type=int, metavar="J", help="local: parallel make jobs (default: the CPU count)")
    s.set_defaults(func=_run)
    s = sub.add_parser("openjd-template", help="write SCENE's Open Job Description job template (Deadline Cloud)",
                       description="The template's RepoDir, SceneFile and OutDir are job parameters without "
                                   "defaults (the farm's submitter or `openjd run -p` gives them), so it takes no "
                                   "--out; and no --partition (SLURM's).",
                       allow_abbrev=False)  # else --out would be taken for -o/--output
    _scene_flags(s, out=False)
    s.add_argument("-o", "--output", type=Path, required=True, help="template file to write (JSON, also valid YAML)")
    s.add_argument("--check", action=argparse.BooleanOptionalAction, default=True,
                   help="validate it with `openjd check` (default)")
    _settings_flags(s, partition=False)
    s.set_defaults(func=_openjd_template)
    s = sub.add_parser("task", help="one farm task: skip when its output is valid, else run it with retries")
    s.add_argument("stage", choices=jobs.STAGES)
    _scene_flags(s)
    s.add_argument("--step", type=int, help="step number N (texture, render)")
    s.add_argument("--threads", type=int, default=1, help="render threads (default 1)")
    s.add_argument("--retries", type=int, default=FarmSettings().retries, help="extra attempts (default 1)")
    s.set_defaults(func=_task)
    s = sub.add_parser("report", help="list the frames of SCENE without a valid EXR, with their log files")
    _scene_flags(s)
    s.set_defaults(func=_report_cmd)
    return p


def main(argv: list[str] | None = None) -> int:
    return run_command(build_parser(), argv, (SceneError, FarmError))
