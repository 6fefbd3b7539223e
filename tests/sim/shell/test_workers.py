"""The tear loop's trial workers (pipeline.sim.shell.workers): how many there are (pipeline.cores), that a
forked map gives what the serial loop gives, in order, with a worker's error raised here, and that the
stage's children (the workers, the frame solved ahead) stop with it on Ctrl-C or when it is killed."""
from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest

from pipeline import cores
from pipeline.errors import StageError
from pipeline.sim.shell import workers


def test_the_worker_count_comes_from_the_environment_or_the_cores(monkeypatch):
    monkeypatch.setenv(cores.WORKERS_ENV_VAR, "3")
    assert cores.worker_count() == 3
    monkeypatch.delenv(cores.WORKERS_ENV_VAR)
    expected = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    assert cores.worker_count() == min(expected, cores.MAX_WORKERS)
    monkeypatch.setenv(cores.WORKERS_ENV_VAR, str(cores.MAX_WORKERS + 5))
    assert cores.worker_count() == cores.MAX_WORKERS
    for bad in ("0", "-2", "two", "1.5"):
        monkeypatch.setenv(cores.WORKERS_ENV_VAR, bad)
        expected = rf"environment variable TEARSHEET_SIM_WORKERS='{bad}', expected an integer ≥ 1"
        with pytest.raises(StageError, match=expected):
            cores.worker_count()


def _heavy(a: np.ndarray):
    """Something a worker computes from what it inherited: the array's sum and the worker's pid."""
    return float(np.sum(np.sin(a))), os.getpid()


@pytest.mark.skipif("fork" not in __import__("multiprocessing").get_all_start_methods(), reason="no fork here")
def test_a_forked_map_gives_the_serial_results_in_order():
    items = [np.linspace(0.0, float(i), 1000 + i) for i in range(5)]
    serial, forked = workers.forked_map(_heavy, items, 1)
    assert forked is False and {pid for _, pid in serial} == {os.getpid()}
    parallel, forked = workers.forked_map(_heavy, items, 2)
    assert forked is True
    assert [s for s, _ in parallel] == [s for s, _ in serial]  # the same floats, in item order
    assert os.getpid() not in {pid for _, pid in parallel}
    single, forked = workers.forked_map(_heavy, items[:1], 4)  # one item: no fork for it
    assert forked is False and single[0][0] == serial[0][0]


def _failing(i: int):
    if i == 2:
        raise StageError("trial 2 met a singular system")
    return i


def test_a_workers_error_is_raised_in_the_stage():
    with pytest.raises(StageError, match="trial 2 met a singular system"):
        workers.forked_map(_failing, [0, 1, 2, 3], 2)


_PROBE = """import os
import pipeline
from pipeline.sim.solver import cholmod_available
from pipeline.sim.shell.workers import _fork_safe
cholmod_available()  # loads CHOLMOD and its OpenMP runtime
print(os.environ["OMP_THREAD_LIMIT"], _fork_safe())
"""


@pytest.mark.parametrize("given, expected", [(None, "1 True"), ("3", "3 False")])
def test_import_pipeline_limits_openmp_teams_unless_told_otherwise(given, expected):
    """A fresh process: `import pipeline` sets OMP_THREAD_LIMIT=1 when it is unset, and the OpenMP
    runtime CHOLMOD loads afterwards reads it, so forking is safe; a limit the user set stays, and
    then the trial workers are not forked (their OpenMP runtime could hang)."""
    import subprocess
    import sys

    from tests.conftest import ROOT

    env = {k: v for k, v in os.environ.items() if k != "OMP_THREAD_LIMIT"}
    if given is not None:
        env["OMP_THREAD_LIMIT"] = given
    out = subprocess.run([sys.executable, "-c", _PROBE], env=env, cwd=ROOT, check=True, capture_output=True,
                         text=True).stdout.strip()
    assert out == expected


def _dying(i: int):
    if i == 1:
        os._exit(9)  # as a worker killed for memory ends
    return i


def test_a_killed_worker_fails_the_stage_instead_of_hanging_it():
    with pytest.raises(StageError, match="a trial-break worker process died.*TEARSHEET_SIM_WORKERS=1"):
        workers.forked_map(_dying, [0, 1, 2, 3], 2)


# A stage with both kinds of child, each printing its pid first: two trial workers computing for a
# minute, and the frame solved ahead, whose large result waits in the pipe for the stage to take it
# (where a Ctrl-C used to interrupt its send with a traceback).
_STAGE = """import os, sys, time
import pipeline
from pipeline.sim.shell import workers
from pipeline.sim.shell.ahead import Ahead

def started():
    os.write(1, f"child {os.getpid()}\\n".encode())  # one write: the children share the pipe

def slow(i):
    started()
    time.sleep(60)
    return i

def large():
    started()
    return b"x" * 50_000_000

ahead = Ahead("key", large)
try:
    workers.forked_map(slow, [0, 1], 2)
except KeyboardInterrupt:
    print("interrupted", flush=True)
    sys.exit(130)
"""


def _alive(pid: int) -> bool:
    """Whether process `pid` exists and is not a zombie (a container's init may not reap orphans)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def _start_stage():
    """The stage above in a session of its own, and its three children's pids once all have started."""
    import subprocess
    import sys

    from tests.conftest import ROOT

    stage = subprocess.Popen([sys.executable, "-c", _STAGE], cwd=ROOT, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, start_new_session=True)
    lines = [stage.stdout.readline() for _ in range(3)]
    if not all(line.startswith("child ") for line in lines):
        stage.kill()
        raise AssertionError(f"the stage did not start its children: {lines} {stage.communicate()[1]}")
    return stage, [int(line.split()[1]) for line in lines]


def _kill(pids: list[int]) -> None:
    """No test leaves a child behind, whatever it found."""
    for pid in pids:
        if _alive(pid):
            os.kill(pid, signal.SIGKILL)


def _gone_within(pids: list[int], seconds: float) -> bool:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if not any(_alive(p) for p in pids):
            return True
        time.sleep(0.05)
    return False


_FORK_AND_PROC = os.path.isdir("/proc/self") and "fork" in __import__("multiprocessing").get_all_start_methods()


@pytest.mark.skipif(not _FORK_AND_PROC, reason="needs fork and /proc")
def test_ctrl_c_stops_the_stages_children_without_a_traceback():
    """Ctrl-C (SIGINT to the whole process group, as a terminal sends it) while the trial workers and
    the frame solved ahead compute: the stage ends within seconds (not after their minute), no child
    prints a traceback, and none is left."""
    stage, children = _start_stage()
    try:
        time.sleep(0.5)  # the frame solved ahead is in its send by now
        os.killpg(stage.pid, signal.SIGINT)
        out, err = stage.communicate(timeout=30)
        assert stage.returncode == 130 and "interrupted" in out
        assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
        assert _gone_within(children, 10.0)
    finally:
        _kill(children)


@pytest.mark.skipif(not __import__("sys").platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_a_killed_stage_leaves_no_child_computing():
    """The stage killed outright (SIGKILL: a farm's scheduler, the OOM killer), so no cleanup of its
    own runs: its children end too (PR_SET_PDEATHSIG), within seconds instead of their minute."""
    stage, children = _start_stage()
    try:
        assert all(_alive(p) for p in children)
        os.kill(stage.pid, signal.SIGKILL)
        stage.wait(timeout=30)
        assert _gone_within(children, 10.0)
    finally:
        _kill(children)
        stage.stdout.close()
        stage.stderr.close()


@pytest.mark.parametrize("refused", [1, 2])
def test_a_refused_fork_leaves_the_work_to_the_stage(monkeypatch, refused):
    """Where the kernel refuses a fork (ENOMEM under strict overcommit, say), at the first worker or
    the second, the stage computes the items itself, the same numbers, and no worker is left."""
    import errno
    import multiprocessing

    real, calls = os.fork, []

    def fork():
        calls.append(1)
        if len(calls) == refused:
            raise OSError(errno.ENOMEM, "Cannot allocate memory")
        return real()

    monkeypatch.setattr(os, "fork", fork)
    items = [np.linspace(0.0, float(i), 1000 + i) for i in range(4)]
    results, forked = workers.forked_map(_heavy, items, 2)
    monkeypatch.setattr(os, "fork", real)
    assert forked is False and len(calls) == refused
    assert results == [(float(np.sum(np.sin(a))), os.getpid()) for a in items]
    assert multiprocessing.active_children() == []


_ITEMS = [np.linspace(0.0, float(i), 500 + i) for i in range(3)]


def _in_a_pool_worker(_):
    results, forked = workers.forked_map(_heavy, _ITEMS, 2)
    return forked, workers.can_fork(2), [value for value, _ in results]


@pytest.mark.skipif("fork" not in __import__("multiprocessing").get_all_start_methods(), reason="no fork here")
def test_a_simulation_in_a_pool_worker_keeps_its_trials_in_that_process():
    """A user's script that runs simulations in a multiprocessing.Pool: its workers are daemonic,
    and Python allows them no children (AssertionError), so there the trials are relaxed, and the
    next frame solved, in the process itself (can_fork is False), with the same numbers."""
    import multiprocessing

    with multiprocessing.get_context("fork").Pool(1) as pool:
        forked, can, values = pool.map(_in_a_pool_worker, [0])[0]
    assert forked is False and can is False
    assert values == [float(np.sum(np.sin(a))) for a in _ITEMS]
    assert workers.can_fork(2) == workers._fork_safe()  # here, in no daemon, only OpenMP decides
