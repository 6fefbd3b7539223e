"""Command line of the pipeline stages: `python -m pipeline {simulate,texture,plot,steps,digest,keys} ...`.

Errors reach the user as one line on stderr and exit code 2 (bad input) or 1 (failure)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pipeline.errors import StageError
from pipeline.io.layout import default_out
from pipeline.scene import STAGE_SECTIONS, SceneError, key_table_markdown, load_scene


def _simulate(args: argparse.Namespace) -> int:
    from pipeline.sim.heap import keep_freed_blocks
    from pipeline.sim.stage import run

    keep_freed_blocks()
    scene = load_scene(args.scene)
    run(scene, args.out or default_out(scene.name), log=lambda s: print(s, flush=True))
    return 0


def _texture(args: argparse.Namespace) -> int:
    from pipeline.texture.stage import bake_step

    scene = load_scene(args.scene)
    bake_step(scene, args.out or default_out(scene.name), args.step, log=lambda s: print(s, flush=True))
    return 0


def _plot(args: argparse.Namespace) -> int:
    from pipeline.plot import plot

    scene = load_scene(args.scene)
    plot(scene, args.out or default_out(scene.name), log=lambda s: print(s, flush=True))
    return 0


def _steps(args: argparse.Namespace) -> int:
    from pipeline.sim.stage import mechanics

    scene = load_scene(args.scene)
    mechanics(scene).initial_state(scene)  # validates the scene as `simulate` does (load snapping: SceneError)
    print(scene.simulation.steps)
    return 0


def _digest(args: argparse.Namespace) -> int:
    from pipeline.io.atomic import write_bytes

    digest = load_scene(args.scene).stage_digest(args.stage)
    if args.write is None:
        print(digest)
    elif not (args.write.is_file() and args.write.read_text(encoding="utf-8").strip() == digest):
        write_bytes(args.write, (digest + "\n").encode())  # only when it changed: make compares times
    return 0


def _keys(args: argparse.Namespace) -> int:
    print(key_table_markdown())
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m pipeline", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("simulate", help="run the FEM fracture simulation, one PLY + cracks JSON per step")
    s.add_argument("scene", help="scene TOML file")
    s.add_argument("--out", type=Path, help="output folder (default build/<scene name>)")
    s.set_defaults(func=_simulate)
    s = sub.add_parser("texture", help="bake the torn-edge ribbons and alpha maps of one step")
    s.add_argument("scene", help="scene TOML file")
    s.add_argument("--step", type=int, required=True, help="step number N (reads sim/step_NNNN.*)")
    s.add_argument("--out", type=Path, help="output folder (default build/<scene name>)")
    s.set_defaults(func=_texture)
    s = sub.add_parser("plot", help="draw the step records: reaction force against grip displacement, energies")
    s.add_argument("scene", help="scene TOML file")
    s.add_argument("--out", type=Path, help="output folder (default build/<scene name>)")
    s.set_defaults(func=_plot)
    s = sub.add_parser("steps", help="print the scene's number of steps (for the Makefile)")
    s.add_argument("scene")
    s.set_defaults(func=_steps)
    s = sub.add_parser("digest", help="print (or --write) the digest of the scene sections a stage reads")
    s.add_argument("scene")
    s.add_argument("--stage", required=True, choices=tuple(STAGE_SECTIONS))
    s.add_argument("--write", type=Path, help="write it to this file, only when the file holds another digest")
    s.set_defaults(func=_digest)
    s = sub.add_parser("keys", help="print the table of scene keys (README)")
    s.set_defaults(func=_keys)
    return p


def encode_safely() -> None:
    """Make stdout and stderr replace what their encoding cannot show (the logs' "ζ", "≤" under
    PYTHONIOENCODING=ascii or an ASCII terminal) by backslash escapes instead of raising."""
    for stream in (sys.stdout, sys.stderr):
        reconfigure = getattr(stream, "reconfigure", None)
        if reconfigure is not None:
            try:
                reconfigure(errors="backslashreplace")
            except (ValueError, OSError):  # a closed or detached stream: nothing to protect
                pass


def run_command(parser: argparse.ArgumentParser, argv: list[str] | None,
                user_errors: tuple[type[BaseException], ...] = (SceneError,)) -> int:
    """Parse `argv` and run the chosen command's `func`: `user_errors` (bad input) become one line
    on stderr and exit 2, StageError (a stage that could not produce a valid output) and OSError
    one line and exit 1, Ctrl-C exit 130 — never a traceback; output that the terminal's encoding
    cannot show is escaped, never an error (`encode_safely`).
    Shared by the pipeline, render and farm command lines."""
    encode_safely()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except user_errors as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except StageError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


def main(argv: list[str] | None = None) -> int:
    return run_command(build_parser(), argv)
