"""The paper's mechanics (§2, Fig. 1a): the state of the sheet and one step of it (the stage that
loops over the steps and writes their files is pipeline.sim.stage).

Per step: solve F = K u on the current geometry with the fixed nodes held (Dirichlet) and the forces
applied (Neumann); move every node by u for good (the paper's plastic update); split the element
stress into tension and compression; build the separation tensor of every node; break the node
with the largest eigenvalue above τ and remesh locally; write the step.

Pieces that a crack cuts off with fewer than two fixed points (distinct rest points) would make K
singular (rigid motion): they are held where they are (u = 0 on all their nodes) and the step
log says so. Forces on such pieces are ignored. A fixed node that is duplicated stays fixed in both
copies (the grip holds the paper on both sides of the tear); a force stays on the original node.

Beyond the paper (each off by default, and then the step is the paper's, bit for bit): orthotropic
fibres and formation (pipeline.sim.material, pipeline.sim.formation) in K and σ; direction-dependent and
length-scaled toughness and several far-apart breaks per step (fracture.select_breaks); load
curves per force and moving grips, prescribed displacements that count as anchors like fixed
nodes and stay on both copies when a tear duplicates them (pipeline.sim.loads).

A step that is not sane stops the simulation with a StageError instead of returning (issue 12;
the checks, pipeline.sim.sanity, only read): a singular system (pipeline.sim.solver), non-finite
displacements or separation tensors, and a runaway, i.e. a node moved more than TOL.runaway_step
sheet diagonals or left more than TOL.runaway_reach diagonals outside the sheet, or a triangle
inverted. A sane step is the paper's, bit for bit.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from pipeline.errors import StageError
from pipeline.sim import cracks as crk
from pipeline.sim.fem import element_matrices, element_stress, shape_gradients
from pipeline.sim.formation import element_factor, make_formation
from pipeline.sim.fracture import (Break, nodal_forces, principal_max, select_break, select_breaks, separation_tensor,
                       split_stress, symmetric_eigen)
from pipeline.sim.anchors import cut_sheet, load_reactions, resolve_loads
from pipeline.sim.loads import curve_scales, grip_increment
from pipeline.sim.material import fibre_direction, orthotropic_law, toughness_pair
from pipeline.sim.mesh import Mesh, components, frozen, grid_mesh, jittered_mesh, signed_areas
from pipeline.sim.remesh import Breaking
from pipeline.sim.sanity import motion_problem
from pipeline.sim.sanity import published_problem as sanity_published_problem
from pipeline.scene import Scene
from pipeline.sim.solver import SolverCache, solve_elements
from pipeline.tolerances import TOL


@dataclass(frozen=True, eq=False)
class State:
    """Everything the next step needs. fixed: (n,) bool; force_nodes: (k,) int; forces: (k, 2) N
    (a force with a radius is several entries, force_load says whose);
    grip: (n,) int64 index into scene.loads.grip per node, −1 for none (None: the scene has no grips)."""

    mesh: Mesh
    fixed: np.ndarray
    force_nodes: np.ndarray
    forces: np.ndarray
    cracks: tuple[crk.Crack, ...] = ()
    held: np.ndarray | None = None  # (n,) bool: nodes of loose pieces (derived; None = recompute)
    held_pieces: int = 0
    solver_cache: SolverCache | None = None  # the previous step's factorization and solution
    grip: np.ndarray | None = None
    force_load: np.ndarray | None = None  # (k,) int: which [[loads.force]] each force entry belongs to
    fixed_load: np.ndarray | None = None  # (n,) int: which [[loads.fixed]] holds each node (−1: none)

    @property
    def positions(self) -> np.ndarray:
        """(n, 3) current positions (m), z = 0: the paper's sheet stays in its plane."""
        pos = self.mesh.pos
        return np.column_stack([pos, np.zeros(len(pos))])

    @property
    def anchored(self) -> np.ndarray:
        """(n,) bool: nodes with a prescribed displacement (fixed or gripped)."""
        return self.fixed if self.grip is None else self.fixed | (self.grip >= 0)

    def with_held(self) -> "State":
        """This state with `held` computed for its topology (pieces change only when a node breaks)."""
        if self.held is not None:
            return self
        held, count = held_nodes(self.mesh, self.anchored)
        return replace(self, held=frozen(held), held_pieces=count)


@dataclass(frozen=True, eq=False)
class StepReport:
    """What one step did, for the log and the step file. zeta_max, sigma_max: (n,) per vertex."""

    step: int
    zeta_max: np.ndarray
    sigma_max: np.ndarray
    broken: Break | None = None  # the first break of the step
    crack_id: int | None = None
    breaks: tuple[Break, ...] = ()  # every break of the step, in the order remeshed
    crack_ids: tuple[int, ...] = ()
    held_pieces: int = 0
    ignored_forces: int = 0
    seconds: dict = field(default_factory=dict)
    loads: tuple = ()  # the step record's per-load reactions (pipeline.sim.record)
    energy: dict = field(default_factory=dict)  # J, the step record's energies
    newton: tuple = ()  # per substep {"iterations", "residual"} (shell); empty for a linear solve
    tear: tuple = ()  # shell with fracture_energy: per trial break {"node", "length", "released", "needed", "kept", ...}


def initial_mesh(scene: Scene) -> Mesh:
    """The unloaded sheet mesh of the scene (seeded for "jittered")."""
    sh = scene.sheet
    if sh.mesh == "grid":
        return grid_mesh(sh.width, sh.height, sh.resolution)
    rng = np.random.default_rng(scene.simulation.seed)
    return jittered_mesh(sh.width, sh.height, sh.resolution, sh.jitter, rng)


def initial_state(scene: Scene, log: Callable[[str], None] = lambda s: None) -> State:
    """Mesh (with the scene's pre-cut slits) and snapped loads; raises SceneError for loads that cannot
    be applied (a sheet float64 cannot mesh is refused when the scene is parsed:
    pipeline.sheetgrid.sheet_problem)."""
    mesh, cracks = cut_sheet(scene, initial_mesh(scene))
    ln = resolve_loads(scene, mesh, log, min_anchors=2)
    return State(mesh=mesh, fixed=ln.fixed, force_nodes=ln.force_nodes, forces=np.ascontiguousarray(ln.forces[:, :2]),
                 grip=ln.grip, force_load=ln.force_load, cracks=cracks, fixed_load=ln.fixed_load)


def initial_report(state: State) -> StepReport:
    """The report of step 0, the unloaded sheet."""
    zero = np.zeros(state.mesh.n_nodes)
    return StepReport(step=0, zeta_max=zero, sigma_max=zero)


def published_problem(state: State, report: StepReport) -> str | None:
    """Why the step's values must not be written (pipeline.sim.sanity.published_problem), or None."""
    return sanity_published_problem(state.mesh.pos, {"ζ maxima": report.zeta_max, "σ maxima": report.sigma_max})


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


def is_paper_fracture(scene: Scene) -> bool:
    """True when the scene's fracture criterion is exactly the paper's (§3.2.4): one break per step
    at the largest λ_max(ζ) above one uniform τ."""
    mat = scene.material
    return (mat.criterion == "paper" and mat.toughness_ratio == 1.0 and mat.formation_amplitude == 0.0
            and scene.simulation.max_breaks_per_step == 1)


def local_element_size(mesh: Mesh) -> np.ndarray:
    """(n,) local element size h (m) per node: √(2 × mean rest area of its triangles), the cell size
    of a grid of right triangles whatever the node's valence."""
    area = np.abs(signed_areas(mesh.rest, mesh.tris))
    idx = mesh.tris.ravel()
    total = np.bincount(idx, weights=np.repeat(area, 3), minlength=mesh.n_nodes)
    count = np.bincount(idx, minlength=mesh.n_nodes)
    return np.sqrt(2.0 * np.divide(total, count, out=np.zeros(mesh.n_nodes), where=count > 0))


def node_toughness(scene: Scene, mesh: Mesh, factor: np.ndarray | None, by_length: bool = True
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-node toughness (n,) along and across the fibres (N) and (n,) local element size h (m):
    τ_along, τ_across of pipeline.sim.material, times the area-weighted formation factor of the node's
    triangles, times h/h_ref for the "length_scaled" criterion (unless by_length is False: the shell's
    `fracture_energy`, which scales Γ by τ(n)/τ and reads no criterion)."""
    mat = scene.material
    n = mesh.n_nodes
    h = local_element_size(mesh)
    scale = np.ones(n)
    if factor is not None:
        area = np.abs(signed_areas(mesh.rest, mesh.tris))
        scale = nodal_average(mesh.tris, factor, area, n)
    if by_length and mat.criterion == "length_scaled":
        scale = scale * h / mat.reference_length
    along, across = toughness_pair(mat)
    return along * scale, across * scale, h


def _prescribed_values(state: State, scene: Scene, k: int, held: np.ndarray) -> np.ndarray:
    """(2n,) prescribed displacements (m) at step k: each grip's displacement times its load curve
    (or its path's change over the step)."""
    n = state.mesh.n_nodes
    values = np.zeros((n, 2))
    gripped = (state.grip >= 0) & ~held
    per_grip = np.array([grip_increment(g, k)[:2] for g in scene.loads.grip])
    values[gripped] = per_grip[state.grip[gripped]]
    return values.ravel()


def separation_fields(ref: np.ndarray, cur: np.ndarray, tris: np.ndarray, sigma: np.ndarray, thickness: float,
                      geometry: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, tuple, np.ndarray]:
    """The criterion's fields from element stresses σ (m, 2, 2) Pa: the separation tensor ζ (n, 2, 2)
    N of every node (eq. 3–8: tension/compression split, nodal forces with the element volumes,
    ζ), its `principal_max`, and the area-weighted nodal average of the largest principal stress
    (n,) Pa. ref, cur: the reference and deformed positions of eq. 6–7; geometry: the reference
    triangles' `shape_gradients`. Raises StageError when ζ is not finite."""
    n = len(ref)
    sigma_eigen = symmetric_eigen(sigma)
    plus, minus = split_stress(sigma, sigma_eigen)
    grad, area = geometry
    volume = area * thickness
    f_plus, f_minus = nodal_forces(ref, cur, tris, np.stack([plus, minus]), volume, grad)
    zeta = separation_tensor(tris, f_plus, f_minus, n)
    zeta_principal = principal_max(zeta)
    zeta_max = zeta_principal[0]
    if not np.isfinite(zeta_max).all():
        raise StageError(f"non-finite separation tensor at {int((~np.isfinite(zeta_max)).sum())} node(s) "
                         "(the stresses overflow float64)")
    return zeta, zeta_principal, nodal_average(tris, sigma_eigen[1], area, n)


def fracture_candidates(scene: Scene, mesh: Mesh, zeta: np.ndarray, zeta_principal: tuple,
                        factor: np.ndarray | None) -> tuple[Break, ...]:
    """The nodes to break this step, in order (paper §3.2.4, or the length-scaled / fibre /
    multi-break criteria of pipeline.sim.fracture), from the nodes' separation tensors `zeta`."""
    mat = scene.material
    if is_paper_fracture(scene):
        brk = select_break(zeta, mat.toughness, principal=zeta_principal)
        return () if brk is None else (brk,)
    tau_along, tau_across, h = node_toughness(scene, mesh, factor)
    return select_breaks(zeta, tau_along, tau_across, fibre_direction(mat), mesh.rest,
                         TOL.break_separation * h, scene.simulation.max_breaks_per_step)


def apply_breaks(scene: Scene, breaking: Breaking, candidates: tuple[Break, ...], cracks: tuple, k: int,
                 drop_when_loose: tuple[str, ...] = ()) -> tuple[tuple, list[Break], list[int]]:
    """Break the `candidates` one after the other on `breaking`'s sheet (rest space) and record the
    cuts in the crack records; returns the cracks, the breaks done and the crack id of each.
    drop_when_loose: carried values to forget when a cut's far end was split (a piece may have
    come loose)."""
    done, ids = [], []
    for brk in candidates:  # loops over this step's breaks (at most max_breaks_per_step)
        result = breaking.break_node(brk.node, brk.direction, ((0.0, 0.0), (scene.sheet.width, scene.sheet.height)))
        if result is None:
            continue
        if any(c.end_split for c in result.cuts):
            for key in drop_when_loose:
                breaking.drop(key)
        cracks, crack_id = crk.grow(cracks, breaking.mesh, result.cuts, k)
        done.append(brk)
        ids.append(crack_id)
    return cracks, done, ids


def step(state: State, scene: Scene, k: int) -> tuple[State, StepReport]:
    """One simulation step k ≥ 1 (pure: returns the new state and what happened). Raises StageError
    (without the step number, which the caller adds) when the solve is singular or gives non-finite
    values, or the step runs away (pipeline.sim.sanity)."""
    mat = scene.material
    t0 = time.perf_counter()
    state = state.with_held()
    mesh, n, held, n_held = state.mesh, state.mesh.n_nodes, state.held, state.held_pieces
    law = orthotropic_law(mat)
    formation = make_formation(scene.simulation.seed, mat.formation_amplitude, mat.formation_length)
    factor = element_factor(formation, mesh.rest, mesh.tris)
    geometry = shape_gradients(mesh.pos, mesh.tris)  # shared by stiffness, stress and nodal forces
    Ke, dofs = element_matrices(mesh.pos, mesh.tris, mat.model, mat.youngs_modulus, mat.poisson_ratio,
                                mat.thickness, law, factor, geometry)
    f = np.zeros(2 * n)
    active = ~held[state.force_nodes]
    forces = state.forces
    if any(fp.keys for fp in scene.loads.force):
        scales = curve_scales(tuple(fp.keys for fp in scene.loads.force), k)
        owner = state.force_load if state.force_load is not None else np.arange(len(forces))
        forces = forces * scales[owner][:, None]
    np.add.at(f, 2 * state.force_nodes[active], forces[active, 0])
    np.add.at(f, 2 * state.force_nodes[active] + 1, forces[active, 1])
    values = None if state.grip is None else _prescribed_values(state, scene, k, held)
    u, cache = solve_elements(scene.simulation.solver, Ke, dofs, ~(state.anchored | held), f, state.solver_cache,
                              values)
    u = u.reshape(n, 2)
    internal = np.bincount(dofs.ravel(), weights=np.einsum("mij,mj->mi", Ke, u.ravel()[dofs]).ravel(), minlength=2 * n)
    # The step record's reactions: K u at the anchors (K u = f + R with f = 0 there); the forces on
    # held pieces are not applied, so they count 0.
    owner = state.force_load if state.force_load is not None else np.arange(len(forces))
    loads = load_reactions(scene, internal.reshape(n, 2), held, state.fixed, state.fixed_load, state.grip,
                           forces, np.where(active, owner, -1))
    energy = {"membrane": 0.5 * float(u.ravel() @ internal), "bending": 0.0, "kinetic": 0.0, "gravity": 0.0}
    t1 = time.perf_counter()
    problem = motion_problem(scene, mesh.pos, u, mesh.tris)  # before anything reads the new geometry
    if problem:
        raise StageError(problem)

    ref, cur = mesh.pos, mesh.pos + u
    sigma = element_stress(ref, mesh.tris, u, mat.youngs_modulus, mat.poisson_ratio, law, factor, geometry)
    zeta, zeta_principal, sigma_max = separation_fields(ref, cur, mesh.tris, sigma, mat.thickness, geometry)
    zeta_max = zeta_principal[0]
    moved = mesh.with_(pos=frozen(cur))  # hands the fresh positions over without a copy
    candidates = fracture_candidates(scene, mesh, zeta, zeta_principal, factor)
    t2 = time.perf_counter()  # the criterion over all nodes counts as tensor work; remeshing follows
    carried = {"zeta_max": frozen(zeta_max), "sigma_max": frozen(sigma_max), "fixed": state.fixed, "held": held}
    labels = {k_: v for k_, v in (("grip", state.grip), ("fixed_load", state.fixed_load)) if v is not None}
    breaking = Breaking(moved, carried, labels)
    # A piece can only come loose where a cut reached the boundary or a crack (its far end was
    # split); otherwise the pieces, and so the held nodes, stay (new vertices join their parents').
    cracks, done, ids = apply_breaks(scene, breaking, candidates, state.cracks, k, drop_when_loose=("held",))
    t3 = time.perf_counter()
    # The arrays of the new sheet, assembled once for the next step and the step file (remeshing
    # itself only edited what it changed): timed apart, as "arrays".
    moved, arrays = breaking.finish()
    zeta_max, sigma_max, fixed = arrays["zeta_max"], arrays["sigma_max"], arrays["fixed"]
    grip, held = arrays.get("grip"), arrays.get("held")
    t4 = time.perf_counter()
    new_state = State(mesh=moved, fixed=fixed, force_nodes=state.force_nodes, forces=state.forces, cracks=cracks,
                      held=held, held_pieces=n_held, solver_cache=cache, grip=grip,
                      force_load=state.force_load, fixed_load=arrays.get("fixed_load"))
    report = StepReport(step=k, zeta_max=zeta_max, sigma_max=sigma_max, broken=done[0] if done else None,
                        crack_id=ids[0] if ids else None, breaks=tuple(done), crack_ids=tuple(ids),
                        held_pieces=n_held, ignored_forces=int((~active).sum()), loads=loads, energy=energy,
                        seconds={"solve": t1 - t0, "tensor": t2 - t1, "remesh": t3 - t2, "arrays": t4 - t3})
    return new_state, report
