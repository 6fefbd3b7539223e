"""The simulation stage: the one loop over a scene's steps (`simulate`, a generator that the CLI, the
bench, the convergence study and the tests all use) and the step files it writes
(`python -m pipeline simulate SCENE`: OUT/sim/step_NNNN.{ply,cracks.json}, then OUT/sim/.done).

Files follow DESIGN.md's contracts; each record holds the simulation's stage digest (the scene's
sheet, material, loads and simulation sections), which the texture stage checks, and the versions
of tearsheet and the libraries that computed it (pipeline.io.versions).
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

from pipeline.errors import StageError
from pipeline.io.atomic import record_json, remove_stale_temps, write_bytes, write_json
from pipeline.io.layout import Layout, step_name
from pipeline.io.ply import ply_bytes
from pipeline.io.versions import stage_versions, versions_comment
from pipeline.scene import Scene
from pipeline.sim import cracks as crk
from pipeline.sim.sanity import published_problem
from pipeline.sim.simulate import State, StepReport, initial_state, step

STAGE = "simulate"


@dataclass(frozen=True, eq=False)
class Step:
    """One simulated step k (0: the unloaded sheet).

    positions: (n, 3) float64 current positions (m; z = 0 for the paper's mechanics);
    rest: (n, 2) float64 rest positions (m); triangles: (m, 3) int64, counter-clockwise in rest space;
    cracks: the records of the step's cracks JSON (list of dicts, see DESIGN.md);
    seconds: the step's phase timings (s); state, report: the mechanics' full state and what the
    step did (breaks, per-vertex ζ and σ maxima), for inspection."""

    index: int
    state: State
    report: StepReport
    seconds: dict

    @property
    def rest(self) -> np.ndarray:
        return self.state.mesh.rest

    @property
    def triangles(self) -> np.ndarray:
        return self.state.mesh.tris

    @cached_property
    def positions(self) -> np.ndarray:
        pos = self.state.mesh.pos
        return np.column_stack([pos, np.zeros(len(pos))])

    @cached_property
    def cracks(self) -> list[dict]:
        mesh = self.state.mesh
        index = crk.edge_index(mesh) if self.state.cracks else None
        return [crk.crack_record(c, mesh, index) for c in self.state.cracks]


def simulate(scene: Scene, log: Callable[[str], None] = lambda s: None) -> Iterator[Step]:
    """The steps 0 … scene.simulation.steps of `scene`, one at a time (each step needs the one
    before). Loads are snapped and validated before step 0 (SceneError); `log` gets the snap lines.
    A step that cannot be computed or would publish garbage (a singular system, a non-finite value,
    a runaway or inverted sheet: pipeline.sim.sanity) raises StageError "step k/N: ..." instead of
    being yielded, so nothing after the last sane step is ever written."""
    state = initial_state(scene, log)
    zero = np.zeros(state.mesh.n_nodes)
    yield Step(0, state, StepReport(step=0, zeta_max=zero, sigma_max=zero), {})
    steps = scene.simulation.steps
    for k in range(1, steps + 1):
        try:
            with np.errstate(all="ignore"):  # a non-finite result is reported below, as one line
                state, report = step(state, scene, k)
        except StageError as exc:
            raise StageError(f"step {k}/{steps}: {exc}") from None
        problem = published_problem(state.mesh.pos, {"ζ maxima": report.zeta_max, "σ maxima": report.sigma_max})
        if problem:
            raise StageError(f"step {k}/{steps}: {problem}")
        yield Step(k, state, report, report.seconds)


def step_files(scene: Scene, s: Step) -> dict[str, bytes]:
    """The step's PLY and cracks JSON (contract in DESIGN.md), as bytes keyed by file name."""
    mesh = s.state.mesh
    uv = mesh.rest / np.array([scene.sheet.width, scene.sheet.height])
    fields = {
        "x": mesh.pos[:, 0].astype(np.float32), "y": mesh.pos[:, 1].astype(np.float32),
        "z": np.zeros(mesh.n_nodes, dtype=np.float32),
        "u": uv[:, 0].astype(np.float32), "v": uv[:, 1].astype(np.float32),
        "zeta_max": s.report.zeta_max.astype(np.float32), "sigma_max": s.report.sigma_max.astype(np.float32),
    }
    record = {
        "step": s.index,
        "scene_digest": scene.stage_digest(STAGE),
        "sheet": [scene.sheet.width, scene.sheet.height],
        "n_vertices": mesh.n_nodes,
        "cracks": s.cracks,
        "versions": stage_versions(STAGE),
    }
    name = step_name(s.index)
    return {f"{name}.ply": ply_bytes(fields, mesh.tris, versions_comment(STAGE)), f"{name}.cracks.json": record_json(record)}


def write_step(scene: Scene, s: Step, out: str | Path) -> list[Path]:
    """Write step `s`'s files into OUT/sim/ (each atomically); returns their paths."""
    sim_dir = Layout(out).sim_dir
    paths = []
    for fname, data in step_files(scene, s).items():
        write_bytes(sim_dir / fname, data)
        paths.append(sim_dir / fname)
    return paths


def _step_line(s: Step, steps: int, seconds: float) -> str:
    report, mesh = s.report, s.state.mesh
    b = report.broken
    what = f"broke node {b.node} (ζ = {b.eigenvalue:.4g} N, crack {report.crack_id})" if b else "no break"
    if len(report.breaks) > 1:
        what = (f"broke {len(report.breaks)} nodes " + ", ".join(
            f"{x.node} (ζ = {x.eigenvalue:.4g} N, crack {c})" for x, c in zip(report.breaks, report.crack_ids)))
    extra = f", holding {report.held_pieces} loose piece(s)" if report.held_pieces else ""
    extra += f", ignoring {report.ignored_forces} force(s) on them" if report.ignored_forces else ""
    return f"step {s.index}/{steps}: {mesh.n_nodes} nodes, {mesh.n_tris} triangles, {what}{extra}, {seconds:.3f} s"


def _remove_steps_after(layout: Layout, last: int) -> None:
    for stale in layout.step_files():
        if layout.step_of(stale) > last:
            stale.unlink()


def run(scene: Scene, out: str | Path, log: Callable[[str], None] = print) -> State:
    """Simulate all steps of `scene` into OUT/sim/ and write OUT/sim/.done last; step files of
    higher step numbers left by an earlier, longer run are removed. Returns the last state.
    A step that is not sane (StageError from `simulate`) stops the run: the steps before it stay,
    later step files of an earlier run are removed, and no .done is written."""
    layout = Layout(out)
    steps = scene.simulation.steps
    loop = simulate(scene, log)
    t0 = time.perf_counter()
    s = next(loop)  # validates the loads before anything is touched
    remove_stale_temps(layout.sim_dir)  # what a killed run left (writers that are gone), not a live run's
    layout.sim_done.unlink(missing_ok=True)
    log(f"step 0/{steps}: {s.state.mesh.n_nodes} nodes, {s.state.mesh.n_tris} triangles (unloaded sheet)")
    while True:
        write_step(scene, s, out)
        if s.index > 0:
            log(_step_line(s, steps, time.perf_counter() - t0))
        t0 = time.perf_counter()
        try:
            s = next(loop)
        except StopIteration:
            break
        except StageError:
            _remove_steps_after(layout, s.index)  # an earlier run's later steps must not pass for this run's
            raise
    _remove_steps_after(layout, steps)
    write_json(layout.sim_done, {"steps": steps, "scene_digest": scene.stage_digest(STAGE),
                                 "versions": stage_versions(STAGE)})
    return s.state
