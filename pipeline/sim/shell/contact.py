"""Contact of the shell with a ground plane (`[simulation] ground`, height z in m): a barrier on
the free nodes' height above it, in Newton's objective, and a line-search bound that no step may
cross (continuous collision detection against a plane is exact per node: a triangle whose corners
stay above a plane stays above it).

The barrier is IPC's (Li et al. 2020), per node i at distance d = z − ground:

    B_i(d) = κ_i · b(d),   b(d) = −(d − d̂)² ln(d / d̂)  for 0 < d < d̂,  0 for d ≥ d̂,

C² at d̂, convex, infinite at d = 0, so a converged step never touches the plane. d̂ (the contact
distance) is the sheet's thickness: resting paper floats at most one thickness above the ground.
κ_i = CONTACT_STIFFNESS · m_i |g| / d̂ (m_i the node's lumped mass, |g| at least 1 m/s²): at d = d̂/2
the barrier pushes with 1.19 κ_i d̂ = 11.9 × the node's weight, so a resting sheet's weight is carried
between d̂/2 and d̂, and loads far above its weight push it closer, never through.

The sheet's pieces and folds (`[simulation] contact`) meet through ipctk's barrier and continuous
collision detection (`SheetContact`, below). Not here: friction.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from functools import wraps

import numpy as np

from pipeline.sim.shell import kernels

CONTACT_STIFFNESS = 10.0
STEP_FRACTION = 0.9  # a step moves a node at most this fraction of its distance towards the plane


@dataclass(frozen=True)
class Ground:
    """A ground plane at `height` (m, along z) acting on the nodes `active` (n,) bool with barrier
    weights `stiffness` (n,) N/m and contact distance `dhat` (m)."""

    height: float
    dhat: float
    stiffness: np.ndarray
    active: np.ndarray

    def distance(self, x: np.ndarray) -> np.ndarray:
        """(n,) height of the nodes (n, 3) above the plane, m."""
        return x[:, 2] - self.height

    def energy(self, x: np.ndarray) -> float:
        """Σ κ_i b(d_i) over the active nodes, J; +inf when one is on or below the plane."""
        d = self.distance(x)[self.active]
        if (d <= 0).any():
            return float("inf")
        near = d < self.dhat
        dn = d[near]
        return float(np.sum(self.stiffness[self.active][near] * -(dn - self.dhat) ** 2 * np.log(dn / self.dhat)))

    def derivatives(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(n,) ∂B/∂z_i and (n,) ∂²B/∂z_i² (the barrier acts on z alone; 0 for inactive or far nodes).
        Call only where the energy is finite."""
        d = self.distance(x)
        near = self.active & (d < self.dhat)
        g = np.zeros(len(d))
        H = np.zeros(len(d))
        dn, k, r = d[near], self.stiffness[near], d[near] - self.dhat
        log = np.log(dn / self.dhat)
        g[near] = k * -(2.0 * r * log + r * r / dn)
        H[near] = k * -(2.0 * log + 4.0 * r / dn - r * r / (dn * dn))
        return g, H

    def max_step(self, x: np.ndarray, dx: np.ndarray) -> float:
        """The largest α ≤ 1 with which x + α dx keeps every active node above the plane, at least
        (1 − STEP_FRACTION) of its distance."""
        d = self.distance(x)
        down = self.active & (dx[:, 2] < 0)
        if not down.any():
            return 1.0
        return float(min(1.0, np.min(STEP_FRACTION * d[down] / -dx[down, 2])))

    def terms(self, x: np.ndarray, order: int):
        """(energy, (3n,) gradient or None, (3n, 3n) sparse Hessian or None) at x (n, 3), as Newton
        takes every contact term; energy +inf (and no derivatives) at or below the plane."""
        import scipy.sparse as sp

        value = self.energy(x)
        if order < 1 or not np.isfinite(value):
            return value, None, None
        g, H = self.derivatives(x)
        grad = np.zeros(3 * len(x))
        grad[2::3] = g
        hess = None
        if order >= 2:
            diag = np.zeros(3 * len(x))
            diag[2::3] = H
            hess = sp.diags(diag, format="csr")
        return value, grad, hess

    def force(self, x: np.ndarray) -> np.ndarray:
        """(n, 3) the force the ground exerts on each node, N (+z)."""
        out = np.zeros((len(x), 3))
        out[:, 2] = -self.derivatives(x)[0]
        return out


def ground_for(height: float | None, thickness: float, mass: np.ndarray, gravity: np.ndarray,
               active: np.ndarray) -> Ground | None:
    """The Ground of a step (None without `[simulation] ground`): d̂ = the sheet's thickness, κ_i from
    the nodes' lumped masses (n,) kg and gravity (3,) m/s²; `active` (n,) bool: the free nodes."""
    if height is None:
        return None
    g = max(float(np.linalg.norm(gravity)), 1.0)
    return Ground(height=float(height), dhat=float(thickness),
                  stiffness=CONTACT_STIFFNESS * np.asarray(mass, np.float64) * g / thickness, active=active)


# --- contact between the sheet's own pieces and folds (ipctk) ---------------------------------------
# Vertex pairs closer than this × the longest edge in rest space never collide. ipctk keeps a
# candidate pair of primitives when any of their vertex pairs may collide, so the radius must cover
# every vertex pair of two primitives that touch in rest space (a cut's two coincident copies: at most
# two edge lengths apart): primitives within about half a radius of each other are not tested.
EXCLUSION = 2.5
# A line search's continuous collision detection sweeps every node at most this many exclusion
# radii (EXCLUSION × the longest rest edge); a longer Newton step starts its line search at the
# length that reaches it. The broad phase's candidates grow with the swept volume: in `hand_tear`
# at 10k triangles with contact a trial break's Newton step that moved a node 28 cm (the sheet is
# 30 cm wide) swept 21.5M candidate pairs, 5.4 s to find and 10 s of CCD, and each barrier
# evaluation of its line search went through them again (40 s of that frame's tear loop against
# 4 s in the frames before); steps of 1–3 radii swept a median 580 pairs at 1.2k triangles, 3800 at
# 10k. The line search cannot take such a step anyway: capped, those frames kept their bytes.
MAX_SWEEP = 3.0


def _unit_pair_force(dhat: float) -> float:
    """The force (N) ipctk's barrier with stiffness 1 exerts on a vertex d̂/2 above the middle of a
    unit triangle: the scale that converts a target force into ipctk's stiffness, whatever the
    library's barrier convention (it works on squared distances)."""
    import ipctk

    V = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.25, 0.25, 0.5 * dhat]])
    F = np.array([[0, 1, 2]], np.int32)
    mesh = ipctk.CollisionMesh(V, ipctk.edges(F), F)
    collisions = ipctk.NormalCollisions()
    collisions.build(mesh, V, dhat)
    g = ipctk.BarrierPotential(dhat, 1.0).gradient(collisions, mesh, V)
    return float(abs(g[11]))


def _python_filter(near: np.ndarray, n: int):
    """ipctk's collision filter over n vertices as a Python function: False for the excluded pairs
    `near` (k, 2) and for a vertex with itself. ipctk calls it for every vertex pair of every pair
    of boxes it meets, so it is one set lookup of both orders of every pair, and the set is made at
    its first call (100 ms at 10k triangles): this class's own broad phases use the sparse filter
    (`SheetContact._broad_phase_mesh`), so only ipctk queries from outside call this one."""
    excluded = None

    def can_collide(i: int, j: int) -> bool:
        nonlocal excluded
        if excluded is None:
            excluded = set((near[:, 0] * n + near[:, 1]).tolist()) | set((near[:, 1] * n + near[:, 0]).tolist())
            excluded.update(range(0, n * n, n + 1))
        return i * n + j not in excluded

    return can_collide


class Stopwatch:
    """Seconds this process has spent in the sheet's contact (ipctk: building the contact mesh and
    its filter, barrier terms, continuous collision detection), for the step timings and `make
    bench`: a step reads it before and after (`seconds`). Only timings: nothing it holds reaches a file."""

    def __init__(self):
        self.seconds = 0.0

    def timed(self, method):
        @wraps(method)
        def run(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return method(*args, **kwargs)
            finally:
                self.seconds += time.perf_counter() - t0
        return run


CONTACT_TIME = Stopwatch()


@dataclass
class SheetContact:
    """Barrier contact between the sheet's triangles (ipctk: IPC's barrier, continuous collision
    detection, Li et al. 2020), for the pieces of a torn sheet and its folds. Pairs of primitives
    whose vertices all lie within EXCLUSION × the longest edge of each other in rest space are not
    tested (neighbours, and the two coincident copies of every cut), so a crack's own sides may pass
    each other within about one such radius of the crack. d̂ = the sheet's thickness; the stiffness
    makes one vertex–face pair at d̂/2 push with CONTACT_STIFFNESS × the mean node weight. ipctk runs
    on one thread, so its sums (and our bytes) do not depend on the machine's cores."""

    mesh: object
    potential: object
    dhat: float
    radius: float  # m: EXCLUSION × the longest rest edge, the rest-space radius of excluded pairs
    # for the compiled broad phase (`kernels.any_candidate`; None without numba): the mesh's edges
    # (k, 2) and faces (m, 3), the rest positions (n, 2)
    primitives: tuple | None = field(default=None, repr=False, compare=False)
    # (lo, hi, candidates) of the last `max_step`: the candidates of its swept boxes inflated by d̂/2,
    # which hold every pair closer than d̂ at any x between lo and hi (n, 3) (`_collisions`)
    swept: tuple | None = field(default=None, repr=False, compare=False)
    # (k, 2) the excluded vertex pairs (i < j) until `_broad_phase_mesh` installs their sparse filter
    excluded: np.ndarray | None = field(default=None, repr=False, compare=False)

    @classmethod
    @CONTACT_TIME.timed
    def build(cls, rest: np.ndarray, tris: np.ndarray, thickness: float, mass: np.ndarray,
              gravity: np.ndarray) -> "SheetContact":
        import ipctk
        from scipy.spatial import cKDTree

        ipctk.set_num_threads(1)
        rest = np.asarray(rest, np.float64)
        F = np.ascontiguousarray(tris, np.int32)
        V0 = np.column_stack([rest, np.zeros(len(rest))])
        E = ipctk.edges(F)
        mesh = ipctk.CollisionMesh(V0, E, F)
        edge = float(np.linalg.norm(rest[E[:, 1]] - rest[E[:, 0]], axis=1).max())
        near = cKDTree(rest).query_pairs(EXCLUSION * edge, output_type="ndarray")  # (k, 2), i < j
        mesh.can_collide = ipctk.CollisionFilter(_python_filter(near, len(rest)))
        g = max(float(np.linalg.norm(gravity)), 1.0)
        stiffness = CONTACT_STIFFNESS * float(np.mean(mass)) * g / _unit_pair_force(thickness)
        primitives = None
        if kernels.AVAILABLE:
            primitives = (np.ascontiguousarray(E, np.int64), np.ascontiguousarray(F, np.int64),
                          np.ascontiguousarray(rest))
        return cls(mesh=mesh, potential=ipctk.BarrierPotential(thickness, stiffness), dhat=float(thickness),
                   radius=EXCLUSION * edge, primitives=primitives, excluded=near)

    def _broad_phase_mesh(self):
        """`mesh`, its filter ipctk's C++ sparse one (`make_sparse_filter` over the excluded pairs,
        installed at the first call), for ipctk's own broad phase. It answers as the Python filter
        `build` installs, without a call into Python per vertex pair: where the compiled broad phase
        finds a candidate (`_quiet`), a line search's broad phase on `hand_tear`'s 10k sheet asked
        the filter 1.6M times, 0.55–0.86 s with the Python filter against 0.09–0.11 s with the sparse
        one; building its map takes 0.1–0.2 s, so it is built only for a mesh that needs it."""
        if self.excluded is not None:
            import ipctk

            near, self.excluded = self.excluded, None
            n = self.mesh.num_vertices
            pairs = dict.fromkeys(zip(near[:, 0].tolist(), near[:, 1].tolist()), False)
            pairs.update(dict.fromkeys(zip(range(n), range(n)), False))  # a vertex with itself
            self.mesh.can_collide = ipctk.make_sparse_filter(pairs, True)
        return self.mesh

    def _quiet(self, lo: np.ndarray, hi: np.ndarray, inflation: float) -> bool:
        """True where no pair of primitives can be a broad-phase candidate of ipctk's for the vertex
        boxes [lo, hi] (n, 3) inflated by `inflation` (m), so that ipctk's candidates are empty and
        need not be built: the compiled broad phase (`kernels.any_candidate`; conservative, a pair it
        cannot rule out means False, and False leaves the answer to ipctk). It asks ipctk's question
        without a Python call of the filter per vertex pair: on `hand_tear`'s 10k-triangle sheet
        7.4–10 against 23–33 ms for ipctk's with its filter (ipctk's C++ sparse filter measured as
        slow, 23.5 ms, and without a filter 10 ms); the bytes are the same (tests/sim/shell/
        test_contact.py)."""
        if self.primitives is None:
            return False
        pad = inflation * (1.0 + 1e-6)  # margins over the rounding of ipctk's boxes and of the radius
        edges, faces, rest = self.primitives
        return not kernels.any_candidate(np.ascontiguousarray(lo - pad), np.ascontiguousarray(hi + pad), edges, faces,
                                         rest, (self.radius * (1.0 - 1e-6)) ** 2)

    def _collisions(self, x: np.ndarray):
        import ipctk

        collisions = ipctk.NormalCollisions()
        X = np.asfortranarray(x)
        if self.swept is not None and self.swept[0].shape == x.shape and bool(
                np.all(x >= self.swept[0]) and np.all(x <= self.swept[1])):
            # x lies in the last line search's swept boxes: its candidates hold every active pair
            # (a fresh broad phase would find the same ones; ipctk's own build inflates by d̂/2 too)
            collisions.build(self.swept[2], self.mesh, X, self.dhat)
        elif self._quiet(x, x, self.dhat):  # no candidate within d̂ (ipctk's build inflates by d̂/2)
            collisions.build(ipctk.Candidates(), self.mesh, X, self.dhat)
        else:
            collisions.build(self._broad_phase_mesh(), X, self.dhat)
        return collisions

    @CONTACT_TIME.timed
    def terms(self, x: np.ndarray, order: int):
        """(energy J, (3n,) gradient or None, (3n, 3n) sparse Hessian (PSD, clamped per collision) or
        None) at positions x (n, 3); energy +inf when two primitives touch."""
        import ipctk

        X = np.asfortranarray(x)
        collisions = self._collisions(x)
        value = float(self.potential(collisions, self.mesh, X))
        if order < 1 or not np.isfinite(value):
            return value, None, None
        grad = np.asarray(self.potential.gradient(collisions, self.mesh, X))
        hess = self.potential.hessian(collisions, self.mesh, X, ipctk.PSDProjectionMethod.CLAMP) if order >= 2 else None
        return value, grad, hess

    @CONTACT_TIME.timed
    def max_step(self, x: np.ndarray, dx: np.ndarray) -> float:
        """The largest α ≤ 1 with no contact on the straight path x → x + α dx (ipctk's CCD), and
        with no node moved further than MAX_SWEEP × `radius`."""
        import ipctk

        # One broad phase per line search: the swept boxes inflated by d̂/2 give the CCD's candidates
        # and every active pair of the barrier terms at the points the line search tries (`swept`).
        # Additive CCD (Li et al. 2021): conservative like the default Tight-Inclusion CCD, and 150x
        # faster where a step does meet contact (0.04 against 5.8 s on the test's eight slowest steps).
        reach = float(np.sqrt(np.max(np.sum(dx * dx, axis=1), initial=0.0)))  # m: the farthest node's move
        cap = min(1.0, MAX_SWEEP * self.radius / reach) if reach > 0.0 else 1.0
        end = x + cap * dx
        X0, X1 = np.asfortranarray(x), np.asfortranarray(end)
        lo, hi = np.minimum(x, end), np.maximum(x, end)
        candidates = ipctk.Candidates()
        if not self._quiet(lo, hi, 0.5 * self.dhat):
            candidates.build(self._broad_phase_mesh(), X0, X1, 0.5 * self.dhat, ipctk.LBVH())
        self.swept = (lo, hi, candidates)
        return cap * float(candidates.compute_collision_free_stepsize(self.mesh, X0, X1, 0.0, ipctk.AdditiveCCD()))
