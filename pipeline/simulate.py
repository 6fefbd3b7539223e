"""The simulation stage: the paper's step loop (§2, Fig. 1a) and its per-step output files.

Per step: solve F = K u on the current geometry with the fixed nodes held (Dirichlet) and the forces
applied (Neumann); move every node by u for good (the paper's plastic update); split the element
stress into tension and compression; build the separation tensor of every node; break the node
with the largest eigenvalue above τ and remesh locally; write the step.

Pieces that a crack cuts off with fewer than two fixed points (distinct rest points) would make K
singular (rigid motion): they are held where they are (u = 0 on all their nodes) and the step
log says so. Forces on such pieces are ignored. A fixed node that is duplicated stays fixed in both
copies (the grip holds the paper on both sides of the tear); a force stays on the original node.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

import numpy as np

from . import cracks as crk
from .fem import element_stress, stiffness_matrix
from .solver import SolverCache, solve
from .fileio import write_bytes, write_json
from .fracture import (Break, nodal_forces, principal_max, select_break, separation_tensor, split_stress,
                       symmetric_eigen)
from .mesh import Mesh, components, grid_mesh, jittered_mesh, nearest_node, signed_areas
from .plyio import ply_bytes
from .remesh import break_node, extend_by_parents
from .scene import Scene


@dataclass(frozen=True, eq=False)
class State:
    """Everything the next step needs. fixed: (n,) bool; force_nodes: (k,) int; forces: (k, 2) N."""

    mesh: Mesh
    fixed: np.ndarray
    force_nodes: np.ndarray
    forces: np.ndarray
    cracks: tuple[crk.Crack, ...] = ()
    held: np.ndarray | None = None  # (n,) bool: nodes of loose pieces (derived; None = recompute)
    held_pieces: int = 0
    solver_cache: SolverCache | None = None  # the previous step's factorization and solution

    def with_held(self) -> "State":
        """This state with `held` computed for its topology (pieces change only when a node breaks)."""
        if self.held is not None:
            return self
        held, count = held_nodes(self.mesh, self.fixed)
        return replace(self, held=held, held_pieces=count)


@dataclass(frozen=True, eq=False)
class StepReport:
    """What one step did, for the log and the step file. zeta_max, sigma_max: (n,) per vertex."""

    step: int
    zeta_max: np.ndarray
    sigma_max: np.ndarray
    broken: Break | None = None
    crack_id: int | None = None
    held_pieces: int = 0
    ignored_forces: int = 0
    seconds: dict = field(default_factory=dict)


def initial_mesh(scene: Scene) -> Mesh:
    """The unloaded sheet mesh of the scene (seeded for "jittered")."""
    sh = scene.sheet
    if sh.mesh == "grid":
        return grid_mesh(sh.width, sh.height, sh.resolution)
    rng = np.random.default_rng(scene.simulation.seed)
    return jittered_mesh(sh.width, sh.height, sh.resolution, sh.jitter, rng)


def initial_state(scene: Scene, log: Callable[[str], None] = lambda s: None) -> State:
    """Mesh and snapped loads; raises SceneError for loads that cannot be applied."""
    mesh = initial_mesh(scene)
    fixed = np.zeros(mesh.n_nodes, dtype=bool)
    for fp in scene.loads.fixed:
        i, dist = nearest_node(mesh.rest, fp.at)
        log(f"{fp.key}.at snapped to node {i} at {tuple(np.round(mesh.rest[i], 6))} m ({dist * 1e3:.3g} mm away)")
        fixed[i] = True
    if fixed.sum() < 2:
        raise scene.error("[[loads.fixed]]", "all fixed points snap to the same node; expected at least 2 "
                          "distinct nodes to remove the sheet's rigid motion (move them apart or refine the mesh)")
    nodes, forces = [], []
    for fp in scene.loads.force:
        i, dist = nearest_node(mesh.rest, fp.at)
        log(f"{fp.key}.at snapped to node {i} at {tuple(np.round(mesh.rest[i], 6))} m ({dist * 1e3:.3g} mm away)")
        if fixed[i]:
            raise scene.error(f"{fp.key}.at", f"snaps to node {i}, which is fixed; expected a free node "
                              "(a force on a fixed node does nothing)")
        nodes.append(i)
        forces.append(fp.force)
    return State(mesh=mesh, fixed=fixed, force_nodes=np.array(nodes, dtype=np.int64),
                 forces=np.array(forces, dtype=np.float64).reshape(-1, 2))


def held_nodes(mesh: Mesh, fixed: np.ndarray) -> tuple[np.ndarray, int]:
    """(n,) bool mask of the nodes in pieces with fewer than two distinct fixed rest points, and the
    number of such pieces."""
    count, label = components(mesh.n_nodes, mesh.tris)
    anchors = np.unique(np.column_stack([label[fixed], mesh.origin[fixed]]), axis=0)
    per_piece = np.bincount(anchors[:, 0], minlength=count)
    held_piece = per_piece < 2
    used = np.zeros(count, dtype=bool)
    used[label[np.unique(mesh.tris)]] = True
    return held_piece[label], int((held_piece & used).sum())


def nodal_average(tris: np.ndarray, values: np.ndarray, weights: np.ndarray, n_nodes: int) -> np.ndarray:
    """Weighted average onto nodes of per-element (m,) values with (m,) weights; 0 where no element."""
    idx = tris.ravel()
    w = np.repeat(weights, 3)
    num = np.bincount(idx, weights=np.repeat(values, 3) * w, minlength=n_nodes)
    den = np.bincount(idx, weights=w, minlength=n_nodes)
    return np.divide(num, den, out=np.zeros(n_nodes), where=den > 0)


def step(state: State, scene: Scene, k: int) -> tuple[State, StepReport]:
    """One simulation step k ≥ 1 (pure: returns the new state and what happened)."""
    mat = scene.material
    t0 = time.perf_counter()
    state = state.with_held()
    mesh, n, held, n_held = state.mesh, state.mesh.n_nodes, state.held, state.held_pieces
    K = stiffness_matrix(mesh.pos, mesh.tris, mat.model, mat.youngs_modulus, mat.poisson_ratio, mat.thickness)
    f = np.zeros(2 * n)
    active = ~held[state.force_nodes]
    np.add.at(f, 2 * state.force_nodes[active], state.forces[active, 0])
    np.add.at(f, 2 * state.force_nodes[active] + 1, state.forces[active, 1])
    prescribed = np.repeat(state.fixed | held, 2)
    u, cache = solve(scene.simulation.solver, K, f, prescribed, state.solver_cache)
    u = u.reshape(n, 2)
    t1 = time.perf_counter()

    ref, cur = mesh.pos, mesh.pos + u
    sigma = element_stress(ref, mesh.tris, u, mat.youngs_modulus, mat.poisson_ratio)
    plus, minus = split_stress(sigma)
    area = signed_areas(ref, mesh.tris)
    volume = area * mat.thickness
    zeta = separation_tensor(mesh.tris, nodal_forces(ref, cur, mesh.tris, plus, volume),
                             nodal_forces(ref, cur, mesh.tris, minus, volume), n)
    zeta_max, _ = principal_max(zeta)
    sigma_max = nodal_average(mesh.tris, symmetric_eigen(sigma)[1], area, n)
    moved = mesh.with_(pos=cur)
    t2 = time.perf_counter()

    brk = select_break(zeta, mat.toughness)
    fixed, cracks, crack_id = state.fixed, state.cracks, None
    if brk is not None:
        result = break_node(moved, brk.node, brk.direction)
        if result is None:
            brk = None
        else:
            zeta_max = extend_by_parents(zeta_max, result)
            sigma_max = extend_by_parents(sigma_max, result)
            fixed = extend_by_parents(fixed, result)
            moved = result.mesh
            cracks, crack_id = crk.grow(cracks, moved, result.cuts, k)
    t3 = time.perf_counter()
    new_state = State(mesh=moved, fixed=fixed, force_nodes=state.force_nodes, forces=state.forces, cracks=cracks,
                      held=held if brk is None else None, held_pieces=n_held, solver_cache=cache)
    report = StepReport(step=k, zeta_max=zeta_max, sigma_max=sigma_max, broken=brk, crack_id=crack_id,
                        held_pieces=n_held, ignored_forces=int((~active).sum()),
                        seconds={"solve": t1 - t0, "tensor": t2 - t1, "remesh": t3 - t2})
    return new_state, report


def step_name(k: int) -> str:
    return f"step_{k:04d}"


def step_files(scene: Scene, state: State, report: StepReport) -> dict[str, bytes]:
    """The step's PLY and cracks JSON (contract in DESIGN.md), as bytes keyed by file name."""
    import json

    mesh = state.mesh
    uv = mesh.rest / np.array([scene.sheet.width, scene.sheet.height])
    fields = {
        "x": mesh.pos[:, 0].astype(np.float32), "y": mesh.pos[:, 1].astype(np.float32),
        "z": np.zeros(mesh.n_nodes, dtype=np.float32),
        "u": uv[:, 0].astype(np.float32), "v": uv[:, 1].astype(np.float32),
        "zeta_max": report.zeta_max.astype(np.float32), "sigma_max": report.sigma_max.astype(np.float32),
    }
    record = {
        "step": report.step,
        "scene_digest": scene.digest,
        "sheet": [scene.sheet.width, scene.sheet.height],
        "n_vertices": mesh.n_nodes,
        "cracks": [crk.crack_record(c, mesh) for c in state.cracks],
    }
    name = step_name(report.step)
    return {f"{name}.ply": ply_bytes(fields, mesh.tris),
            f"{name}.cracks.json": (json.dumps(record, indent=1, sort_keys=True) + "\n").encode()}


def run(scene: Scene, out_dir: str | Path, log: Callable[[str], None] = print) -> State:
    """Simulate all steps of `scene`, writing OUT/sim/step_NNNN.{ply,cracks.json} and OUT/sim/.done."""
    sim_dir = Path(out_dir) / "sim"
    state = initial_state(scene, log)  # validates loads before anything is written
    done = sim_dir / ".done"
    done.unlink(missing_ok=True)
    steps = scene.simulation.steps
    zero = np.zeros(state.mesh.n_nodes)
    report = StepReport(step=0, zeta_max=zero, sigma_max=zero)
    log(f"step 0/{steps}: {state.mesh.n_nodes} nodes, {state.mesh.n_tris} triangles (unloaded sheet)")
    for k in range(steps + 1):
        t0 = time.perf_counter()
        if k > 0:
            state, report = step(state, scene, k)
        for fname, data in step_files(scene, state, report).items():
            write_bytes(sim_dir / fname, data)
        if k > 0:
            b = report.broken
            what = (f"broke node {b.node} (ζ = {b.eigenvalue:.4g} N, crack {report.crack_id})" if b else "no break")
            extra = f", holding {report.held_pieces} loose piece(s)" if report.held_pieces else ""
            extra += f", ignoring {report.ignored_forces} force(s) on them" if report.ignored_forces else ""
            log(f"step {k}/{steps}: {state.mesh.n_nodes} nodes, {state.mesh.n_tris} triangles, {what}{extra}, "
                f"{time.perf_counter() - t0:.3f} s")
    for stale in sorted(sim_dir.glob("step_*")):
        idx = stale.name[5:9]
        if idx.isdigit() and int(idx) > steps:
            stale.unlink()
    write_json(done, {"steps": steps, "scene_digest": scene.digest})
    return state
