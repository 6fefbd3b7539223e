"""Memory budget: an upper estimate of the memory each stage needs, computed from the scene alone,
so that a scene whose stage would grow to many GB is refused at parse time in one line (naming the
keys to change) instead of dying with MemoryError minutes later.

The budget is TEARSHEET_MEMORY_BUDGET (MiB) from the environment, default DEFAULT_BUDGET_MIB
(8 GiB). The estimates (bytes; measured on this project's build machine, peak RSS or tracemalloc,
see the constants) are deliberately generous: they guard against absurd settings, they do not
predict a run's footprint to the megabyte.
"""
from __future__ import annotations

import importlib.util
import math
import os
from dataclasses import dataclass
from typing import Any, Mapping

from pipeline.cores import worker_count
from pipeline.sheetgrid import grid_shape

BUDGET_ENV_VAR = "TEARSHEET_MEMORY_BUDGET"
DEFAULT_BUDGET_MIB = 8192
MIB = 2 ** 20

# Simulation: peak RSS of the step loop (CHOLMOD factor included) per node of the sheet, measured
# over 2 steps of the default set-up: 5.9 kB/node at 14k nodes, 5.6 kB at 101k, 5.8 kB at 399k
# (the nested-dissection factor's fill grows slowly with n); 7 kB bounds it up to 10M nodes.
SIM_BYTES_PER_NODE = 7000
# Shell mechanics (`[simulation] mechanics = "shell"`): peak RSS of the step loop per node, 10–30x
# the paper's (21-dof elements with their Hessians, a factor whose bending stencils couple second
# rings): the drape 69 kB/node at 5.1k nodes, 83 kB at 16k (the factor's fill grows with the sheet);
# 120 kB leaves room up to the 50k nodes of `make bench`'s largest drape.
SHELL_BYTES_PER_NODE = 120_000
# ... plus, with `[material] fracture_energy`, the trial breaks' sheets and the kept cut sheets
# (pipeline.sim.shell.mechanics.Rebuilds): hand_tear with contact 116 kB/node in all at 1.1k nodes,
# 209 kB at 4.8k, 200 kB at 9.8k.
SHELL_TEARING_BYTES_PER_NODE = 150_000
# ... plus, per trial worker beyond the first (pipeline.cores.worker_count: TEARSHEET_SIM_WORKERS or
# the cores, at most MAX_WORKERS), a worker's own Hessians, factors and copied pages:
# hand_tear with contact at 4.9k nodes, the stage and its two workers 1.55 GB in all (their
# proportional set sizes summed), against 1.20 GB peak on one: 71 kB per node for the second worker,
# which the figures above, with their margin (200–209 kB measured against 270), mostly cover.
SHELL_WORKER_BYTES_PER_NODE = 40_000
# The process that solves the next frame's substeps during the tear loop (pipeline.sim.shell.ahead,
# with two or more workers) runs only where the estimate with it fits the budget (`solves_ahead`):
# it is an optimization, so a sheet is not refused for it. hand_tear on two workers, proportional
# set sizes summed (sampled every 0.1 s) without and with it: with contact at 5.2k nodes 1563 and
# 1823 MB, 50 kB per node; without contact at 25k nodes 6435 and 7305 MB, 35 kB per node.
SHELL_AHEAD_BYTES_PER_NODE = 50_000
# Interpreter, numpy, scipy, CHOLMOD and shapely loaded: about 80 MiB (150 MiB with Mitsuba).
STAGE_BASE_BYTES = 160 * MIB
# ... plus, for the shell where numba is installed, numba, llvmlite and the compiled element pass
# (pipeline.sim.shell.kernels): peak RSS +68 MiB where they load from numba's cache, +123 MiB where
# they compile (a fresh checkout's first run).
SHELL_KERNELS_BYTES = 128 * MIB
# Texture: tracemalloc peak of a texture set per texel of its crack grids (both sides together):
# 20.5 B at 0.74 Mtexel, 18.2 B at 18.5 Mtexel; 32 B leaves room for the EXR encoder's buffers.
TEXTURE_BYTES_PER_TEXEL = 32
# The texture stage also holds the step mesh and the trimmed sheet (shapely): per node of the sheet.
TEXTURE_BYTES_PER_NODE = 2000
# Cracks of one step together are assumed at most as long as the sheet's perimeter plus two of its
# diagonals (a tear across, one along each edge and a branch); longer tears are not refused.
CRACK_LENGTH_PERIMETERS = 1.0
CRACK_LENGTH_DIAGONALS = 2.0
# Render: Mitsuba's llvm wavefront is one lane per pixel (the spp loop runs inside the kernel):
# peak RSS grew 87 B per pixel from 64x48 to 1280x960 at 16 spp and did not grow from 16 to 64 spp;
# 128 B per pixel, plus 32 B for the float64 accumulator of a frame rendered in passes.
RENDER_BYTES_PER_PIXEL = 160


@dataclass(frozen=True)
class Estimate:
    """A stage's estimated peak memory (bytes) and the scene keys that drive it."""

    stage: str
    bytes: int
    keys: tuple[str, ...]  # the keys that drive it, e.g. ("texture.texel_size", "texture.fringe_width")
    what: str  # e.g. "12.3 Gtexel"


def budget_bytes(env: Mapping[str, str] | None = None) -> int:
    """The memory budget in bytes: TEARSHEET_MEMORY_BUDGET (MiB, > 0) or the default 8 GiB.
    Raises ValueError (one line) on a value that is not a positive number."""
    env = os.environ if env is None else env
    raw = env.get(BUDGET_ENV_VAR, "").strip()
    if not raw:
        return DEFAULT_BUDGET_MIB * MIB
    try:
        mib = float(raw)
    except ValueError:
        mib = float("nan")
    if not (math.isfinite(mib) and mib > 0):
        raise ValueError(f"environment variable {BUDGET_ENV_VAR}={raw!r}, expected a memory budget in MiB (> 0)")
    return int(mib * MIB)


def sheet_nodes(sheet: Any) -> int:
    """Nodes of the initial mesh: (nx + 1)(ny + 1) for its grid shape (a jittered mesh has the same)."""
    nx, ny = grid_shape(sheet.width, sheet.height, sheet.resolution)
    return (nx + 1) * (ny + 1)


def simulation_estimate(scene: Any) -> Estimate:
    nodes = sheet_nodes(scene.sheet)
    what = f"{nodes:,} nodes".replace(",", " ")
    if scene.simulation.mechanics != "shell":
        return Estimate("simulate", STAGE_BASE_BYTES + SIM_BYTES_PER_NODE * nodes, ("sheet.resolution",), what)
    per_node, keys = SHELL_BYTES_PER_NODE, ("sheet.resolution", "simulation.mechanics")
    base = STAGE_BASE_BYTES + (SHELL_KERNELS_BYTES if importlib.util.find_spec("numba") is not None else 0)
    if scene.material.fracture_energy is not None:
        workers = worker_count()
        per_node, keys = (per_node + SHELL_TEARING_BYTES_PER_NODE + (workers - 1) * SHELL_WORKER_BYTES_PER_NODE,
                          keys + ("material.fracture_energy",))
        if workers > 1:
            what += f", {workers} trial workers (TEARSHEET_SIM_WORKERS)"
    return Estimate("simulate", base + per_node * nodes, keys, what)


def solves_ahead(scene: Any, env: Mapping[str, str] | None = None) -> bool:
    """Whether the next frame's substeps may be solved ahead (pipeline.sim.shell.ahead) within the
    budget: the simulation's estimate plus SHELL_AHEAD_BYTES_PER_NODE a node fits it."""
    extra = SHELL_AHEAD_BYTES_PER_NODE * sheet_nodes(scene.sheet)
    return simulation_estimate(scene).bytes + extra <= budget_bytes(env)


def crack_length_bound(sheet: Any) -> float:
    """Upper bound (m) of the total length of one step's cracks: perimeter + 2 diagonals."""
    return (CRACK_LENGTH_PERIMETERS * 2 * (sheet.width + sheet.height)
            + CRACK_LENGTH_DIAGONALS * math.hypot(sheet.width, sheet.height))


def texture_texels(scene: Any) -> float:
    """Upper bound of a step's crack-grid texels: (crack length / texel) × (fringe / texel), as a
    float (absurd settings give numbers far beyond int64)."""
    tex = scene.texture
    along = crack_length_bound(scene.sheet) / tex.texel_size
    across = max(round(tex.fringe_width / tex.texel_size), 1)
    return along * across


def texture_estimate(scene: Any) -> Estimate:
    texels = texture_texels(scene)
    nbytes = STAGE_BASE_BYTES + TEXTURE_BYTES_PER_NODE * sheet_nodes(scene.sheet) + TEXTURE_BYTES_PER_TEXEL * texels
    keys = ("texture.texel_size", "texture.fringe_width", "sheet.width", "sheet.height")  # crack length ∝ sheet size
    return Estimate("texture", int(min(nbytes, 2 ** 62)), keys, f"{texels / 1e6:.3g} Mtexel")


def render_estimate(scene: Any) -> Estimate:
    pixels = scene.render.width * scene.render.height
    return Estimate("render", STAGE_BASE_BYTES + RENDER_BYTES_PER_PIXEL * pixels,
                    ("render.width", "render.height"), f"{scene.render.width}x{scene.render.height} px")


def estimates(scene: Any) -> tuple[Estimate, ...]:
    return simulation_estimate(scene), texture_estimate(scene), render_estimate(scene)


def _size(nbytes: float) -> str:
    if nbytes >= 2 ** 40 * 1024:
        return f"{nbytes / 2 ** 50:.3g} PiB"
    if nbytes >= 2 ** 30:
        return f"{nbytes / 2 ** 30:.3g} GiB"
    return f"{nbytes / MIB:.0f} MiB"


def _value(scene: Any, key: str) -> str:
    section, name = key.split(".")
    from pipeline.scene import toml_value  # here: the scene parser calls this module while it loads

    return toml_value(getattr(getattr(scene, section), name))  # as the scene file writes it


def over_budget(scene: Any, env: Mapping[str, str] | None = None) -> str | None:
    """None when every stage's estimate fits the budget, else one line naming the stage, the keys,
    the estimate and how to raise the budget (the first stage that does not fit)."""
    budget = budget_bytes(env)
    for e in estimates(scene):
        if e.bytes > budget:
            keys = ", ".join(f"[{k.split('.')[0]}].{k.split('.')[1]} = {_value(scene, k)}" for k in e.keys)
            return (f"{keys}: the {e.stage} stage would need about {_size(e.bytes)} ({e.what}), over the "
                    f"memory budget of {_size(budget)} (raise it with the environment variable "
                    f"{BUDGET_ENV_VAR}, in MiB)")
    return None
