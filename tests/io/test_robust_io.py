"""Stale temporaries (issue 12): temporary names carry their writer (host and pid), and
`remove_stale_temps` removes those whose writer is gone — files, partial folders and half-finished
folder swaps — but never those of a writer still running, here or on another machine."""
from __future__ import annotations

import os
import subprocess
import sys

import pytest

from pipeline.io import atomic
from pipeline.io.atomic import atomic_path, owner_alive, remove_stale_temps, stale_temps


def dead_pid() -> int:
    """The pid of a process that has exited (and been reaped)."""
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


@pytest.fixture
def live_pid():
    proc = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    yield proc.pid
    proc.kill()
    proc.wait()


def tagged(folder, name, pid, host=None, kind="tmp"):
    """Create what a writer `pid` on `host` leaves: a temporary file (kind "tmp"), a partial
    texture folder ("dir") or the old folder of a folder swap ("old")."""
    host = host or atomic._host()
    if kind == "old":
        p = folder / f".{name}.old.{host}+{pid}+ab_12x"
        p.mkdir()
        (p / name).mkdir()
        (p / name / "manifest.json").write_text("{}")
    elif kind == "dir":
        p = folder / f".{name}.{host}+{pid}+ab_12x.tmp"
        p.mkdir()
        (p / "crack_0000_side0.exr").write_bytes(b"half")
    else:
        p = folder / f".{name}.{host}+{pid}+ab_12x.tmp"
        p.write_bytes(b"half")
    return p


def test_temporary_names_carry_this_host_and_pid(tmp_path):
    with atomic_path(tmp_path / "frame_0001.exr") as tmp:
        tmp.write_bytes(b"x")
        assert tmp.name.startswith(f".frame_0001.exr.{atomic._host()}+{os.getpid()}+")
        assert tmp.name.endswith(".tmp")
        assert owner_alive(tmp) is True  # this process: never stale
        assert stale_temps(tmp_path, "frame_0001.exr") == []
    assert [p.name for p in tmp_path.iterdir()] == ["frame_0001.exr"]


@pytest.mark.parametrize("kind", ["tmp", "dir", "old"])
def test_what_a_dead_writer_left_is_removed(tmp_path, kind):
    name = "step_0003" if kind != "tmp" else "frame_0003.exr"
    stale = tagged(tmp_path, name, dead_pid(), kind=kind)
    keep = tmp_path / name
    keep.mkdir() if kind != "tmp" else keep.write_bytes(b"the published output")
    assert remove_stale_temps(tmp_path, name) == [stale]
    assert not stale.exists() and keep.exists()


def test_a_live_writer_and_another_machine_are_left_alone(tmp_path, live_pid):
    live = tagged(tmp_path, "step_0001", live_pid, kind="dir")
    live_swap = tagged(tmp_path, "step_0001", live_pid, kind="old")
    other_host = tagged(tmp_path, "step_0001", dead_pid(), host="render-node-17", kind="dir")
    unnamed = tmp_path / ".step_0001.killed.tmp"
    unnamed.write_bytes(b"written by an older version")
    other_step = tagged(tmp_path, "step_0002", dead_pid(), kind="dir")
    assert remove_stale_temps(tmp_path, "step_0001") == []
    assert all(p.exists() for p in (live, live_swap, other_host, unnamed, other_step))
    # a caller that owns the output (the farm's task) also takes unnamed and other machines' ones
    assert sorted(remove_stale_temps(tmp_path, "step_0001", untagged=True)) == sorted([other_host, unnamed])
    assert live.exists() and live_swap.exists() and other_step.exists()


def test_a_reused_pid_does_not_keep_a_temporary_alive(tmp_path, live_pid):
    stale = tagged(tmp_path, "frame_0000.exr", live_pid)
    os.utime(stale, (1.0e9, 1.0e9))  # last written in 2001, long before the live process started
    assert owner_alive(stale) is False
    assert remove_stale_temps(tmp_path, "frame_0000.exr") == [stale]


def test_every_output_of_a_folder_when_no_name_is_given(tmp_path):
    a = tagged(tmp_path, "step_0000.ply", dead_pid())
    b = tagged(tmp_path, "step_0000.cracks.json", dead_pid())
    (tmp_path / "step_0000.ply").write_bytes(b"published")
    assert sorted(remove_stale_temps(tmp_path)) == sorted([a, b])
    assert [p.name for p in tmp_path.iterdir()] == ["step_0000.ply"]


def test_farm_task_removes_its_stale_temporaries(tmp_path, live_pid):
    from farm.jobs import Task, remove_stale_temps as farm_remove

    frames = tmp_path / "frames"
    frames.mkdir()
    killed = frames / ".frame_0001.exr.killed.tmp"
    killed.write_bytes(b"half a frame")
    dead = tagged(frames, "frame_0001.exr", dead_pid())
    live = tagged(frames, "frame_0001.exr", live_pid)
    task = Task("render", tmp_path / "x.toml", tmp_path, 1)
    assert sorted(farm_remove(task)) == sorted([killed, dead])
    assert live.exists()
    sim = tmp_path / "sim"
    sim.mkdir()
    left = tagged(sim, "step_0004.ply", dead_pid())
    assert farm_remove(Task("simulate", tmp_path / "x.toml", tmp_path)) == [left]


def test_a_simulation_rerun_removes_what_a_killed_run_left(tmp_path, live_pid):
    from pipeline.sim.stage import run
    from tests.conftest import scene_with

    sim_dir = tmp_path / "sim"
    sim_dir.mkdir()
    killed = tagged(sim_dir, "step_0002.ply", dead_pid())
    running = tagged(sim_dir, "step_0003.ply", live_pid)
    run(scene_with("minimal"), tmp_path, log=lambda line: None)
    assert not killed.exists() and running.exists()
    assert (sim_dir / ".done").is_file()
