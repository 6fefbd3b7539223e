"""ENGINE=local: the same jobs through the Makefile's DAG, `make -j frames` on this machine."""
from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path
from typing import Callable

from .jobs import REPO_ROOT
from .settings import FarmError


def make_argv(scene_path: Path, out: Path, jobs: int) -> list[str]:
    # The Makefile marks the texture manifests .PRECIOUS, so the build folder stays usable by the
    # other engines.
    return ["make", "-C", str(REPO_ROOT), "--no-print-directory", f"-j{jobs}", "frames",
            f"SCENE={scene_path}", f"OUT={out}"]


def run(scene_path: Path, out: Path, jobs: int | None, log_file: Path,
        log: Callable[[str], None] = print) -> int:
    """`make -j JOBS frames SCENE=... OUT=...` (JOBS: the CPU count by default), output appended
    to `log_file`; returns make's exit code."""
    if shutil.which("make") is None:
        raise FarmError("make: not found; ENGINE=local runs the Makefile")
    argv = make_argv(scene_path, out, jobs or os.cpu_count() or 1)
    log_file.parent.mkdir(parents=True, exist_ok=True)
    log(f"local: {' '.join(argv)} (log {log_file})")
    # A `make farm` caller's MAKEFLAGS (its -j and jobserver) must not leak into the inner make.
    env = {k: v for k, v in os.environ.items() if k not in ("MAKEFLAGS", "MFLAGS", "MAKELEVEL")}
    with open(log_file, "a", encoding="utf-8") as f:
        return subprocess.run(argv, stdout=f, stderr=subprocess.STDOUT, env=env).returncode
