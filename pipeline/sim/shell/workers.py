"""The tear loop's trial relaxations on several cores (`[material] fracture_energy`): each trial
break is a cut sheet relaxed by Newton on its own (pipeline.sim.shell.mechanics._best_trial), so
the trials of a round run in forked worker processes, one trial per task, and come back as arrays.

Same bytes whatever the number of workers: a worker is a fork of the stage at the round's start and
runs the same single-threaded code on the same numbers as the serial loop (CHOLMOD's BLAS on one
thread, ipctk on one thread); only the caches differ (a worker's CHOLMOD analyses and cut sheets die
with it; their nested-dissection permutations come back, and the stage analyses recurring trials'
patterns again for the rounds after, `mechanics._prime_recurring`), and every cache hands back
what a fresh computation gives. Tested in tests/sim/shell/test_tearing.py (one worker against two).

Workers (pipeline.cores.worker_count): the environment variable TEARSHEET_SIM_WORKERS (an integer ≥
1), else the cores this process may run on (`os.sched_getaffinity`: a SLURM task's allocation, not
the machine's), at most MAX_WORKERS. One worker, a single trial, a platform without fork or a
daemonic process (a multiprocessing.Pool worker: Python allows it no children) runs the trials in
this process, and so does a process whose OpenMP runtime may run teams of more than one thread
(`_fork_safe`: `import pipeline` sets OMP_THREAD_LIMIT=1 unless it is set, which holds only where no
OpenMP runtime was loaded before): CHOLMOD's supernodal factor runs OpenMP teams of its own size,
and a fork of a process whose runtime ran one hangs at the worker's first team (measured: every
time, at 10k triangles). A worker's error is raised in the stage; a worker that dies (killed for
memory, say) fails the stage with a StageError instead of leaving it waiting; a fork the kernel
refuses (OSError) leaves the round's trials to the stage's own process.

Every process the stage forks (a worker here, the frame solved ahead in pipeline.sim.shell.ahead)
starts with `quiet_child`: Ctrl-C is the stage's to handle (a terminal sends SIGINT to the whole
process group; the stage stops its children and the command line says "interrupted", with no
traceback from a child), and a child ends when the stage ends, however it ends (killed by a farm's
scheduler or the OOM killer), instead of computing on for nobody.
"""
from __future__ import annotations

import ctypes
import multiprocessing
import os
import signal
from typing import Callable, Sequence

from pipeline.cores import WORKERS_ENV_VAR
from pipeline.errors import StageError

_TASK: tuple | None = None  # (function, items) of the running `forked_map`, inherited by its workers

PR_SET_PDEATHSIG = 1  # <linux/prctl.h>: a signal for this process when the thread that forked it ends


def quiet_child(parent: int) -> None:
    """The first thing a process forked by the stage (pid `parent`) does: it ignores SIGINT (the
    stage stops it: `forked_map`, `Ahead`), and asks Linux for SIGTERM when the stage ends
    (PR_SET_PDEATHSIG), so a stage that is killed leaves no child computing; where the stage has
    already ended, it exits. (Linux signals the end of the forking thread: a frame solved ahead for
    a generator that another thread goes on iterating is then stopped, and its step solves the
    substeps itself.) Elsewhere than Linux only the first holds (a stage that exits normally stops
    its children)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        ctypes.CDLL(None).prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    except (OSError, AttributeError):  # no prctl (not Linux)
        pass
    if os.getppid() != parent:  # the stage ended before the request
        os._exit(0)


def _terminate(pool, join: bool = False) -> None:
    """Stops the pool's worker processes where they are (the pool then finds them dead and shuts
    down without waiting for their trials); join: and waits for them (where the pool does not)."""
    for process in list((getattr(pool, "_processes", None) or {}).values()):
        if process.is_alive():
            process.terminate()
        if join:
            process.join()


def _fork_safe() -> bool:
    """True when every OpenMP runtime loaded in this process is limited to one thread per team
    (omp_get_thread_limit), so that none has threads a fork would lose."""
    from pipeline.sim.solver import threadpool_controller

    for lib in threadpool_controller().select(user_api="openmp").lib_controllers:
        try:
            limit = ctypes.CDLL(lib.filepath).omp_get_thread_limit()
        except (OSError, AttributeError):
            return False
        if limit != 1:
            return False
    return True


def can_fork(workers: int) -> bool:
    """Whether work goes to forked processes with `workers` workers: more than one, fork available,
    this process not a daemon (a multiprocessing.Pool worker, say, running a simulation of a user's
    script: Python refuses it children) and the OpenMP runtimes fork-safe (`_fork_safe`)."""
    return (workers > 1 and "fork" in multiprocessing.get_all_start_methods()
            and not multiprocessing.current_process().daemon and _fork_safe())


def _run(i: int):
    fn, items = _TASK
    return fn(items[i])


def forked_map(fn: Callable, items: Sequence, workers: int) -> tuple[list, bool]:
    """([fn(item) for item in items] in order, whether worker processes computed them): with
    `workers` > 1 and more than one item, in min(workers, len(items)) forked processes (fn and the
    items reach them by the fork, only the results are pickled back); where no process can be forked
    (OSError: the kernel refuses the memory, say), in this process, the same numbers."""
    from concurrent.futures import ProcessPoolExecutor
    from concurrent.futures.process import BrokenProcessPool

    global _TASK
    if len(items) <= 1 or not can_fork(workers):
        return [fn(item) for item in items], False
    _TASK = (fn, items)
    pool = ProcessPoolExecutor(min(workers, len(items)), mp_context=multiprocessing.get_context("fork"),
                               initializer=quiet_child, initargs=(os.getpid(),))
    try:
        try:
            results = pool.map(_run, range(len(items)))  # submits every item: the workers fork here
        except OSError:  # no process to be had (fork refused for memory, say): computed here instead
            _terminate(pool, join=True)  # those already forked (the pool has not started managing them)
            return [fn(item) for item in items], False
        return list(results), True
    except BrokenProcessPool:  # a worker was killed (by the kernel's OOM killer, say): no hang
        raise StageError(f"a trial-break worker process died (killed, perhaps for memory); rerun with "
                         f"{WORKERS_ENV_VAR}=1 to relax the trials in the stage's own process") from None
    except BaseException:  # Ctrl-C, or one worker's error: the others' trials are not wanted
        _terminate(pool)
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
        _TASK = None
