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
newton); with `"bdf2"` the same substeps by the second-order backward differentiation formula (the
same potential with the predictor and step from the last two substeps, `_inertia`; the sheet's very
first substep is implicit Euler's, and ShellState carries the substep before through splits); with
`"static"` `substeps` equilibrium solves (continuation) under the loads moving linearly from step
k − 1's to step k's. Loads: fixed nodes stay at their rest position (lifted to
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
import weakref
from dataclasses import dataclass, fields, replace
from typing import Callable

import numpy as np

from pipeline.budget import solves_ahead
from pipeline.cores import worker_count
from pipeline.scene import Scene
from pipeline.sim import cracks as crk
from pipeline.sim.anchors import cut_sheet, load_reactions, lumped_areas, resolve_loads
from pipeline.sim.fem import elasticity_matrix, voigt_tensor
from pipeline.sim.fracture import Break, toughness_principal
from pipeline.sim.formation import element_factor, make_formation
from pipeline.sim.loads import curve_scales, grip_centre, grip_offsets, grip_rotations
from pipeline.sim.material import fibre_direction, orthotropic_law
from pipeline.sim.mesh import Mesh, components, frozen
from pipeline.sim.remesh import Breaking
from pipeline.sim.shell.ahead import Ahead
from pipeline.sim.shell.contact import CONTACT_TIME, SheetContact, ground_for
from pipeline.sim.shell.energy import ShellEnergy
from pipeline.sim.shell.newton import ArrayCache, Factorizer, Inertia, minimize, objective
from pipeline.sim.shell.springs import GripSprings, clamping_grips, rigid_grips, spring_stiffness
from pipeline.sim.shell.topology import shell_topology
from pipeline.sim.shell.workers import can_fork, forked_map
from pipeline.sim.simulate import (StepReport, apply_breaks, fracture_candidates, initial_mesh, node_toughness,
                                   separation_fields)
from pipeline.tolerances import TOL

# A sheet whose nodes leave this many sheet diagonals around the sheet is reported, not written.
RUNAWAY_DIAGONALS = 1.0e3
# Newton iterations that relax the best trial break (`_tear_by_energy`): Newton only lowers the
# potential, so the release is a lower bound. Measured on the trouser test (resolution 24, the tip's
# straight-on trial): 3.020 mJ after 10 iterations, 3.361 after 20, 3.366 after 40 and after 120;
# the next frame's Newton finishes the relaxation of a kept break.
RELAX_ITERATIONS = 20
# Newton iterations that rank the trial breaks; the FINALISTS best are then relaxed fully
# (`_tear_by_energy`). Three iterations release only 30–40 % of the converged energy, and not in the
# same proportion for every trial (trouser test, resolution 30: 37 % straight on, 31 % turned by
# 30°), so the best two go on: with one alone a turned trial was relaxed while the straight one
# would have broken, and the force overshot by 20 % before the next break.
SCREEN_ITERATIONS = 3
FINALISTS = 2
# A break that released less than it needs is extended by a second one (the lookahead of
# `_tear_by_energy`) only if it released at least this fraction: the pair must make up the rest, and
# single-node releases spread by about ±15 % of their mean on the meshes measured (grid: 1.00 and
# 0.86 of the trouser test's 2 F ℓ on its two kinds of node). Below it the lookahead would cost a
# relaxation every frame of a loading phase for nothing.
LOOKAHEAD_FLOOR = 0.8
# The finalists are relaxed only where the best screened trial released at least this fraction of
# LOOKAHEAD_FLOOR × what it needs (`_best_trial`): below it no finalist can break nor start a
# lookahead. The screened release (SCREEN_ITERATIONS) is a fraction f ≤ 1 of the relaxed one (Newton
# only lowers the potential), and f was 0.24–0.97 over the 246 finalists of hand_tear's first 20
# frames and trouser_test's 40 (the least 0.24 and 0.29): taking f ≥ 0.1 leaves a factor 2.4. It spares the
# loading frames (hand_tear's first five: best relaxed ratios 0.002–0.12) two relaxations each.
SCREEN_FLOOR = 0.1
# The turns off straight on that a crack tip's trial breaks also try (`_tear_candidates`).
KINK_DEGREES = 30.0
# A finalist's relaxation stops once it cannot release what the lookahead needs
# (`HopelessBelow`): where its potential, less HOPELESS_SAFETY × the iterations Newton may still take
# × the largest of its last HOPELESS_WINDOW decreases, stays above the potential at LOOKAHEAD_FLOOR ×
# its need (a lookahead's second break: at all of the pair's need). Without the factor (the
# iterations left × the window's largest decrease) that estimate was at least 0.27 × the decrease
# still to come, at every iteration of the finalists measured
# (`hand_tear` at 10k triangles with contact, frames 5–8: 8 finalists, the least 0.27; the shipped
# `hand_tear`: 78, the least 2.1; `trouser_test`: 110, the least 2.6), hence the factor 4.
HOPELESS_SAFETY = 4.0
HOPELESS_WINDOW = 3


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
    rebuilds: "Rebuilds | None" = None  # the energies and contacts of recent cut sheets, shared with the trials
    # x is a converged solve on this mesh (not cut since, its last substep converged): the next
    # substep's mixed Newton iterations start from its membrane stress (newton.minimize's
    # stress_positions); a cut sheet's stress is the uncut one's, which the cut is about to release
    settled: bool = True
    # integrator = "bdf2": the positions and velocities at the start of the last substep (xₙ₋₁,
    # vₙ₋₁ of the next one), carried through every split like x and v; None before the first
    # substep (BDF2's first is implicit Euler's) and for the other integrators
    x_prev: np.ndarray | None = None
    v_prev: np.ndarray | None = None
    # the next frame's substeps solving ahead from this state (pipeline.sim.shell.ahead: the frame
    # kept no break), taken by the next step where its state is still this one (`_taken_ahead`)
    ahead: Ahead | None = None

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
    well as positions; a grip entry translates as one, so its director stays +z (a spring grip,
    `stiffness`, and a grip whose path turns it hold no director: their nodes alone). A point anchor or a
    line of anchored nodes (a zero-width box) has no such face and stays a pin or a hinge.
    fixed_load, grip: (n,) int64 entry per node (−1: none); fixed: (n,) bool."""
    label = np.where(fixed, fixed_load, np.where(clamping_grips(scene, grip), len(scene.loads.fixed) + grip, -1))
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
    mesh, cracks = cut_sheet(scene, initial_mesh(scene))
    ln = resolve_loads(scene, mesh, log, min_anchors=0)
    n = mesh.n_nodes
    x = np.column_stack([mesh.rest, np.zeros(n)])
    grip = ln.grip if ln.grip is not None else np.full(n, -1, dtype=np.int64)
    energy = make_energy(scene, mesh, ln.fixed_load, ln.fixed, grip)
    return ShellState(mesh=mesh, x=frozen(x), v=frozen(np.zeros((n, 3))), phi=frozen(np.zeros(energy.n_edges)),
                      energy=energy, fixed=ln.fixed, fixed_load=ln.fixed_load, grip=grip,
                      force_nodes=ln.force_nodes, forces=ln.forces, force_load=ln.force_load, cracks=cracks,
                      factorizer=Factorizer(), sheet_contact=make_sheet_contact(scene, mesh), rebuilds=Rebuilds())


def initial_report(state: ShellState) -> StepReport:
    zero = np.zeros(state.mesh.n_nodes)
    return StepReport(step=0, zeta_max=zero, sigma_max=zero)


def published_problem(state: ShellState, report: StepReport) -> str | None:
    """Why the step must not be written: non-finite positions, velocities or criterion values, a
    sheet that left RUNAWAY_DIAGONALS sheet diagonals around its rest rectangle, or a triangle
    collapsed in current space (its 3D area at or below TOL.min_area_fraction of its rest area:
    paper hardly stretches, so only a failed solve gets there)."""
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
    tris, x = state.mesh.tris, state.x
    current = np.linalg.norm(np.cross(x[tris[:, 1]] - x[tris[:, 0]], x[tris[:, 2]] - x[tris[:, 0]]), axis=1)
    collapsed = current <= TOL.min_area_fraction * 2.0 * state.energy.area
    if collapsed.any():
        where = np.flatnonzero(collapsed)
        return (f"{len(where)} triangle(s) collapsed in current space, e.g. triangle {int(where[0])} (the shell's "
                "solve failed; lower time_step or raise substeps)")
    return None


def _pose(scene: Scene, k: float) -> tuple[np.ndarray, np.ndarray]:
    """The grips' (g, 3) offsets (m) and (g, 3) rotation vectors (rad) at step k."""
    return grip_offsets(scene.loads.grip, k), grip_rotations(scene.loads.grip, k)


def _anchor_targets(scene: Scene, state: ShellState, pose: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """(n, 3) targets of the anchored nodes: rest lifted to z = 0; a gripped node turned by its grip's
    rotation about the grip's centre, then moved by its offset (`pose`: offsets, rotation vectors)."""
    offsets, rotations = pose
    target = np.column_stack([state.mesh.rest, np.zeros(state.mesh.n_nodes)])
    gripped = state.grip >= 0
    if gripped.any():
        g = state.grip[gripped]
        if np.any(rotations):
            from scipy.spatial.transform import Rotation

            centre = np.array([grip_centre(gp) for gp in scene.loads.grip])[g]
            matrices = Rotation.from_rotvec(rotations).as_matrix()[g]
            target[gripped] = centre + np.einsum("kij,kj->ki", matrices, target[gripped] - centre)
        target[gripped] += offsets[g]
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


@dataclass(frozen=True)
class _Frame:
    """What a frame's solves share on one sheet: mass (n,) kg, applied forces and gravity f (3n,) N,
    gravity alone (n, 3) N, the free dofs, the held nodes of a static sheet (and their piece count),
    the prescribed nodes moved to their targets (`pin`), the ground and each node's spring-grip
    stiffness (n,) N/m."""

    mass: np.ndarray
    f_total: np.ndarray
    f_gravity: np.ndarray
    free: np.ndarray
    held: np.ndarray
    n_held: int
    pin: np.ndarray
    ground: object
    spring_k: np.ndarray


def _frame(scene: Scene, state: ShellState, k: int) -> _Frame:
    sim, mat = scene.simulation, scene.material
    mesh, energy = state.mesh, state.energy
    n = mesh.n_nodes
    area = lumped_areas(mesh)
    mass = mat.density * mat.thickness * area
    f_applied, f_gravity = _applied_forces(scene, state, mass, k)
    held, n_held = _held_nodes(state) if sim.integrator == "static" else (np.zeros(n, dtype=bool), 0)
    rigid = state.fixed | rigid_grips(scene, state.grip)
    free = np.ones(energy.n_dofs, dtype=bool)
    free[:3 * n] = ~np.repeat(rigid | held, 3)
    free[energy.clamped_edge_dofs] = False
    ground = ground_for(sim.ground, mat.thickness, mass, np.asarray(sim.gravity, np.float64), ~(rigid | held))
    return _Frame(mass=mass, f_total=(f_applied + f_gravity).ravel(), f_gravity=f_gravity, free=free, held=held, n_held=n_held,
                  pin=rigid & ~held, ground=ground, spring_k=spring_stiffness(scene, state.grip, area) * ~held)


def _terms(frame: _Frame, state: ShellState, target: np.ndarray) -> tuple:
    """Newton's barrier-like terms: the ground, the sheet's contact, the spring grips towards `target`."""
    nodes = np.flatnonzero(frame.spring_k > 0)
    springs = (GripSprings(nodes, frame.spring_k[nodes], target[nodes], state.mesh.n_nodes),) if len(nodes) else ()
    return tuple(c for c in (frame.ground, state.sheet_contact) if c is not None) + springs


def _criterion(scene: Scene, energy: ShellEnergy, q: np.ndarray, x: np.ndarray) -> tuple:
    """The paper's criterion fields in rest space on the membrane stress or the worse of the faces."""
    if scene.simulation.fracture_stress == "faces":
        return worse_face_fields(energy, q, x, scene.material.thickness)
    return _separation(energy, voigt_tensor(energy.membrane_stress(x)), scene.material.thickness)


def _newton_start(energy: ShellEnergy, q: np.ndarray, fr: _Frame, state: ShellState, inertia: Inertia) -> np.ndarray:
    """Newton's start for an implicit Euler substep: q with the free positions at the predictor
    x̂ = xₙ + h vₙ, taken back to the sheet's position xₙ at ground contact and cut short along the
    way where pieces would touch (contact's largest step), so Newton starts outside contact. (A
    start at x̂ + h² a, a the last substep's acceleration, saved iterations until Newton's mixed
    iterations, whose stress does not come from the start: drape at 10k triangles 64 against 66
    factorizations over frames 1–4, `hand_tear` 161 against 159 over 8 frames; it was removed.)"""
    n, free, x = energy.n_vertices, fr.free[:3 * energy.n_vertices], inertia.x_start
    start = inertia.x_hat
    if fr.ground is not None:  # a point at or below the ground starts where it was
        start = np.where((fr.ground.distance(start) <= 0.5 * fr.ground.dhat)[:, None], x, start)
    if state.sheet_contact is not None:  # no further along the way than contact allows
        alpha = state.sheet_contact.max_step(x, np.where(free.reshape(n, 3), start - x, 0.0))
        start = x + 0.9 * alpha * (start - x) if alpha < 1.0 else start
    trial = q.copy()
    trial[:3 * n] = np.where(free, start.ravel(), q[:3 * n])
    return trial


class Rebuilds(ArrayCache):
    """The energies and contact meshes of the last KEPT sheets that breaks cut (`_rebuilt`), shared
    by a simulation's sheet and its trial breaks. A frame without a break tries the cuts of the
    frame before (the same nodes and directions on the same rest mesh: the same cut sheet), and an
    energy and a contact mesh depend only on the cut sheet's rest mesh and anchors, so a kept one is
    the one that would be built again (at 10k triangles 0.18 s for the energy and its scatter
    pattern, 0.06 s for the contact mesh, about 50 MB each)."""

    KEPT = 6

    def __init__(self):
        super().__init__()
        # the kept energies whose trials were relaxed on workers (`_prime_recurring`)
        self.relaxed_on_workers: weakref.WeakSet = weakref.WeakSet()

    def get(self, scene: Scene, mesh: Mesh, arrays: dict) -> tuple:
        """(energy, contact or None) of the sheet `mesh` with the anchors in `arrays`."""
        parts = (mesh.rest, mesh.tris, arrays["fixed"], arrays["fixed_load"], arrays["grip"])
        energy, contact = self.lookup(parts, lambda: _built(scene, mesh, arrays))
        if contact is not None:
            contact.swept = None  # as built: the first terms run their own broad phase
        return energy, contact


def _built(scene: Scene, mesh: Mesh, arrays: dict) -> tuple:
    """(energy, contact or None) of the sheet `mesh` with the anchors in `arrays`, built afresh."""
    energy = make_energy(scene, mesh, arrays["fixed_load"], arrays["fixed"], arrays["grip"])
    return energy, make_sheet_contact(scene, mesh)


def _rebuilt(scene: Scene, state: ShellState, mesh: Mesh, arrays: dict, phi: np.ndarray) -> tuple:
    """The energy, carried edge dofs and contact of the sheet `mesh` a break made from `state`'s
    (kept ones from `state.rebuilds` where the same sheet was cut before)."""
    energy, contact = (state.rebuilds.get(scene, mesh, arrays) if state.rebuilds is not None
                       else _built(scene, mesh, arrays))
    return energy, energy.carry_edge_dofs(state.energy.topology, phi), contact


def _inertia(sim, mass: np.ndarray, q_start: np.ndarray, x: np.ndarray, v: np.ndarray,
             x_prev: np.ndarray | None, v_prev: np.ndarray | None, h: float, K_start) -> Inertia:
    """A substep's Inertia from xₙ, vₙ (and, for `integrator = "bdf2"`, xₙ₋₁, vₙ₋₁; without them,
    in the first substep, implicit Euler's): implicit Euler x̂ = xₙ + h vₙ; BDF2 ĥ = 2h/3,
    x̃ = (4xₙ − xₙ₋₁)/3, x̂ = x̃ + ĥ (4vₙ − vₙ₋₁)/3, damping about (x̃, φₙ) (newton.py's docstring)."""
    common = dict(mass=mass, x_start=x, q_start=q_start, alpha=sim.damping_mass, beta=sim.damping_stiffness,
                  K_start=K_start)
    if sim.integrator != "bdf2" or x_prev is None:
        return Inertia(x_hat=x + h * v, h=h, **common)
    hb = 2.0 * h / 3.0
    x_ref = (4.0 * x - x_prev) / 3.0
    q_ref = np.concatenate([x_ref.ravel(), q_start[x.size:]])
    return Inertia(x_hat=x_ref + hb * (4.0 * v - v_prev) / 3.0, h=hb, q_ref=q_ref, **common)


def _history(state: ShellState) -> dict:
    """BDF2's past positions and velocities as per-vertex arrays for the remesher (none: {})."""
    return {} if state.x_prev is None else {"x_prev": state.x_prev, "v_prev": state.v_prev}


def _carried_history(arrays: dict) -> dict:
    """`_history`'s arrays out of `arrays` (the remesher's, or `_history`'s own), read-only, as
    ShellState fields (none: {})."""
    return {key: frozen(arrays[key]) for key in ("x_prev", "v_prev") if key in arrays}


@dataclass(frozen=True, eq=False)
class FrameSolve:
    """A frame's substeps solved (`_solve_frame`): the sheet at the frame's end (x, v (n, 3), phi,
    whether the last substep converged, BDF2's history), the last substep's Inertia, and the step
    record's parts they give (Newton per substep, its timings and factorizations, the loads'
    reactions, the energies, the pieces held); seconds in the substeps, in the reactions after them,
    and in contact."""

    x: np.ndarray
    v: np.ndarray
    phi: np.ndarray
    settled: bool
    x_prev: np.ndarray | None
    v_prev: np.ndarray | None
    inertia: Inertia | None
    newton: tuple
    timing: dict
    factorizations: int
    loads: tuple
    energies: dict
    n_held: int
    newton_seconds: float
    reaction_seconds: float
    contact_seconds: float


def _published(state: ShellState) -> ShellState:
    """The state as a step hands it on: its per-vertex arrays read-only."""
    return replace(state, x=frozen(state.x), v=frozen(state.v), phi=frozen(state.phi),
                   **_carried_history(_history(state)))


def _same_state(a: ShellState, b: ShellState) -> bool:
    """Whether the next step computes the same from a as from b: every field (but `ahead`) the same
    object or, for arrays, equal."""
    for f in fields(ShellState):  # a score of fields
        u, w = getattr(a, f.name), getattr(b, f.name)
        if f.name == "ahead" or u is w:
            continue
        if isinstance(u, np.ndarray) and isinstance(w, np.ndarray):
            if u.dtype != w.dtype or not np.array_equal(u, w):
                return False
        elif not (isinstance(u, (bool, int, float)) and isinstance(w, (bool, int, float)) and u == w):
            return False
    return True


def _solve_ahead(state: ShellState, scene: Scene, k: int) -> Ahead | None:
    """Frame k's substeps from `state` solving in a forked process (pipeline.sim.shell.ahead), or None
    where the trial workers do not fork (one worker), the memory budget leaves no room for it
    (pipeline.budget.solves_ahead) or k is past the scene's last step."""
    if k > scene.simulation.steps or not can_fork(worker_count()) or not solves_ahead(scene):
        return None
    factorizer = state.factorizer
    try:
        return Ahead((state, scene, k), lambda: factorizer.analyses.recording(
            lambda: _solve_frame(state, scene, k, factorizer)))
    except OSError:  # no process to be had (fork refused for memory, say): the next step solves them
        return None


def _taken_ahead(state: ShellState, scene: Scene, k: int) -> FrameSolve | None:
    """Frame k's substeps solved ahead from `state` (`_solve_ahead` in step k − 1), or None where
    there are none or they were solved from another state (they are stopped); the CHOLMOD
    permutations of the patterns they analysed are kept (`Analyses.learn`)."""
    ahead = state.ahead
    if ahead is None:
        return None
    assumed, assumed_scene, assumed_k = ahead.key
    if assumed_scene is not scene or assumed_k != k or not _same_state(state, assumed):
        ahead.cancel()
        return None
    out = ahead.take()
    if out is None:
        return None
    solved, patterns = out
    state.factorizer.analyses.learn(patterns)
    return solved


def _solve_frame(state: ShellState, scene: Scene, k: int, factorizer: Factorizer) -> FrameSolve:
    """Frame k's substeps from `state` (Newton with `factorizer`), its reactions and energies: all of
    step k before its breaks. Raises StageError (without the step number) when Newton meets a
    system it cannot solve."""
    sim = scene.simulation
    t0, contact0 = time.perf_counter(), CONTACT_TIME.seconds
    mesh, energy = state.mesh, state.energy
    n = mesh.n_nodes
    fr = _frame(scene, state, k)
    mass, f_total, free, held, n_held, ground = fr.mass, fr.f_total, fr.free, fr.held, fr.n_held, fr.ground
    static = sim.integrator == "static"
    before, after = _pose(scene, k - 1), _pose(scene, k)
    h = sim.time_step / sim.substeps
    element_size = float(np.sqrt(2.0 * energy.area.mean()))
    x, v = np.array(state.x), np.array(state.v)
    q = np.concatenate([x.ravel(), state.phi])
    newton, timing = [], {"assembly": 0.0, "solve": 0.0, "line_search": 0.0}
    factorizations = 0
    terms, inertia = (), None
    settled = state.settled
    bdf2 = sim.integrator == "bdf2"
    x_prev, v_prev = (None, None) if state.x_prev is None else (np.array(state.x_prev), np.array(state.v_prev))
    for j in range(1, sim.substeps + 1):  # loops over the frame's substeps
        s = j / sim.substeps
        target = _anchor_targets(scene, state, tuple(b + s * (a - b) for b, a in zip(before, after)))
        terms = _terms(fr, state, target)
        q_start = q.copy()
        inertia = None
        if not static:
            K_start = energy.evaluate(q_start, order=2, project=True).hess if sim.damping_stiffness > 0 else None
            inertia = _inertia(sim, mass, q_start, x, v, x_prev, v_prev, h, K_start)
            q = _newton_start(energy, q, fr, state, inertia)
        xq = q[:3 * n].reshape(n, 3)
        xq[fr.pin] = target[fr.pin]
        result = minimize(energy, q, free, f_total, inertia, sim.newton_tolerance, sim.newton_iterations,
                          element_size, factorizer, terms,
                          stress_positions=q_start[:3 * n].reshape(n, 3) if settled else None)
        settled = result.converged
        q = result.q
        x_new = q[:3 * n].reshape(n, 3)
        if bdf2:
            x_prev, v_prev = x, v
        if not static:
            v = inertia.velocity(x_new)
        x = x_new.copy()
        newton.append({"iterations": result.iterations, "residual": result.residual, "converged": result.converged})
        factorizations += result.factorizations
        for key, value in result.seconds.items():
            timing[key] += value
    phi = q[3 * n:]
    t1 = time.perf_counter()

    # Reactions: the force the supports exert on the sheet is ∇Φ at the prescribed nodes (the free
    # dofs' ∇Φ is 0 at the solution: the supports supply what the prescribed ones lack), which
    # includes the inertia and damping of the prescribed nodes' own mass in the last substep; a
    # spring grip's is its springs' pull.
    _, grad_phi, _, parts = objective(energy, q, f_total, inertia, 1, terms)
    support = grad_phi[:3 * n].reshape(n, 3).copy()
    springs = [t for t in terms if isinstance(t, GripSprings)]
    spring_energy = 0.0
    if springs:
        support[springs[0].nodes] = springs[0].force(x)[springs[0].nodes]
        spring_energy = springs[0].terms(x, 0)[0]
    loads = load_reactions(scene, support, held, state.fixed, state.fixed_load, state.grip,
                           _scaled_forces(scene, state, k), state.force_load)
    kinetic = 0.5 * float(np.sum(mass[:, None] * v * v))
    x0 = np.column_stack([mesh.rest, np.zeros(n)])
    gravity_potential = -float(np.sum(fr.f_gravity * (x - x0)))
    energies = {"membrane": parts["membrane"], "bending": parts["bending"], "kinetic": kinetic,
                "gravity": gravity_potential}
    if ground is not None or state.sheet_contact is not None:
        energies["contact"] = parts["contact"] - spring_energy
    if springs:
        energies["springs"] = spring_energy
    if ground is not None:
        loads = loads + ({"kind": "ground", "index": 0,
                          "reaction": [float(c) for c in ground.force(x).sum(axis=0)]},)

    return FrameSolve(x=x, v=v, phi=np.array(phi), settled=settled, x_prev=x_prev, v_prev=v_prev, inertia=inertia,
                      newton=tuple(newton), timing=timing, factorizations=factorizations, loads=loads,
                      energies=energies, n_held=n_held, newton_seconds=t1 - t0,
                      reaction_seconds=time.perf_counter() - t1, contact_seconds=CONTACT_TIME.seconds - contact0)


def step(state: ShellState, scene: Scene, k: int) -> tuple[ShellState, StepReport]:
    """Shell step k ≥ 1 (pure: returns the new state and what happened; the state may carry the next
    frame's substeps solving ahead, `ahead.py`). Raises StageError (without the step number) when
    Newton meets a system it cannot solve."""
    sim, mat = scene.simulation, scene.material
    t0, contact0 = time.perf_counter(), CONTACT_TIME.seconds
    mesh, energy = state.mesh, state.energy
    factorizer = state.factorizer or Factorizer()
    solved = _taken_ahead(state, scene, k)
    waited = time.perf_counter() - t0  # taking (or stopping) the substeps solved ahead
    ahead_contact = 0.0 if solved is None else solved.contact_seconds
    if solved is None:
        solved = _solve_frame(state, scene, k, factorizer)
    x, v, phi, inertia = solved.x, solved.v, solved.phi, solved.inertia
    q = np.concatenate([x.ravel(), phi])
    after = _pose(scene, k)
    frame_state = replace(state, x=x, v=v, phi=np.array(phi), factorizer=factorizer, settled=solved.settled,
                          x_prev=solved.x_prev, v_prev=solved.v_prev, ahead=None)
    t2 = t1 = time.perf_counter()
    tear = ()
    if mat.fracture_energy is None:
        # The paper's criterion: every candidate above τ is cut, the next frame relaxes the cuts.
        zeta, principal, sigma_max = _criterion(scene, energy, q, x)
        formation = make_formation(sim.seed, mat.formation_amplitude, mat.formation_length)
        candidates = fracture_candidates(scene, mesh, zeta, principal, element_factor(formation, mesh.rest, mesh.tris))
        t2 = time.perf_counter()
        values = {"x": x, "v": v, "fixed": state.fixed, "zeta_max": principal[0], "sigma_max": sigma_max,
                  **_history(frame_state)}
        breaking = Breaking(mesh, values, {"grip": state.grip, "fixed_load": state.fixed_load})
        cracks, done, ids = apply_breaks(scene, breaking, candidates, state.cracks, k)
        new_mesh, arrays = breaking.finish()
        if done:
            new_energy, phi, sheet_contact = _rebuilt(scene, state, new_mesh, arrays, phi)
            factorizer = Factorizer(factorizer.analyses)  # a new pattern: a new analysis (or a kept one)
        else:
            new_energy, sheet_contact = energy, state.sheet_contact
        new_state = replace(frame_state, mesh=new_mesh, x=frozen(arrays["x"]), v=frozen(arrays["v"]),
                            phi=frozen(np.array(phi)), energy=new_energy, fixed=arrays["fixed"],
                            fixed_load=arrays["fixed_load"], grip=arrays["grip"], cracks=cracks,
                            factorizer=factorizer, sheet_contact=sheet_contact, **_carried_history(arrays))
        zeta_max, sigma_max = arrays["zeta_max"], arrays["sigma_max"]
    else:
        ahead = _solve_ahead(_published(frame_state), scene, k + 1)  # the next frame, if none breaks
        try:
            new_state, done, ids, tear, zeta_max, sigma_max = _tear_by_energy(scene, frame_state, k, inertia, after)
        except BaseException:
            if ahead is not None:
                ahead.cancel()
            raise
        new_state = _published(new_state)
        if ahead is not None:  # the next step takes it where its state is the one assumed (`_taken_ahead`)
            if done:
                ahead.cancel()
            else:
                new_state = replace(new_state, ahead=ahead)
    if done:  # the cut sheet is not a converged solve: the next substep starts with plain Newton
        new_state = replace(new_state, settled=False)
    t3 = time.perf_counter()
    # "newton": the substeps' seconds, in the process that solved them; "ahead": the seconds this step
    # waited for them where they were solved ahead during the step before (or stopped them)
    seconds = {"newton": solved.newton_seconds, **{f"newton_{key}": value for key, value in solved.timing.items()},
               "factorizations": float(solved.factorizations), "ahead": waited,
               "tensor": solved.reaction_seconds + t2 - t1, "remesh": t3 - t2,
               "contact": CONTACT_TIME.seconds - contact0 + ahead_contact}
    report = StepReport(step=k, zeta_max=zeta_max, sigma_max=sigma_max,
                        broken=done[0] if done else None, crack_id=ids[0] if ids else None, breaks=tuple(done),
                        crack_ids=tuple(ids), held_pieces=solved.n_held, seconds=seconds, loads=solved.loads,
                        energy=solved.energies, newton=solved.newton, tear=tuple(tear))
    return new_state, report


def _gamma_factor(scene: Scene, tau_along: np.ndarray, tau_across: np.ndarray, node: int, normal: np.ndarray
                  ) -> float:
    """τ(n)/τ at `node` for the opening normal n: the fibre toughness law (pipeline.sim.material) with
    the node's formation, `node_toughness` without length scaling, by which Γ is scaled like τ."""
    mat = scene.material
    f = fibre_direction(mat)
    return float((tau_across[node] * (normal @ f) ** 2 + tau_along[node] * (normal[0] * f[1] - normal[1] * f[0]) ** 2)
                 / mat.toughness)


def _tear_candidates(scene: Scene, mesh: Mesh, cracks: tuple, zeta: np.ndarray,
                     crack_id: int | None = None) -> list[tuple[Break, float]]:
    """The trial breaks of `fracture_energy` and the factor τ(n)/τ on Γ of each: the node the paper's
    criterion picks without a threshold (the largest load ratio μ, pipeline.sim.fracture.
    toughness_principal; the largest λ_max(ζ) on an isotropic, uniform sheet) along its direction,
    and every crack tip inside the sheet along its own ζ direction, straight on, and straight on
    turned by ±KINK_DEGREES (Griffith's maximum energy release picks among them: under out-of-plane
    shear the membrane ζ at a tip is neither largest nor well directed, measured on the trouser test:
    the tip ranked 25th–79th, its eigenvector flipping between the slit's line and across it). With
    `crack_id` only that crack's tips (a lookahead's second break)."""
    mat = scene.material
    formation = make_formation(scene.simulation.seed, mat.formation_amplitude, mat.formation_length)
    factor = element_factor(formation, mesh.rest, mesh.tris)
    n = mesh.n_nodes
    tau_along, tau_across, _ = node_toughness(scene, mesh, factor, by_length=False)
    mu, normal = toughness_principal(zeta, tau_along, tau_across, fibre_direction(mat))
    used = np.zeros(n, dtype=bool)
    used[mesh.tris.ravel()] = True
    top = int(np.argmax(np.where(used, mu, -np.inf)))
    trials = [(top, np.array([-normal[top][1], normal[top][0]]))] if crack_id is None else []
    if cracks:
        index = crk.edge_index(mesh)
        for c in cracks:  # loops over the cracks (a handful), not over nodes
            if crack_id is not None and c.id != crack_id:
                continue
            sd = crk.sides(c, mesh, index)
            for end, is_tip in enumerate(sd.tips()):
                if not is_tip or len(c.groups) < 2:
                    continue
                node = int(sd.left[-1] if end else sd.left[0])
                a, b = (c.groups[-2], c.groups[-1]) if end else (c.groups[1], c.groups[0])
                ahead = mesh.rest_of(b) - mesh.rest_of(a)
                ahead = ahead / np.linalg.norm(ahead)
                e = normal[node]
                for d in (np.array([-e[1], e[0]]), ahead, _turned(ahead, KINK_DEGREES), _turned(ahead, -KINK_DEGREES)):
                    if not any(i == node and abs(d[0] * w[1] - d[1] * w[0]) < 0.17 and d @ w > 0 for i, w in trials):
                        trials.append((node, d))
    out = []
    for node, d in trials:
        nv = np.array([d[1], -d[0]])
        out.append((Break(node=node, eigenvalue=float(nv @ zeta[node] @ nv), direction=d),
                    _gamma_factor(scene, tau_along, tau_across, node, nv)))
    return out


def _turned(d: np.ndarray, degrees: float) -> np.ndarray:
    c, s = np.cos(np.radians(degrees)), np.sin(np.radians(degrees))
    return np.array([c * d[0] - s * d[1], s * d[0] + c * d[1]])


@dataclass(frozen=True)
class HopelessBelow:
    """The stop rule of a finalist's relaxation (`minimize`'s `stop`): `target` (J) the potential at
    which the trial would have released the least that matters (LOOKAHEAD_FLOOR × what it needs for
    a first break, below which it can neither break nor start a lookahead; all it needs for a
    lookahead's second break, since the pair is kept only where it releases all it needs), `start`
    (J) its potential when the relaxation begins. Newton lowers the potential step by step, by less
    and less once the cut has opened; the rule estimates what is still to come as HOPELESS_SAFETY ×
    (the iterations Newton may still take) × (the largest of the last HOPELESS_WINDOW decreases) and
    stops where even that leaves the potential above `target`, so the tear loop keeps the sheet
    the full relaxation would have left. What it released is then a lower bound, and its record
    says `"stopped": true`."""

    target: float
    start: float

    def rule(self) -> Callable[[float, int], bool]:
        """A fresh stop function for one `minimize` call (it keeps the potentials it is shown)."""
        values = [self.start]

        def stop(value: float, remaining: int) -> bool:
            values.append(value)
            if len(values) <= HOPELESS_WINDOW:
                return False
            recent = max(a - b for a, b in zip(values[-HOPELESS_WINDOW - 1:-1], values[-HOPELESS_WINDOW:]))
            return value - HOPELESS_SAFETY * remaining * max(recent, 0.0) > self.target

        return stop


@dataclass
class _Trial:
    """A trial break of `_tear_by_energy`: the cut sheet with its inertia, terms and frame, its dofs q
    (relaxed so far), the crack ids of the cut, the crack length it added (m) and Newton's iterations
    so far."""

    state: ShellState
    inertia: Inertia | None
    terms: tuple
    frame: _Frame
    q: np.ndarray
    cut_ids: list
    length: float
    iterations: int = 0
    converged: bool = False  # Newton's last relaxation of it converged
    hopeless: HopelessBelow | None = None  # the stop rule of its next relaxation
    stopped: bool = False  # its last relaxation ended by that rule


def _cut(scene: Scene, state: ShellState, k: int, inertia: Inertia | None, pose: tuple, brk: Break) -> _Trial | None:
    """The sheet cut by `brk` (unrelaxed), or None when the remesher cannot cut there."""
    values = {"x": state.x, "v": state.v, "fixed": state.fixed, **_history(state)}
    if inertia is not None:
        values.update(x_hat=inertia.x_hat, x_start=inertia.x_start)
        if inertia.q_ref is not None:
            values["x_ref"] = inertia.x_ref()
    breaking = Breaking(state.mesh, values, {"grip": state.grip, "fixed_load": state.fixed_load})
    cracks, cut, cut_ids = apply_breaks(scene, breaking, (brk,), state.cracks, k)
    if not cut:
        return None
    mesh, arrays = breaking.finish()
    energy, phi, sheet_contact = _rebuilt(scene, state, mesh, arrays, state.phi)
    trial = replace(state, mesh=mesh, x=arrays["x"], v=arrays["v"], phi=phi, energy=energy,
                    fixed=arrays["fixed"], fixed_load=arrays["fixed_load"], grip=arrays["grip"], cracks=cracks,
                    factorizer=Factorizer(state.factorizer.analyses if state.factorizer else None),
                    sheet_contact=sheet_contact, **_carried_history(arrays))
    fr = _frame(scene, trial, k)
    t_inertia = None
    if inertia is not None:
        phi_start = energy.carry_edge_dofs(state.energy.topology, inertia.q_start[3 * state.mesh.n_nodes:])
        q_start = np.concatenate([arrays["x_start"].ravel(), phi_start])
        K_start = energy.evaluate(q_start, order=2, project=True).hess if inertia.beta > 0 else None
        q_ref = None if inertia.q_ref is None else np.concatenate([arrays["x_ref"].ravel(), phi_start])
        t_inertia = replace(inertia, mass=fr.mass, x_hat=arrays["x_hat"], x_start=arrays["x_start"],
                            q_start=q_start, K_start=K_start, q_ref=q_ref)
    return _Trial(state=trial, inertia=t_inertia, terms=_terms(fr, trial, _anchor_targets(scene, trial, pose)),
                  frame=fr, q=np.concatenate([trial.x.ravel(), phi]), cut_ids=list(cut_ids),
                  length=crk.total_length(cracks) - crk.total_length(state.cracks))


def _relax(scene: Scene, trial: _Trial, iterations: int) -> float:
    """`iterations` more Newton iterations on the trial's sheet (every free dof, the loads as they
    are: a break's release flows out through the whole sheet and the spring grips, and a relaxation
    of the crack's neighbourhood alone found too little of it, README "Tearing energy"); returns
    the potential after them (J)."""
    sim = scene.simulation
    energy, fr = trial.state.energy, trial.frame
    stop = trial.hopeless.rule() if trial.hopeless is not None else None
    result = minimize(energy, trial.q, fr.free, fr.f_total, trial.inertia, sim.newton_tolerance, iterations,
                      float(np.sqrt(2.0 * energy.area.mean())), trial.state.factorizer, trial.terms, stop=stop)
    trial.q, trial.iterations, trial.converged = result.q, trial.iterations + result.iterations, result.converged
    trial.stopped = result.stopped
    return result.value


def _relaxation_inputs(trial: _Trial) -> list:
    """The arrays a trial's relaxation reads besides its energy (`_relax`): the cut sheet, its dofs,
    anchors, frame, spring targets and inertia."""
    st, fr, inertia = trial.state, trial.frame, trial.inertia
    out = [st.mesh.rest, st.mesh.tris, trial.q, st.fixed, st.fixed_load, st.grip, fr.free, fr.f_total, fr.mass,
           fr.spring_k] + [t.target for t in trial.terms if isinstance(t, GripSprings)]
    if inertia is not None:
        out += [inertia.mass, inertia.x_hat, inertia.x_start, inertia.q_start]
        out += [] if inertia.q_ref is None else [inertia.q_ref]
    return out


def _relaxes_alike(a: _Trial, b: _Trial) -> bool:
    """Whether relaxing trial b is the computation relaxing a is: the same energy (the remesher cut
    both candidates alike, so Rebuilds handed both one cut sheet's energy) and the same arrays."""
    if (a.state.energy is not b.state.energy
            or (a.iterations, a.converged, a.hopeless) != (b.iterations, b.converged, b.hopeless)):
        return False
    inputs_a, inputs_b = _relaxation_inputs(a), _relaxation_inputs(b)
    return len(inputs_a) == len(inputs_b) and all(np.array_equal(u, w) for u, w in zip(inputs_a, inputs_b))


def _relax_all(scene: Scene, trials: list, iterations: int) -> list[float]:
    """`_relax` of every trial (each in place) with `iterations` more Newton iterations, on the
    trial workers (pipeline.sim.shell.workers: the same numbers on any number of them); returns
    their potentials after (J). Trials that relax alike (`_relaxes_alike`: the criterion's node and
    a tip's direction often cut the same edges) are relaxed once and share the result, the numbers
    each would have given (10 % of the shipped `hand_tear`'s trial iterations)."""
    def run(trial: _Trial):
        contact0 = CONTACT_TIME.seconds
        value, patterns = trial.state.factorizer.analyses.recording(lambda: _relax(scene, trial, iterations))
        return (trial.q, trial.iterations, trial.converged, value, CONTACT_TIME.seconds - contact0, patterns,
                trial.stopped)

    shared = []  # per trial, the position in `unique` of the trial it is relaxed as
    unique = []
    for trial in trials:  # a handful: a round's trial breaks
        match = next((i for i, u in enumerate(unique) if _relaxes_alike(u, trial)), None)
        if match is None:
            unique.append(trial)
            trial.state.energy.prepare()  # here once (Rebuilds keeps it with the cut sheet), not in every worker
        shared.append(len(unique) - 1 if match is None else match)
    results, forked = forked_map(run, unique, worker_count())
    if forked:  # the workers' seconds in contact (CPU seconds: they ran side by side)
        CONTACT_TIME.seconds += sum(r[4] for r in results)
        _prime_recurring(unique, [r[5] for r in results])
    for trial, i in zip(trials, shared):
        q, iterations_so_far, converged, _, _, _, stopped = results[i]
        trial.q, trial.iterations, trial.converged, trial.stopped = q.copy(), iterations_so_far, converged, stopped
    return [results[i][3] for i in shared]


def _prime_recurring(trials: list, patterns: list) -> None:
    """After a round on the trial workers: the CHOLMOD analyses a worker made for a trial whose cut
    sheet was relaxed on workers in an earlier round too are made again here (`Analyses.prime`), so
    that the workers of the rounds after inherit them. A frame without a break tries the cuts of
    the frame before, so these recur frame after frame; a cut sheet's first round leaves its
    analyses to the workers (a cut that does not recur costs no analysis in the stage). The
    permutations of every pattern a worker analysed are kept here (`Analyses.learn`, supernodal
    patterns), so that the next analysis of one (a finalist's in the next round, the kept sheet's
    in the next frame) starts from it instead of from nested dissection (`PermutedAnalysis`)."""
    for trial, built in zip(trials, patterns):  # a round's trials: a handful
        analyses, rebuilds, energy = trial.state.factorizer.analyses, trial.state.rebuilds, trial.state.energy
        if rebuilds is not None and energy in rebuilds.relaxed_on_workers:
            analyses.prime(built)  # learns the permutations too
        else:
            analyses.learn(built)
        if rebuilds is not None:
            rebuilds.relaxed_on_workers.add(energy)


def _relaxed_state(trial: _Trial) -> ShellState:
    """The trial's sheet at its relaxed positions (velocities of the frame's last substep)."""
    n = trial.state.mesh.n_nodes
    x = trial.q[:3 * n].reshape(n, 3)
    v = trial.inertia.velocity(x) if trial.inertia is not None else np.zeros_like(x)
    return replace(trial.state, x=x, v=v, phi=trial.q[3 * n:])


def _best_trial(scene: Scene, state: ShellState, k: int, inertia: Inertia | None, pose: tuple, potential: float,
                zeta: np.ndarray, tear: list, crack_id: int | None = None, needed_before: float = 0.0):
    """Screen every candidate break of `state` (SCREEN_ITERATIONS), relax the FINALISTS best up to
    RELAX_ITERATIONS (unless the best released less than SCREEN_FLOOR of the lookahead's floor) and
    return the best of them as (break, record, trial), or None. Releases are
    measured from `potential`, the potential before the first break of a lookahead; needed_before
    (J) is what its earlier breaks need. Every trial's record is appended to `tear`."""
    sim, mat = scene.simulation, scene.material
    screen = min(SCREEN_ITERATIONS, sim.newton_iterations)
    cuts = []
    for brk, ratio in _tear_candidates(scene, state.mesh, state.cracks, zeta, crack_id):  # a few trials
        trial = _cut(scene, state, k, inertia, pose, brk)
        if trial is not None and trial.length > 0.0:
            cuts.append((brk, ratio, trial))
    trials = []
    for (brk, ratio, trial), value in zip(cuts, _relax_all(scene, [c[2] for c in cuts], screen)):
        needed = needed_before + mat.fracture_energy * ratio * mat.thickness * trial.length
        record = {"node": brk.node, "direction": [float(c) for c in brk.direction], "length": trial.length,
                  "released": potential - value, "needed": needed, "kept": False, "stopped": False}
        record["iterations"] = trial.iterations
        tear.append(record)
        trials.append((brk, record, trial))
    trials.sort(key=lambda t: -t[1]["released"] / t[1]["needed"])  # stable: candidate order on ties
    more = min(RELAX_ITERATIONS, sim.newton_iterations) - screen
    if trials and trials[0][1]["released"] < SCREEN_FLOOR * LOOKAHEAD_FLOOR * trials[0][1]["needed"]:
        more = 0  # none can break: the screened release is too far below (SCREEN_FLOOR)
    going_on = [t for t in trials[:FINALISTS] if more > 0 and not t[2].converged]
    # stop where it cannot matter (HopelessBelow): below the lookahead's floor for a first break, below
    # its whole need for a lookahead's second (the pair is kept only where it releases all it needs)
    floor = LOOKAHEAD_FLOOR if crack_id is None else 1.0
    for _, record, trial in going_on:
        trial.hopeless = HopelessBelow(target=potential - floor * record["needed"],
                                       start=potential - record["released"])
    for (_, record, trial), value in zip(going_on, _relax_all(scene, [t[2] for t in going_on], more)):
        record["released"] = potential - value
        record["stopped"] = trial.stopped
    for _, record, trial in trials[:FINALISTS]:
        record["iterations"] = trial.iterations
    if not trials:
        return None
    return max(trials[:FINALISTS], key=lambda t: t[1]["released"] / t[1]["needed"])


def _tear_by_energy(scene: Scene, state: ShellState, k: int, inertia: Inertia | None, pose: tuple):
    """`[material] fracture_energy` Γ: Griffith's criterion on the paper's candidates, over a finite
    advance of one or two breaks (README "Tearing energy"). Each trial break (`_tear_candidates`) is
    cut by the remesher from the same sheet and the cut sheet relaxed by SCREEN_ITERATIONS of Newton
    on the frame's last substep (every free dof, the loads as they are: prescribed grips stay where
    they are, spring grips keep pulling); the FINALISTS trials whose potential fell most per
    Γ(n) t ℓ (ℓ the rest length of crack it added) are relaxed up to RELAX_ITERATIONS, and the best
    is kept if its potential fell by at least Γ(n) t ℓ. If it fell by less, but by at least
    LOOKAHEAD_FLOOR of that, the best is extended by the best second break at the tips of the crack
    it grew (the lookahead), and the two are kept if together they released at least what they need
    together: a single node's release depends on the mesh around it (on the grid of alternating
    diagonals the two kinds of node release 1.00 and 0.86 × the trouser test's 2 F ℓ), and a crack
    that can only advance one node at a time is held back by the weaker kind. Otherwise the sheet stays uncut. Kept breaks are followed by new trials on the
    relaxed sheet, up to `max_breaks_per_step` kept breaks. Returns the state, the breaks and crack
    ids, the step record's "tear" entries (every trial; a lookahead's second record's "released" and
    "needed" are the pair's) and the final sheet's ζ and σ maxima per node."""
    sim = scene.simulation
    fr = _frame(scene, state, k)
    terms = _terms(fr, state, _anchor_targets(scene, state, pose))
    q = np.concatenate([state.x.ravel(), state.phi])
    zeta, principal, sigma_max = _criterion(scene, state.energy, q, state.x)
    done, ids, tear = [], [], []
    while len(done) < sim.max_breaks_per_step:  # loops over this step's kept breaks
        potential = objective(state.energy, q, fr.f_total, inertia, 0, terms)[0]
        best = _best_trial(scene, state, k, inertia, pose, potential, zeta, tear)
        if best is None:
            break
        chain = [best]
        ratio = best[1]["released"] / best[1]["needed"]
        if LOOKAHEAD_FLOOR <= ratio < 1.0 and len(done) + 2 <= sim.max_breaks_per_step:
            _, record, trial = best
            relaxed = _relaxed_state(trial)
            second = _best_trial(scene, relaxed, k, trial.inertia, pose, potential,
                                 _criterion(scene, relaxed.energy, trial.q, relaxed.x)[0], tear,
                                 crack_id=trial.cut_ids[0], needed_before=record["needed"])
            if second is None:
                break
            chain.append(second)
        if chain[-1][1]["released"] < chain[-1][1]["needed"]:
            break
        for brk, record, trial in chain:
            record["kept"] = True
            done.append(brk)
            ids.extend(trial.cut_ids)
        trial = chain[-1][2]
        state, inertia, terms, q, fr = _relaxed_state(trial), trial.inertia, trial.terms, trial.q, trial.frame
        zeta, principal, sigma_max = _criterion(scene, state.energy, q, state.x)
    return state, done, ids, tear, principal[0], sigma_max
