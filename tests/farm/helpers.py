"""Shared helpers of the farm tests: the tiny farm scene, running `python -m farm`, reading a
build folder's frames, and the `local_out` fixture: the ENGINE=local frames every other engine is
compared with (rendered once per test session; tests/conftest.py loads this module as a plugin)."""
from __future__ import annotations

import os
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import ROOT, TEST_SCENES, run_cli

SCENE = TEST_SCENES / "farm_tiny.toml"
FRAMES = (0, 1, 2)  # [simulation] steps = 2
FAKE_JOB = shlex.join([sys.executable, str(Path(__file__).with_name("fake_job.py"))])


def farm_env(**extra: str) -> dict[str, str]:
    """This environment without the test hooks (unless given in `extra`), farm importable."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("TEARSHEET_FARM_JOB", "FARM_FAKE_FAIL", "FARM_FAKE_FAIL_ONCE", "MAKEFLAGS")}
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env.update(extra)
    return env


def run_farm(*args: object, env: dict[str, str] | None = None, timeout: float = 300) -> subprocess.CompletedProcess:
    """`python -m farm ARGS` from the repository root (text output captured)."""
    return run_cli("farm", *args, env=env or farm_env(), timeout=timeout)


def explain(proc: subprocess.CompletedProcess) -> str:
    return f"exit {proc.returncode}\n--- stdout\n{proc.stdout}\n--- stderr\n{proc.stderr}"


def frame_path(out: Path, step: int) -> Path:
    return Path(out) / "frames" / f"frame_{step:04d}.exr"


def frame_bytes(out: Path) -> dict[int, bytes]:
    """Frame number → the EXR's bytes, for the frames that exist."""
    return {k: frame_path(out, k).read_bytes() for k in FRAMES if frame_path(out, k).is_file()}


@pytest.fixture(scope="session")
def local_out(tmp_path_factory) -> Path:
    """The build folder of `python -m farm run farm_tiny --engine local` (`make -j frames`)."""
    out = tmp_path_factory.mktemp("farm_local")
    proc = run_farm("run", SCENE, "--engine", "local", "--out", out)
    assert proc.returncode == 0, explain(proc)
    return out
