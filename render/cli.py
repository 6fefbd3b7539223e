"""Command line of the render stage: `python -m render {frame,preview,diff,references} ...`.

Errors reach the user as one line on stderr and exit code 2 (bad input) or 1 (failure); `diff`
exits 1 when the images differ significantly."""
from __future__ import annotations

import argparse
from pathlib import Path

from pipeline.cli import run_command
from pipeline.io.layout import default_out
from pipeline.scene import SceneError, load_scene

from .errors import RenderError


def _log(line: str) -> None:
    print(line, flush=True)


def _frame(args: argparse.Namespace) -> int:
    from .frame import render_frame

    scene = load_scene(args.scene)
    if args.threads is not None:
        if args.threads < 1:
            raise RenderError(f"--threads {args.threads}: expected ≥ 1")
        import drjit as dr

        dr.set_thread_count(args.threads)  # Dr.Jit reads no environment variable for its pool size
    render_frame(scene, args.out or default_out(scene.name), args.step, preview=args.preview, log=_log)
    return 0


def _preview(args: argparse.Namespace) -> int:
    from .preview import write_previews

    scene = load_scene(args.scene)
    write_previews(args.out or default_out(scene.name), exposure=args.exposure, log=_log)
    return 0


def _diff(args: argparse.Namespace) -> int:
    from .imagediff import compare_files

    result = compare_files(args.a, args.b, alpha=args.threshold, block=args.block)
    print(result.report())
    return 0 if result.passed else 1


def _references(args: argparse.Namespace) -> int:
    from .references import render_references

    render_references(log=_log, variant=args.variant)
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m render", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("frame", help="render one step to OUT/frames/frame_NNNN.exr")
    s.add_argument("scene", help="scene TOML file")
    s.add_argument("--step", type=int, required=True, help="step number N (reads tex/step_NNNN/)")
    s.add_argument("--out", type=Path, help="build folder (default build/<scene name>)")
    s.add_argument("--preview", action="store_true", help="low quality: quarter size, at most 4 spp")
    s.add_argument("--threads", type=int, default=None,
                   help="render threads (default: one per core); frames do not depend on it")
    s.set_defaults(func=_frame)
    s = sub.add_parser("preview", help="tonemapped PNGs, a contact sheet and a GIF under OUT/preview/")
    s.add_argument("scene", help="scene TOML file")
    s.add_argument("--out", type=Path, help="build folder (default build/<scene name>)")
    s.add_argument("--exposure", type=float, default=0.0, help="exposure in stops (default 0)")
    s.set_defaults(func=_preview)
    s = sub.add_parser("diff", help="compare two EXR frames statistically (exit 1 when they differ)")
    s.add_argument("a", type=Path)
    s.add_argument("b", type=Path)
    s.add_argument("--threshold", type=float, default=None,
                   help="family-wise significance level α of the block test (default 1e-3)")
    s.add_argument("--block", type=int, default=None, help="block size in pixels (default 4)")
    s.set_defaults(func=_diff)
    s = sub.add_parser("references", help="re-render the image-test references under tests/references/<variant>/")
    s.add_argument("--variant", default=None, help="variant to render with (default: as chosen at run time)")
    s.set_defaults(func=_references)
    return p


def main(argv: list[str] | None = None) -> int:
    return run_command(build_parser(), argv, (SceneError, RenderError))
