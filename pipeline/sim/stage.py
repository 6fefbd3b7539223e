"""The simulation stage: the one loop over a scene's steps (`simulate`, a generator that the CLI, the
bench, the convergence study and the tests all use) and the step files it writes
(`python -m pipeline simulate SCENE`: OUT/sim/step_NNNN.{ply,cracks.json,json}, then OUT/sim/.done).

The two mechanics are peers behind one interface: a module with `initial_state(scene, log)`,
`step(state, scene, k) -> (state, StepReport)` and `published_problem(state, report)`:
pipeline.sim.simulate (the paper's, `[simulation] mechanics = "paper"`) and
pipeline.sim.shell.mechanics (`"shell"`). Their states both have `mesh` (the rest-space mesh the
remesher cuts), `cracks` and `positions` (n, 3).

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
from pipeline.geometry import vertex_normals
from pipeline.io.versions import stage_versions, versions_comment
from pipeline.scene import Scene
from pipeline.sim import cracks as crk
from pipeline.sim import simulate as paper
from pipeline.sim.simulate import StepReport
from pipeline.sim.solver import one_blas_thread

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
    state: object  # the mechanics' state: pipeline.sim.simulate.State or pipeline.sim.shell.mechanics.ShellState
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
        return self.state.positions

    @cached_property
    def cracks(self) -> list[dict]:
        mesh = self.state.mesh
        index = crk.edge_index(mesh) if self.state.cracks else None
        return [crk.crack_record(c, mesh, index) for c in self.state.cracks]


def mechanics(scene: Scene):
    """The module of the scene's mechanics (see the module docstring)."""
    if scene.simulation.mechanics == "shell":
        from pipeline.sim.shell import mechanics as shell

        return shell
    return paper


def simulate(scene: Scene, log: Callable[[str], None] = lambda s: None) -> Iterator[Step]:
    """The steps 0 … scene.simulation.steps of `scene`, one at a time (each step needs the one
    before). Loads are snapped and validated before step 0 (SceneError); `log` gets the snap lines.
    A step that cannot be computed or would publish garbage (a singular system, a non-finite value,
    a runaway or inverted sheet: pipeline.sim.sanity) raises StageError "step k/N: ..." instead of
    being yielded, so nothing after the last sane step is ever written."""
    mech = mechanics(scene)
    with one_blas_thread():
        state = mech.initial_state(scene, log)
    yield Step(0, state, mech.initial_report(state), {})
    steps = scene.simulation.steps
    for k in range(1, steps + 1):
        try:
            # one BLAS thread: the same bytes on any machine (pipeline.sim.solver.one_blas_thread)
            with np.errstate(all="ignore"), one_blas_thread():  # a non-finite result is reported below
                state, report = mech.step(state, scene, k)
        except StageError as exc:
            raise StageError(f"step {k}/{steps}: {exc}") from None
        problem = mech.published_problem(state, report)
        if problem:
            raise StageError(f"step {k}/{steps}: {problem}")
        yield Step(k, state, report, report.seconds)


def step_files(scene: Scene, s: Step) -> dict[str, bytes]:
    """The step's PLY and cracks JSON (contract in DESIGN.md), as bytes keyed by file name."""
    mesh = s.state.mesh
    uv = mesh.rest / np.array([scene.sheet.width, scene.sheet.height])
    x = s.positions
    fields = {"x": x[:, 0].astype(np.float32), "y": x[:, 1].astype(np.float32), "z": x[:, 2].astype(np.float32)}
    if scene.simulation.mechanics == "shell":  # the paper's sheet is flat: its files keep their bytes
        nrm = vertex_normals(x, mesh.tris).astype(np.float32)
        fields.update({"nx": nrm[:, 0], "ny": nrm[:, 1], "nz": nrm[:, 2]})
    fields.update({
        "u": uv[:, 0].astype(np.float32), "v": uv[:, 1].astype(np.float32),
        "zeta_max": s.report.zeta_max.astype(np.float32), "sigma_max": s.report.sigma_max.astype(np.float32),
    })
    cracks = {
        "step": s.index,
        "scene_digest": scene.stage_digest(STAGE),
        "sheet": [scene.sheet.width, scene.sheet.height],
        "n_vertices": mesh.n_nodes,
        "cracks": s.cracks,
        "versions": stage_versions(STAGE),
    }
    name = step_name(s.index)
    return {f"{name}.ply": ply_bytes(fields, mesh.tris, versions_comment(STAGE)),
            f"{name}.cracks.json": record_json(cracks), f"{name}.json": record_json(step_record(scene, s))}


def step_record(scene: Scene, s: Step) -> dict:
    """The step record (DESIGN.md): per load its reaction (N, the force the support exerts on the
    sheet; for a force load the force applied), the energies (J) and the Newton iterations and final
    residual of every substep (empty for the paper's linear solve). A shell scene with a ground or
    contact also records the barrier energy ("contact") and, with a ground, its reaction; one with
    spring grips their energy ("springs"); one with `fracture_energy` every trial break ("tear": node,
    crack length added (m), energy released and needed (J), kept, relaxation iterations)."""
    sim = scene.simulation
    r = s.report
    shell = sim.mechanics == "shell"
    contact = shell and (sim.ground is not None or sim.contact)
    springs = shell and any(g.stiffness is not None for g in scene.loads.grip)
    keys = ("membrane", "bending", "kinetic", "gravity") + (("contact",) if contact else ()) + (("springs",) if springs else ())
    energy = {k: float(r.energy.get(k, 0.0)) for k in keys}
    record = {"step": s.index, "scene_digest": scene.stage_digest(STAGE), "mechanics": sim.mechanics}
    if sim.mechanics == "shell":
        record["time"] = s.index * sim.time_step if sim.integrator != "static" else None
    record.update({"loads": list(r.loads) if r.loads else zero_loads(scene), "energy": energy,
                   "newton": list(r.newton)})
    if shell and scene.material.fracture_energy is not None:
        record["tear"] = list(r.tear)
    record["versions"] = stage_versions(STAGE)
    return record


def _has_ground(scene: Scene) -> bool:
    return scene.simulation.mechanics == "shell" and scene.simulation.ground is not None


def zero_loads(scene: Scene) -> list[dict]:
    """The step record's loads of the unloaded sheet (step 0): every reaction 0 (the ground's too)."""
    kinds = (("fixed", scene.loads.fixed), ("grip", scene.loads.grip), ("force", scene.loads.force),
             ("ground", (None,) if _has_ground(scene) else ()))
    return [{"kind": kind, "index": i, "reaction": [0.0, 0.0, 0.0]} for kind, entries in kinds for i in range(len(entries))]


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
    if report.newton:
        its = sum(n["iterations"] for n in report.newton)
        extra += f", Newton {its} iteration(s) in {len(report.newton)} substep(s)"
        stuck = [i for i, n in enumerate(report.newton) if not n["converged"]]
        if stuck:
            extra += (f", NOT CONVERGED in {len(stuck)} substep(s) (largest final residual "
                      f"{max(report.newton[i]['residual'] for i in stuck):.3g}; raise newton_iterations or substeps)")
    return f"step {s.index}/{steps}: {mesh.n_nodes} nodes, {mesh.n_tris} triangles, {what}{extra}, {seconds:.3f} s"


def _remove_steps_after(layout: Layout, last: int) -> None:
    for stale in layout.step_files():
        if layout.step_of(stale) > last:
            stale.unlink()


def run(scene: Scene, out: str | Path, log: Callable[[str], None] = print):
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
    lo, hi = s.positions.min(axis=0), s.positions.max(axis=0)
    while True:
        write_step(scene, s, out)
        lo, hi = np.minimum(lo, s.positions.min(axis=0)), np.maximum(hi, s.positions.max(axis=0))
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
    done = {"steps": steps, "scene_digest": scene.stage_digest(STAGE), "versions": stage_versions(STAGE)}
    if scene.simulation.mechanics == "shell":  # the whole shot's box, which the render's default camera frames
        done["bounds"] = [[float(v) for v in lo], [float(v) for v in hi]]
    write_json(layout.sim_done, done)
    return s.state
