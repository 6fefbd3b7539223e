"""The shell mechanics (`[simulation] mechanics = "shell"`): a geometrically nonlinear thin shell in
3D and in time, the peer of the paper's mechanics (pipeline.sim.simulate) behind the stage's step
interface (`initial_state`, `initial_report`, `step`, `published_problem`).

Material space is the paper's: the rest mesh (`mesh.rest`, with `mesh.pos` kept equal to it, so
the remesher cuts in rest space), node splitting, fibres, formation, the fracture criterion and
the crack records. Each vertex adds a 3D position x and velocity v, carried through every split
(new vertices interpolate their parents'), and each edge a director dof φ (pipeline.sim.shell.
energy), carried by vertex pair.

A step k is one frame: with `integrator = "implicit_euler"` `substeps` implicit Euler substeps of
time_step / substeps seconds, each a Newton solve of the incremental potential (pipeline.sim.shell.
newton); with `"static"` `substeps` equilibrium solves (continuation) under the loads moving
linearly from step k − 1's to step k's. Loads: fixed nodes stay at their rest position (lifted to
z = 0), a grip's nodes at rest + its offset (its displacements summed, or its path), forces (vec3)
times their load curve, and gravity ρ t g on the lumped rest area of every node. After the frame
the paper's criterion runs on the membrane's second Piola–Kirchhoff stress σ_m (rest frame) or,
with `fracture_stress = "faces"`, on the stress of the sheet's two faces σ_m ∓ 6 M / t² (M the
bending moment; `face_stresses`), each node taking the worse face: the separation tensor of eq.
3–8 from the tension/compression split, the breaking node(s) and their direction in rest space,
then the same remesher.

Torn pieces without an anchor fall and swing (implicit Euler). With `"static"` such pieces would
have no equilibrium: they are held where they are (all their dofs prescribed) and the log says so.
A box or radius clamp holds rotations too (`make_energy`); `[simulation] ground` and `contact` add
barrier terms to Newton's objective (pipeline.sim.shell.contact).
"""
from __future__ import annotations

import importlib.util
import time
from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

from pipeline.scene import Scene
from pipeline.sim.anchors import cut_sheet, load_reactions, lumped_areas, resolve_loads
from pipeline.sim.fem import elasticity_matrix, voigt_tensor
from pipeline.sim.formation import element_factor, make_formation
from pipeline.sim.loads import curve_scales, grip_offsets
from pipeline.sim.material import orthotropic_law
from pipeline.sim.mesh import Mesh, components, frozen
from pipeline.sim.remesh import Breaking
from pipeline.sim.sanity import sheet_problem
from pipeline.sim.shell.contact import SheetContact, ground_for
from pipeline.sim.shell.energy import ShellEnergy
from pipeline.sim.shell.newton import Factorizer, Inertia, minimize, objective
from pipeline.sim.shell.topology import shell_topology
from pipeline.sim.simulate import StepReport, apply_breaks, fracture_candidates, initial_mesh, separation_fields

# A sheet whose nodes leave this many sheet diagonals around the sheet is reported, not written.
RUNAWAY_DIAGONALS = 1.0e3


@dataclass(frozen=True, eq=False)
class ShellState:
    """Everything the next shell step needs. x, v: (n, 3) m, m/s; phi: (e,) edge dofs of `energy`'s
    topology; fixed: (n,) bool; fixed_load, grip: (n,) int64 entry of [[loads.fixed]] /
    [[loads.grip]] (−1: none); force_nodes (k,), forces (k, 3) N, force_load (k,) as in
    pipeline.sim.anchors.LoadNodes."""

    mesh: Mesh
    x: np.ndarray
    v: np.ndarray
    phi: np.ndarray
    energy: ShellEnergy
    fixed: np.ndarray
    fixed_load: np.ndarray
    grip: np.ndarray
    force_nodes: np.ndarray
    forces: np.ndarray
    force_load: np.ndarray
    cracks: tuple = ()
    factorizer: Factorizer | None = None
    sheet_contact: SheetContact | None = None  # with [simulation] contact: the pieces' barrier (ipctk)

    @property
    def positions(self) -> np.ndarray:
        return self.x

    @property
    def anchored(self) -> np.ndarray:
        return self.fixed | (self.grip >= 0)


def face_laws(scene: Scene, mesh: Mesh) -> np.ndarray:
    """(m, 3, 3) plane-stress law per face (Pa): the material's (orthotropic) D times the face's
    formation factor."""
    mat = scene.material
    D = elasticity_matrix(mat.youngs_modulus, mat.poisson_ratio, orthotropic_law(mat))
    formation = make_formation(scene.simulation.seed, mat.formation_amplitude, mat.formation_length)
    factor = element_factor(formation, mesh.rest, mesh.tris)
    laws = np.broadcast_to(D, (mesh.n_tris, 3, 3))
    return laws * factor[:, None, None] if factor is not None else np.array(laws)


def make_energy(scene: Scene, mesh: Mesh, fixed_load: np.ndarray, fixed: np.ndarray,
                grip: np.ndarray) -> ShellEnergy:
    """The shell energy of `mesh`, with the edges of every face that lies wholly inside one clamp
    (its three corners held by the same [[loads.fixed]] or [[loads.grip]] entry: a box or radius
    clamp two or more nodes deep) clamped to the rest normal, so such a clamp holds rotations as
    well as positions; a grip entry translates as one, so its director stays +z. A point anchor or a
    line of anchored nodes (a zero-width box) has no such face and stays a pin or a hinge.
    fixed_load, grip: (n,) int64 entry per node (−1: none); fixed: (n,) bool."""
    label = np.where(fixed, fixed_load, np.where(grip >= 0, len(scene.loads.fixed) + grip, -1))
    corners = label[mesh.tris]
    held = (corners[:, 0] >= 0) & (corners[:, 0] == corners[:, 1]) & (corners[:, 0] == corners[:, 2])
    faces = shell_topology(mesh.tris, mesh.n_nodes).edge_faces
    clamped = ((faces >= 0) & held[np.maximum(faces, 0)]).any(axis=1)
    return ShellEnergy(mesh.rest, mesh.tris, face_laws(scene, mesh), scene.material.thickness,
                       clamped_edges=clamped if clamped.any() else None)


def make_sheet_contact(scene: Scene, mesh: Mesh) -> SheetContact | None:
    """The contact between the sheet's pieces and folds for this topology (None unless
    `[simulation] contact`)."""
    if not scene.simulation.contact:
        return None
    if importlib.util.find_spec("ipctk") is None:
        raise scene.error("[simulation].contact", "contact needs the optional package ipctk (make setup installs "
                          "it; or pip install 'tearsheet[contact]')")
    mat = scene.material
    mass = mat.density * mat.thickness * lumped_areas(mesh)
    return SheetContact.build(mesh.rest, mesh.tris, mat.thickness, mass, np.asarray(scene.simulation.gravity))


def initial_state(scene: Scene, log: Callable[[str], None] = lambda s: None) -> ShellState:
    """The flat, resting sheet at z = 0 with its pre-cut slits and snapped loads (SceneError for loads
    that cannot be applied; a shell needs no anchor)."""
    problem = sheet_problem(scene.sheet.width, scene.sheet.height, scene.sheet.resolution)
    if problem:
        raise scene.error("[sheet]", problem)
    mesh, cracks = cut_sheet(scene, initial_mesh(scene))
    ln = resolve_loads(scene, mesh, log, min_anchors=0)
    n = mesh.n_nodes
    x = np.column_stack([mesh.rest, np.zeros(n)])
    grip = ln.grip if ln.grip is not None else np.full(n, -1, dtype=np.int64)
    energy = make_energy(scene, mesh, ln.fixed_load, ln.fixed, grip)
    return ShellState(mesh=mesh, x=frozen(x), v=frozen(np.zeros((n, 3))), phi=frozen(np.zeros(energy.n_edges)),
                      energy=energy, fixed=ln.fixed, fixed_load=ln.fixed_load, grip=grip,
                      force_nodes=ln.force_nodes, forces=ln.forces, force_load=ln.force_load, cracks=cracks,
                      factorizer=Factorizer(), sheet_contact=make_sheet_contact(scene, mesh))


def initial_report(state: ShellState) -> StepReport:
    zero = np.zeros(state.mesh.n_nodes)
    return StepReport(step=0, zeta_max=zero, sigma_max=zero)


def published_problem(state: ShellState, report: StepReport) -> str | None:
    """Why the step must not be written: non-finite positions, velocities or criterion values, or a
    sheet that left RUNAWAY_DIAGONALS sheet diagonals around its rest rectangle."""
    for what, a in (("positions", state.x), ("velocities", state.v), ("ζ maxima", report.zeta_max),
                    ("σ maxima", report.sigma_max)):
        bad = ~np.isfinite(a)
        if bad.any():
            rows = int(bad.reshape(len(a), -1).any(axis=1).sum())
            return f"non-finite {what} at {rows} node(s) (the shell's solve diverged; lower time_step or raise substeps)"
    rest = state.mesh.rest
    lo, hi = rest.min(axis=0), rest.max(axis=0)
    diag = float(np.hypot(*(hi - lo)))
    far = np.maximum(np.abs(state.x[:, :2] - np.clip(state.x[:, :2], lo, hi)).max(axis=1), np.abs(state.x[:, 2]))
    if far.max(initial=0.0) > RUNAWAY_DIAGONALS * diag:
        return (f"the sheet ran away: a node is {far.max() / diag:.3g} sheet diagonals from its rest rectangle "
                f"(more than {RUNAWAY_DIAGONALS:g})")
    return None


def _anchor_targets(scene: Scene, state: ShellState, offsets: np.ndarray) -> np.ndarray:
    """(n, 3) targets of the anchored nodes (rest lifted to z = 0, plus their grip's offset)."""
    target = np.column_stack([state.mesh.rest, np.zeros(state.mesh.n_nodes)])
    gripped = state.grip >= 0
    if gripped.any():
        target[gripped] += offsets[state.grip[gripped]]
    return target


def _scaled_forces(scene: Scene, state: ShellState, k: int) -> np.ndarray:
    """(k, 3) the force entries (N) at step k: each times its load curve."""
    if not len(state.forces):
        return np.zeros((0, 3))
    scales = curve_scales(tuple(fp.keys for fp in scene.loads.force), k)
    return state.forces * scales[state.force_load][:, None]


def _applied_forces(scene: Scene, state: ShellState, mass: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) applied forces (N) at step k without gravity, and the gravity forces m g."""
    n = state.mesh.n_nodes
    f = np.zeros((n, 3))
    forces = _scaled_forces(scene, state, k)
    for c in range(3):
        f[:, c] = np.bincount(state.force_nodes, weights=forces[:, c], minlength=n)
    g = mass[:, None] * np.array(scene.simulation.gravity)[None, :]
    return f, g


def _held_nodes(state: ShellState) -> tuple[np.ndarray, int]:
    """(n,) bool nodes of pieces without any anchored node (static: they have no equilibrium)."""
    mesh = state.mesh
    count, label = components(mesh.n_nodes, mesh.tris)
    anchored_piece = np.zeros(count, dtype=bool)
    anchored_piece[label[state.anchored]] = True
    used = np.zeros(count, dtype=bool)
    used[label[np.unique(mesh.tris)]] = True
    return ~anchored_piece[label], int((~anchored_piece & used).sum())


def _separation(energy: ShellEnergy, sigma: np.ndarray, thickness: float) -> tuple:
    """`separation_fields` of the element stresses σ (m, 2, 2) Pa on the rest sheet."""
    return separation_fields(energy.rest, energy.rest, energy.tris, sigma, thickness, (energy.grad, energy.area))


def face_stresses(energy: ShellEnergy, q: np.ndarray, x: np.ndarray, thickness: float) -> np.ndarray:
    """(2, m, 2, 2) Pa: the rest-frame stress on the sheet's two faces, σ_m ∓ 6 M / t² (index 0: the
    face on the side of the counter-clockwise normal, 1: the other), σ_m the membrane's second
    Piola–Kirchhoff stress and M = D_b κ the bending moment per unit length. A sheet bent with
    κ = +∇∇w > 0 (curving towards its normal) is compressed on that face: σ = ∓E t κ / 2 for ν = 0."""
    bend = voigt_tensor(6.0 * energy.bending_moment(q) / thickness**2)
    sigma = voigt_tensor(energy.membrane_stress(x))
    return np.stack([sigma - bend, sigma + bend])


def worse_face_fields(energy: ShellEnergy, q: np.ndarray, x: np.ndarray, thickness: float) -> tuple:
    """`separation_fields` (ζ, its principal pair, nodal largest principal stress) with each node's
    values from the face where its ζ's largest eigenvalue is larger (issue 14: break on the worse
    face). Without bending both faces carry the membrane stress and this is the membrane result."""
    faces = [_separation(energy, sigma, thickness) for sigma in face_stresses(energy, q, x, thickness)]
    (z0, (l0, e0), s0), (z1, (l1, e1), s1) = faces
    second = l1 > l0
    zeta = np.where(second[:, None, None], z1, z0)
    return zeta, (np.where(second, l1, l0), np.where(second[:, None], e1, e0)), np.where(second, s1, s0)


def step(state: ShellState, scene: Scene, k: int) -> tuple[ShellState, StepReport]:
    """Shell step k ≥ 1 (pure: returns the new state and what happened). Raises StageError (without
    the step number) when Newton meets a system it cannot solve."""
    sim, mat = scene.simulation, scene.material
    t0 = time.perf_counter()
    mesh, energy = state.mesh, state.energy
    n = mesh.n_nodes
    mass = mat.density * mat.thickness * lumped_areas(mesh)
    f_applied, f_gravity = _applied_forces(scene, state, mass, k)
    f_total = (f_applied + f_gravity).ravel()
    static = sim.integrator == "static"
    held, n_held = _held_nodes(state) if static else (np.zeros(n, dtype=bool), 0)
    prescribed_nodes = state.anchored | held
    free = np.ones(energy.n_dofs, dtype=bool)
    free[:3 * n] = ~np.repeat(prescribed_nodes, 3)
    free[energy.clamped_edge_dofs] = False
    before, after = grip_offsets(scene.loads.grip, k - 1), grip_offsets(scene.loads.grip, k)
    h = sim.time_step / sim.substeps
    element_size = float(np.sqrt(2.0 * energy.area.mean()))
    factorizer = state.factorizer or Factorizer()
    x, v = np.array(state.x), np.array(state.v)
    q = np.concatenate([x.ravel(), state.phi])
    newton, timing = [], {"assembly": 0.0, "solve": 0.0, "line_search": 0.0}
    factorizations = 0
    ground = ground_for(sim.ground, mat.thickness, mass, np.asarray(sim.gravity, np.float64), ~prescribed_nodes)
    contacts = tuple(c for c in (ground, state.sheet_contact) if c is not None)
    for j in range(1, sim.substeps + 1):  # loops over the frame's substeps
        s = j / sim.substeps
        target = _anchor_targets(scene, state, before + s * (after - before))
        q_start = q.copy()
        inertia = None
        if not static:
            K_start = energy.evaluate(q_start, order=2, project=True).hess if sim.damping_stiffness > 0 else None
            inertia = Inertia(mass=mass, x_hat=x + h * v, x_start=x, q_start=q_start, h=h, alpha=sim.damping_mass,
                              beta=sim.damping_stiffness, K_start=K_start)
            start = inertia.x_hat
            if ground is not None:  # a predictor point at or below the ground starts where it was
                start = np.where((ground.distance(start) <= 0.5 * ground.dhat)[:, None], x, start)
            if state.sheet_contact is not None:  # no further along the predictor than contact allows
                alpha = state.sheet_contact.max_step(x, np.where(free[:3 * n].reshape(n, 3), start - x, 0.0))
                start = x + 0.9 * alpha * (start - x) if alpha < 1.0 else start
            q[:3 * n] = np.where(free[:3 * n], start.ravel(), q[:3 * n])  # start from the predictor
        xq = q[:3 * n].reshape(n, 3)
        pin = state.anchored & ~held
        xq[pin] = target[pin]
        result = minimize(energy, q, free, f_total, inertia, sim.newton_tolerance, sim.newton_iterations,
                          element_size, factorizer, contacts)
        q = result.q
        x_new = q[:3 * n].reshape(n, 3)
        if not static:
            v = (x_new - x) / h
        x = x_new.copy()
        newton.append({"iterations": result.iterations, "residual": result.residual, "converged": result.converged})
        factorizations += result.factorizations
        for key, value in result.seconds.items():
            timing[key] += value
    phi = q[3 * n:]
    t1 = time.perf_counter()

    # Reactions: the force the supports exert on the sheet is ∇Φ at the prescribed nodes (the free
    # dofs' ∇Φ is 0 at the solution: the supports supply what the prescribed ones lack), which
    # includes the inertia and damping of the prescribed nodes' own mass in the last substep.
    _, grad_phi, _, parts = objective(energy, q, f_total, inertia, 1, contacts)
    loads = load_reactions(scene, grad_phi[:3 * n].reshape(n, 3), held, state.fixed, state.fixed_load, state.grip,
                           _scaled_forces(scene, state, k), state.force_load)
    kinetic = 0.5 * float(np.sum(mass[:, None] * v * v))
    x0 = np.column_stack([mesh.rest, np.zeros(n)])
    gravity_potential = -float(np.sum(f_gravity * (x - x0)))
    energies = {"membrane": parts["membrane"], "bending": parts["bending"], "kinetic": kinetic,
                "gravity": gravity_potential}
    if contacts:
        energies["contact"] = parts["contact"]
    if ground is not None:
        loads = loads + ({"kind": "ground", "index": 0,
                          "reaction": [float(c) for c in ground.force(x).sum(axis=0)]},)

    # The paper's criterion in rest space on the membrane stress or the worse of the sheet's faces.
    if sim.fracture_stress == "faces":
        zeta, principal, sigma_max = worse_face_fields(energy, q, x, mat.thickness)
    else:
        zeta, principal, sigma_max = _separation(energy, voigt_tensor(energy.membrane_stress(x)), mat.thickness)
    zeta_max = principal[0]
    formation = make_formation(sim.seed, mat.formation_amplitude, mat.formation_length)
    candidates = fracture_candidates(scene, mesh, zeta, principal, element_factor(formation, mesh.rest, mesh.tris))
    t2 = time.perf_counter()
    values = {"x": x, "v": v, "fixed": state.fixed, "zeta_max": zeta_max, "sigma_max": sigma_max}
    breaking = Breaking(mesh, values, {"grip": state.grip, "fixed_load": state.fixed_load})
    cracks, done, ids = apply_breaks(scene, breaking, candidates, state.cracks, k)
    new_mesh, arrays = breaking.finish()
    t3 = time.perf_counter()
    if done:
        new_energy = make_energy(scene, new_mesh, arrays["fixed_load"], arrays["fixed"], arrays["grip"])
        phi = new_energy.carry_edge_dofs(energy.topology, phi)
        factorizer = Factorizer()  # a new pattern: a new analysis
        sheet_contact = make_sheet_contact(scene, new_mesh)
    else:
        new_energy, sheet_contact = energy, state.sheet_contact
    new_state = replace(state, mesh=new_mesh, x=frozen(arrays["x"]), v=frozen(arrays["v"]), phi=frozen(np.array(phi)),
                        energy=new_energy, fixed=arrays["fixed"], fixed_load=arrays["fixed_load"],
                        grip=arrays["grip"], cracks=cracks, factorizer=factorizer, sheet_contact=sheet_contact)
    t4 = time.perf_counter()
    seconds = {"newton": t1 - t0, **{f"newton_{key}": value for key, value in timing.items()},
               "factorizations": float(factorizations), "tensor": t2 - t1, "remesh": t3 - t2, "arrays": t4 - t3}
    report = StepReport(step=k, zeta_max=arrays["zeta_max"], sigma_max=arrays["sigma_max"],
                        broken=done[0] if done else None, crack_id=ids[0] if ids else None, breaks=tuple(done),
                        crack_ids=tuple(ids), held_pieces=n_held, seconds=seconds, loads=loads, energy=energies,
                        newton=tuple(newton))
    return new_state, report
