"""The next frame's substeps solved ahead, in a forked process, while this frame's tear loop runs
(`[material] fracture_energy`, shell).

A frame's tear loop relaxes its trial breaks on the trial workers (pipeline.sim.shell.workers),
and most frames keep none: the sheet the next frame starts from is then the one the substeps
left, known before the tear loop starts. So the step forks one more process at the tear loop's
start that solves the next frame's substeps from that sheet (`mechanics._solve_frame`, the serial
code on the same numbers) while the tear loop runs; the next step takes its result where the
frame kept no break and its state is the one assumed (every field compared), and otherwise
stops the process and solves the substeps itself. Nothing but time changes: the same bytes with
and without (tests/sim/shell/test_tearing.py). The process is a fork, so the state reaches it
without a copy and only the result (arrays and the step record's parts) is pickled back.

Only where the trial workers run in processes (pipeline.sim.shell.workers: two or more workers,
fork available, OpenMP limited to one thread per team): with one worker (TEARSHEET_SIM_WORKERS=1)
everything runs in the stage's process, one step after the other.
"""
from __future__ import annotations

import multiprocessing
import os
import weakref
from typing import Callable

from pipeline.sim.shell.workers import quiet_child


# The process runs at the lowest priority, so that it takes the cores the tear loop leaves idle
# (between its rounds, in its serial parts, while one worker waits for the other) rather than sharing
# them with the trial workers; once the next step waits for it, it has a core to itself.
NICENESS = 19


def _solve_and_send(conn, fn: Callable[[], object], parent: int) -> None:
    """The forked process (of the stage, pid `parent`): fn()'s result sent back, or None where it
    raised (the step then solves its substeps itself, and meets the error there). Ctrl-C is the
    stage's, and the process ends with the stage (workers.quiet_child)."""
    quiet_child(parent)
    os.nice(NICENESS)
    try:
        result = fn()
    except BaseException:  # noqa: BLE001 - any failure: the stage computes it again and reports it
        result = None
    try:
        conn.send(result)
    finally:
        conn.close()


def _stop(process, conn) -> None:
    if process.is_alive():
        process.terminate()
    process.join()
    conn.close()


class Ahead:
    """fn() computing in a process forked here (OSError where none can be had), its result for `key`
    taken by `take`, or the process stopped by `cancel` (or when the Ahead is dropped: a generator
    left unfinished leaves no process behind)."""

    def __init__(self, key: object, fn: Callable[[], object]):
        ctx = multiprocessing.get_context("fork")
        self._conn, send = ctx.Pipe(duplex=False)
        self._process = ctx.Process(target=_solve_and_send, args=(send, fn, os.getpid()),
                                    daemon=True)
        self._process.start()
        send.close()  # the child holds the writing end: a child that dies gives EOF, not a hang
        self.key = key
        self._stopper = weakref.finalize(self, _stop, self._process, self._conn)

    def take(self):
        """fn()'s result (waits for it), or None where fn raised or the process died."""
        try:
            result = self._conn.recv()
        except Exception:  # noqa: BLE001 - died (EOF), or a result that does not load: solved again
            result = None
        self._stopper()
        return result

    def cancel(self) -> None:
        """Stops the process (its result is not wanted)."""
        self._stopper()
