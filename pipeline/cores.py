"""How many cores a stage may use, read from the environment alone, so that the memory budget
(pipeline.budget, which every stage reads when it loads a scene) can count the simulation's trial
workers (pipeline.sim.shell.workers) without importing the simulation.
"""
from __future__ import annotations

import os

from pipeline.errors import StageError

WORKERS_ENV_VAR = "TEARSHEET_SIM_WORKERS"
# At most this many trials relax side by side, whatever the cores (a round tries about five breaks;
# the memory budget counts each worker, pipeline.budget.SHELL_WORKER_BYTES_PER_NODE).
MAX_WORKERS = 8


def worker_count() -> int:
    """The trial workers: TEARSHEET_SIM_WORKERS, else this process's cores; at most MAX_WORKERS."""
    raw = os.environ.get(WORKERS_ENV_VAR, "").strip()
    if raw:
        try:
            n = int(raw)
        except ValueError:
            n = 0
        if n < 1:
            raise StageError(f"environment variable {WORKERS_ENV_VAR}={raw!r}, expected an integer ≥ 1 (the "
                             "simulation's worker processes for trial breaks)")
        return min(n, MAX_WORKERS)
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    return max(1, min(cores, MAX_WORKERS))
