"""Newton's method on the shell's incremental potential, with a backtracking line search and sparse
Cholesky factors (CHOLMOD when scikit-sparse is installed, else SuperLU).

One implicit Euler substep of length h minimises (Codim-IPC's form, with Rayleigh damping added)

    Φ(q) = E(q) − fᵀx + 1/(2h²) ‖x − x̂‖²_M + α/(2h) ‖x − xₙ‖²_M + β/(2h) (q − qₙ)ᵀ Kₙ (q − qₙ),

x̂ = xₙ + h vₙ, M the lumped mass, E the elastic energy (pipeline.sim.shell.energy) plus the contact
barriers (pipeline.sim.shell.contact: the ground, the sheet's pieces; no line-search step goes into
contact), f the applied forces and gravity, α the mass- and β the stiffness-proportional damping
(Kₙ the projected Hessian at the substep's start). Its stationarity condition is the implicit Euler
update
M (vₙ₊₁ − vₙ)/h = f − ∇E(xₙ₊₁) − α M vₙ₊₁ − β Kₙ vₙ₊₁. The static integrator drops the inertia and
damping terms (Φ = E − fᵀx). BDF2 (second order) is the same Φ with h → ĥ = 2h/3, x̂ = x̃ + ĥ ṽ,
x̃ = (4xₙ − xₙ₋₁)/3, ṽ = (4vₙ − vₙ₋₁)/3, and the damping terms about q̃ = (x̃, φₙ) instead of qₙ
(`Inertia.q_ref`): its stationarity condition is M (vₙ₊₁ − ṽ)/ĥ = f − ∇E − α M vₙ₊₁ − β Kₙ vₙ₊₁
with vₙ₊₁ = (x − x̃)/ĥ = (3xₙ₊₁ − 4xₙ + xₙ₋₁)/(2h).

Prescribed dofs (fixed and gripped nodes, held pieces) are set to their targets before the first
iteration and never move; the others are free. Every iteration solves (H_ff + μI) Δ = −g_f with the
exact Hessian when that is positive definite, else with the element-wise PSD-projected one (either
gives a descent direction), and halves the step until Φ decreases (Armijo). The exact Hessian
first, because the projected one is stiffer than the sheet in its soft bending modes wherever the
membrane is compressed (the clamped negative curvature of compressed elements is of the order of the
bending stiffness), and Newton then converges only linearly with full steps: on hand_tear at 192
triangles (no contact, 3 frames) the exact Hessian was definite at 289 of 320 iterations and the
frames took 36+23, 20+19 and 17+12 iterations instead of 50+39, 38+38 and 38+44; on drape at 1k
triangles its frames 2 and 3 took 41 and 97 instead of 44 and 123. An indefinite exact Hessian costs
one factorization more (CHOLMOD stops at the first non-positive pivot) and the projected Hessian,
which is built from the exact evaluation's element pass and contact terms (`objective(...,
fallback=True)`: the Gauss–Newton bending and the clamped membrane from the kinematics, membrane and
second fundamental form already computed; at 10k triangles about 0.1 s against 0.24 s for a second
evaluation).
μ is a proximal shift, 1e-12 of the largest diagonal entry, that vanishes at the solution
(it moves the iterate, not the minimum) and makes the zero-stiffness modes of a static sheet (a flat
membrane rotating about the line of two anchors) solvable; it grows 100-fold when a factorization
meets a non-positive pivot. Newton stops when the largest position update is below `tolerance` (m)
and the largest edge-dof update times the mean element size is too.

Mixed iterations (the MIP Newton of Magisano, Leonetti and Garcea, "How to improve efficiency and
robustness of the Newton method in geometrically nonlinear structural problem discretized via
displacement-based finite elements", CMAME 315, 2017). Paper's membrane is about 10⁵ times
stiffer than its bending at the element scale, and a Newton step that moves the sheet
out of plane by more than about its thickness stretches the membrane to second order; the
Hessian at that point carries the spurious stress in its geometric stiffness g_iᵀ S g_j, and
Newton crawls back in steps of about the thickness (0.1 mm on paper), whatever the substep or the
tolerance (drape at 816 triangles, frames 1–4: 25–76 factorizations a frame at 1, 2, 4 or 8
substeps, and as many at a tolerance of 1e-5 m as at 1e-6). Treating the membrane stress S as an
unknown of its own (Hellinger–Reissner), condensed per face, leaves the right-hand side the displacement
residual and changes only the stress in the geometric stiffness: S starts at the stress of the
converged start of the substep (`stress_positions`: not of Newton's start, the predictor x̂,
whose stretch is spurious too) and follows each step by S ← S + α (D (ε + B Δx) − S) (the strain
linearized at the step's start, `ShellEnergy.linearized_stress`; α the line search's length).
Mixed iterations go on while their steps are at least MIXED_BELOW × tolerance; then chord steps on
the last mixed factor (by then S is within the step's linearization of S(x)) or exact iterations
end the solve, under the same tests as before. Measured on the drape (4 substeps a frame), old code
then new on a quiet machine: at 10k triangles frames 1–5 took 27/41/31/25/16 → 15/22/12/8/8
factorizations and 17.7/24.2/16.2/12.2/7.6 → 11.3/12.8/7.4/4.9/4.6 s of Newton; at 816 triangles
frames 1–6 185 → 79 factorizations; once the sheet swings smoothly a substep takes two (a mixed
step from x̂, a second one below 100 × tolerance, a chord step that ends it). The positions stay
within the tolerance of a solve at 1e-9 m (the tests' swinging sheet: 9e-7 m from a solve at
1e-10 m, where plain Newton stopped 75 µm off, its steps crawling below the tolerance) except
where the buckled sheet has two minima: at 816 triangles frame 3 found one 0.42 mm from plain Newton's (the same
0.42 mm at a tolerance of 1e-9 m, so another minimum, not an error), 10–30 µm apart by frame 6.
First iterations alone mixed (exact ones after) gained as much on the drape but lost elsewhere
(49 → 66 factorizations on the test's randomly loaded sheet, where carrying the stress took 7).

The endgame reuses the last factorization: once a full step is below CHORD_BELOW × tolerance the
next iterations are chord steps (the L-BFGS step on the kept factor, `_chord_step`: a gradient and
a back-substitution instead of a Hessian and a factorization) while each shrinks to CHORD_RATIO of
the step before; a chord step stops Newton only when the error its contraction leaves is below
CHORD_ERROR × tolerance too. The iteration limit counts the factorizing iterations; the chord
steps come on top, as many again at most. Measured on the drape at 10k triangles (3 frames, 12 substeps):
123 → 99 factorizations and 111 → 137 iterations, the frames 88.5 → 75.8 s, the same positions to
3.5e-7 m. Reusing the factor from the first iteration on instead (L-BFGS, refreshed only when a
step did not shrink to 1.5x the one before) gained 7 % at 10k (75.3 → 70.1 s for the 3 frames,
on another day) and lost at 1.3k (15.9 → 16.2 s for 6 frames): far from the solution the kept
factor is a poor model and the iterations multiply (355 against 111 at 10k).
"""
from __future__ import annotations

import time
import zlib
from dataclasses import dataclass
from typing import Callable

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu

from pipeline.errors import StageError
from pipeline.sim.solver import (SIMPLICIAL_BELOW, cholmod_available, definite_cholesky, diagonal_positions,
                                 same_pattern)

ARMIJO = 1e-4
MAX_HALVINGS = 30
PROXIMAL = 1e-12
# Gauss–Newton for the bending term (PSD by construction) with the membrane's element Hessian
# eigen-clamped: 2.5x cheaper to evaluate than clamping the whole 21-dof element at 10k triangles
# (0.24 against 0.61 s), and in shell_pull's wrinkling sheet it took about as many iterations.
PROJECTION = "gauss-newton"
# Newton's endgame reuses its last factorization: once a full step is below CHORD_BELOW × tolerance,
# the next steps are chord steps, each the L-BFGS step (`_chord_step`) on that factor with the
# gradient differences of the steps since (the quasi-Newton form of Liu et al., "Quasi-Newton
# Methods for Real-Time Simulation of Hyperelastic Materials", 2017), at the cost of a gradient
# and a back-substitution instead of a Hessian and a factorization; a chord step that did not
# shrink to CHORD_RATIO of the step before, or does not descend, is followed by a fresh
# factorization.
CHORD_BELOW = 100.0
CHORD_RATIO = 0.5
# A chord step ends Newton only when it is below tolerance and the error its contraction leaves
# (`_chord_error`) is below CHORD_ERROR × tolerance: a chord step converges linearly, where the
# full Newton step below tolerance leaves an error of the order of its square.
CHORD_ERROR = 0.1
LBFGS_PAIRS = 8
# Newton's mixed iterations (the membrane stress an unknown of its own) last while the steps are at
# least MIXED_BELOW × tolerance; then chord steps on the last mixed factor or exact iterations follow
# (only they end Newton).
MIXED_BELOW = 100.0
# Newton meets a non-finite potential or gradient at an iterate it accepted (not a line search's trial
# point, which is refused) only where float64 overflows, or where the prescribed dofs, which no barrier
# holds back, moved the sheet into contact with itself (its start is otherwise kept out of contact):
NOT_FINITE = ("the shell's potential or its gradient is not finite at a Newton iterate (float64 overflows: "
              "[material] youngs_modulus, thickness or density, or the loads, far too large for the sheet)")
IN_CONTACT = ("a Newton iterate of the shell is in contact (the contact barrier is infinite there): the grips "
              "or clamps moved the sheet's pieces into each other; slow the grips' paths or add substeps")


@dataclass(frozen=True)
class Inertia:
    """The dynamic terms of a substep: mass (n,) kg per node, predictor x̂ (n, 3) m, start xₙ (n, 3)
    and qₙ (dofs), step h (s), damping α (1/s) and β (s) with Kₙ (the projected Hessian at qₙ, or
    None when β = 0). q_ref (dofs): the reference q̃ of the velocity v = (x − x̃)/h and of the damping
    terms where it is not qₙ (BDF2: x̃ = (4xₙ − xₙ₋₁)/3, φ̃ = φₙ, h = 2/3 of the substep); None: qₙ
    (implicit Euler)."""

    mass: np.ndarray
    x_hat: np.ndarray
    x_start: np.ndarray
    q_start: np.ndarray
    h: float
    alpha: float = 0.0
    beta: float = 0.0
    K_start: sp.csr_matrix | None = None
    q_ref: np.ndarray | None = None

    def x_ref(self) -> np.ndarray:
        """(n, 3) m: x̃, the positions the velocity is taken from."""
        return self.x_start if self.q_ref is None else self.q_ref[:self.x_start.size].reshape(self.x_start.shape)

    def velocity(self, x: np.ndarray) -> np.ndarray:
        """(n, 3) m/s: the substep's velocity at positions x (n, 3), (x − x̃)/h."""
        return (x - self.x_ref()) / self.h


@dataclass(frozen=True)
class NewtonResult:
    q: np.ndarray
    iterations: int
    residual: float  # N: the largest free entry of ∇Φ at the result
    converged: bool
    factorizations: int
    seconds: dict
    value: float  # J: Φ at q (the same number objective(..., order=0) gives there)
    stopped: bool = False  # ended by `minimize`'s stop rule


class ArrayCache:
    """The values built for the last KEPT keys made of arrays (compared by content; a CRC of each
    first), the most recently used kept longest; `hits` counts the values handed out again. For
    what depends on its key alone, so that a kept value is what a fresh build gives."""

    KEPT = 8

    def __init__(self, kept: int | None = None):
        self._entries = []  # [(key, arrays, value)], the most recently used last
        self.hits = 0
        self.kept = self.KEPT if kept is None else kept

    @staticmethod
    def _key(arrays: tuple, extra: tuple) -> tuple:
        return extra + tuple((a.shape, a.dtype.str, zlib.crc32(np.ascontiguousarray(a).tobytes())) for a in arrays)

    def find(self, arrays: tuple, extra: tuple = ()):
        """The value kept for `arrays` (and the hashable `extra`), or None."""
        return self._find(self._key(arrays, extra), arrays)

    def store(self, arrays: tuple, value, extra: tuple = ()) -> None:
        """Keep `value` for `arrays` (and `extra`), the most recently used."""
        self._store(self._key(arrays, extra), arrays, value)

    def lookup(self, arrays: tuple, build: Callable[[], object], extra: tuple = ()):
        """The value kept for `arrays` (and the hashable `extra`), else build() kept (the key's
        checksums computed once for both)."""
        key = self._key(arrays, extra)
        value = self._find(key, arrays)
        if value is None:
            value = build()
            self._store(key, arrays, value)
        return value

    def _find(self, key: tuple, arrays: tuple):
        for i, (k, kept, value) in enumerate(self._entries):
            if k == key and all(np.array_equal(a, b) for a, b in zip(kept, arrays)):
                self._entries.append(self._entries.pop(i))
                self.hits += 1
                return value
        return None

    def _store(self, key: tuple, arrays: tuple, value) -> None:
        self._entries.append((key, tuple(np.array(a) for a in arrays), value))
        del self._entries[:max(len(self._entries) - self.kept, 0)]


class PermutedAnalysis:
    """CHOLMOD's supernodal analysis of a pattern from the fill-reducing permutation `perm` that its
    nested dissection found before (in this process or in a trial worker): the matrix is permuted
    here (one gather per factorization through `take`) and analysed in CHOLMOD's natural order.
    The factor is the one nested dissection's analysis gives, bit for bit, and so are the solves
    (tests/sim/shell/test_factorizer.py); at 10k triangles the analysis takes about a tenth of
    nested dissection's 0.22–0.3 s. Supernodal only: CHOLMOD's simplicial factor of the permuted
    matrix sums in another order (round-off apart)."""

    def __init__(self, indptr: np.ndarray, indices: np.ndarray, perm: np.ndarray):
        from sksparse.cholmod import analyze

        n = len(indptr) - 1
        self.perm = np.asarray(perm, dtype=np.int64)
        inverse = np.empty(n, dtype=np.int64)
        inverse[self.perm] = np.arange(n)
        rows, cols = inverse[indices], inverse[np.repeat(np.arange(n), np.diff(indptr))]
        # the lower triangle of P A Pᵀ, its entries numbered by their place in A's data (exact in float64)
        numbers = sp.csc_matrix((np.arange(1, len(indices) + 1, dtype=np.float64),
                                 (np.maximum(rows, cols), np.minimum(rows, cols))), shape=(n, n))
        numbers.sort_indices()
        self.take = numbers.data.astype(np.int64) - 1
        self.indices, self.indptr = numbers.indices, numbers.indptr
        self.symbolic = analyze(numbers, ordering_method="natural", mode="supernodal")

    def permuted(self, A: sp.csc_matrix) -> sp.csc_matrix:
        """P A Pᵀ's lower triangle for A of the analysed pattern."""
        return sp.csc_matrix((A.data[self.take], self.indices, self.indptr), shape=A.shape)

    def solver(self, factor) -> Callable[[np.ndarray], np.ndarray]:
        """b ↦ A⁻¹ b from `factor`, the factor of P A Pᵀ."""
        perm = self.perm

        def solve(b: np.ndarray) -> np.ndarray:
            x = np.empty(len(perm))
            x[perm] = factor(b[perm])
            return x

        return solve


class Analyses(ArrayCache):
    """CHOLMOD's symbolic analyses (nested-dissection orderings) of the last KEPT matrix patterns,
    shared by the Factorizers of one simulation (the sheet's and its trial breaks'). The trial
    breaks of a frame without a break are the cuts of the frame before (the same nodes and
    directions on the same rest mesh), so their patterns recur frame after frame, and so does the
    pattern without contact after contact ends; an analysis depends on the pattern alone, so a kept
    one is the one CHOLMOD would compute again (0.22–0.32 s at 10k triangles). A trial relaxed in a
    forked worker (pipeline.sim.shell.workers) reads the analyses kept here but keeps its own in
    the worker, which ends with the round; with `recording` the patterns it analysed go back to
    the stage with their permutations, which the stage keeps (`learn`: a later analysis of the
    pattern, in the stage or in a worker forked after, is a PermutedAnalysis), and the stage
    analyses those of recurring trials itself (`prime`) for the workers of later rounds to inherit."""

    KEPT = 8
    ORDERINGS_KEPT = 16

    def __init__(self):
        super().__init__()
        self.recorded: list | None = None  # while recording: (indptr, indices, mode, perm) of every build
        # the nested-dissection permutations of the last ORDERINGS_KEPT supernodal patterns analysed
        # here or handed back by workers (`learn`): a pattern met again is analysed from its own
        # permutation (`PermutedAnalysis`)
        self.orderings = ArrayCache(self.ORDERINGS_KEPT)

    def get(self, A: sp.csc_matrix, mode: str):
        """The symbolic analysis of A's pattern (A: CSC with sorted indices) in `mode`: a CHOLMOD
        Factor (nested dissection), or a PermutedAnalysis where the pattern's permutation is known."""
        from sksparse.cholmod import analyze

        def build():
            pattern = (A.indptr, A.indices)
            perm = self.orderings.find(pattern) if mode == "supernodal" else None
            if perm is not None:
                analysis = PermutedAnalysis(A.indptr, A.indices, perm)
            else:
                analysis = analyze(A, ordering_method="nesdis", mode=mode)
                if mode == "supernodal":
                    perm = analysis.P()
                    self.orderings.store(pattern, perm)
            if self.recorded is not None:
                self.recorded.append((np.array(A.indptr), np.array(A.indices), mode, perm))
            return analysis

        return self.lookup((A.indptr, A.indices), build, extra=(mode,))

    def recording(self, fn: Callable[[], object]) -> tuple:
        """(fn(), the patterns (indptr, indices, mode, permutation or None) this cache analysed while
        it ran)."""
        self.recorded = []
        try:
            return fn(), self.recorded
        finally:
            self.recorded = None

    def learn(self, patterns: list) -> None:
        """Keeps the permutations of recorded patterns (a worker's), so that an analysis of any of
        them here, or in the workers forked after, starts from its permutation."""
        for indptr, indices, _, perm in patterns:
            if perm is not None:
                self.orderings.lookup((indptr, indices), lambda: perm)

    def prime(self, patterns: list) -> None:
        """Analyses (or keeps) each recorded pattern (indptr, indices, mode, perm) here: an analysis
        depends on the pattern alone, so it is the one the recording cache computed."""
        self.learn(patterns)
        for indptr, indices, mode, _ in patterns:  # a trial's patterns: one, a few with contact
            n = len(indptr) - 1
            self.get(sp.csc_matrix((np.ones(len(indices)), indices, indptr), shape=(n, n)), mode)


class Factorizer:
    """Sparse symmetric positive-definite solves that reuse CHOLMOD's symbolic analysis (the fill-
    reducing ordering) while the matrix pattern stays the same (and any pattern's kept in
    `analyses`), and Newton's free-block map (`FreeBlock`) while the free dofs stay the same:
    across Newton iterations, substeps and steps until the topology or the free set changes."""

    def __init__(self, analyses: Analyses | None = None):
        self._pattern = None
        self._numeric = None  # this pattern's factor, refactorized in place (the analysis is shared)
        self._permuted = None  # the pattern's PermutedAnalysis, or None (CHOLMOD permutes itself)
        self._block = None
        self.analyses = analyses if analyses is not None else Analyses()

    def free_block(self, idx: np.ndarray) -> "FreeBlock":
        """The FreeBlock of the free dofs `idx` (the last one while `idx` is the same)."""
        if self._block is None or not np.array_equal(self._block.idx, idx):
            self._block = FreeBlock(idx, lower=cholmod_available())
        return self._block

    def factor(self, A: sp.csc_matrix, b: np.ndarray):
        """(x, solve): A⁻¹ b and a function b ↦ A⁻¹ b (A's factor, kept for chord steps) for
        symmetric positive-definite A; raises np.linalg.LinAlgError when A is not positive definite.
        With CHOLMOD the factor is this Factorizer's own, refactorized in place by the next call
        (`solve` holds until then): the same numbers as a fresh factor, without allocating and
        page-faulting its memory every time (README "Performance")."""
        if cholmod_available():
            from sksparse.cholmod import CholmodNotPositiveDefiniteError

            A = sp.csc_matrix(A)
            A.sort_indices()
            pattern = (A.indptr, A.indices)
            if not same_pattern(self._pattern, pattern):
                mode = "simplicial" if A.shape[0] < SIMPLICIAL_BELOW else "supernodal"
                analysis = self.analyses.get(A, mode)
                self._permuted = analysis if isinstance(analysis, PermutedAnalysis) else None
                self._numeric = (analysis if self._permuted is None else analysis.symbolic).copy()
                self._pattern = pattern
            permuted = self._permuted
            try:
                factor = definite_cholesky(self._numeric, A if permuted is None else permuted.permuted(A),
                                           in_place=True)
            except CholmodNotPositiveDefiniteError as exc:
                raise np.linalg.LinAlgError(str(exc)) from None
            solve = factor if permuted is None else permuted.solver(factor)
            return solve(b), solve
        try:
            lu = splu(sp.csc_matrix(A), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                      options={"SymmetricMode": True})
        except RuntimeError as exc:
            raise np.linalg.LinAlgError(str(exc)) from None
        x = lu.solve(b)
        if not np.isfinite(x).all() or float(b @ x) <= 0.0:
            raise np.linalg.LinAlgError("not positive definite")
        return x, lu.solve


def objective(energy, q, f: np.ndarray, inertia: Inertia | None, order: int, contacts: tuple = (),
              project: bool | str = PROJECTION, fallback: bool = False, stress: np.ndarray | None = None):
    """Φ(q), its gradient (order ≥ 1) and Hessian (order 2; sparse, all dofs; the elastic part
    PSD-projected as `project` says: PROJECTION, or False for the exact one) over all dofs, and the
    energy's parts ({"membrane", "bending", "contact"}, J). ∇Φ at the prescribed
    dofs is the force the supports exert on the sheet. contacts: barrier terms
    (pipeline.sim.shell.contact: the ground, the sheet's own pieces) on the positions. With
    `fallback` (order 2, project=False) a fifth item: a function giving the Hessian of
    project=PROJECTION at q from the same evaluation (its element pass and contact terms; bit for bit
    the Hessian a second call would give), or None where Φ is infinite. stress: (m, 3) Pa, the
    membrane stress of the Hessian's geometric stiffness (None: the stress at q; `minimize`'s mixed
    first iteration)."""
    nx = 3 * energy.n_vertices
    x = q[:nx]
    barrier, contact_grad, contact_hess = 0.0, None, None
    for term in contacts:
        value, g, H = term.terms(x.reshape(-1, 3), order)
        barrier += value
        if not np.isfinite(barrier):  # a trial point in contact: reject it without the energy
            out = float("inf"), None, None, {"membrane": float("nan"), "bending": float("nan"), "contact": barrier}
            return out + (None,) if fallback else out
        if g is not None:
            contact_grad = g if contact_grad is None else contact_grad + g
        if H is not None:
            contact_hess = H if contact_hess is None else contact_hess + H
    fallback = fallback and order >= 2
    if fallback and project is not False:
        raise ValueError("objective: fallback=True goes with the exact Hessian (project=False)")
    ev = energy.evaluate(q, order=order, project=project, fallback=fallback, stress=stress)
    value = ev.value - float(f @ x) + barrier
    grad = None
    if order >= 1:
        grad = ev.grad.copy()
        grad[:nx] -= f
        if contact_grad is not None:
            grad[:nx] += contact_grad
    if inertia is not None:
        m3 = np.repeat(inertia.mass, 3)
        d_hat = x - inertia.x_hat.ravel()
        d_start = x - inertia.x_ref().ravel()
        h = inertia.h
        value += 0.5 / h**2 * float(m3 @ (d_hat * d_hat)) + 0.5 * inertia.alpha / h * float(m3 @ (d_start * d_start))
        dq = q - (inertia.q_start if inertia.q_ref is None else inertia.q_ref)
        if inertia.beta > 0.0:
            value += 0.5 * inertia.beta / h * float(dq @ (inertia.K_start @ dq))
        if order >= 1:
            grad[:nx] += m3 * d_hat / h**2 + inertia.alpha / h * m3 * d_start
            if inertia.beta > 0.0:
                grad += inertia.beta / h * (inertia.K_start @ dq)

    def full_hessian(elastic: sp.csr_matrix) -> sp.csr_matrix:
        """Φ's Hessian from the elastic one: the inertia, damping and contact terms added."""
        hess = elastic
        if inertia is not None:
            diag = np.zeros(len(q))
            diag[:nx] = m3 / h**2 + inertia.alpha / h * m3
            hess = _plus_diagonal(elastic, diag, energy.pattern().diagonal, copy=False)  # elastic: fresh, ours
            if inertia.beta > 0.0:
                K = inertia.K_start
                if np.array_equal(K.indptr, hess.indptr) and np.array_equal(K.indices, hess.indices):
                    hess.data += (inertia.beta / h) * K.data  # one pattern: kept (see _plus_diagonal)
                else:
                    hess = hess + (inertia.beta / h) * K
        if contact_hess is not None:
            pad = len(q) - nx
            hess = hess + sp.block_diag([contact_hess, sp.csr_matrix((pad, pad))], format="csr")
        return hess

    hess = full_hessian(ev.hess) if order >= 2 else None
    out = value, grad, hess, {**ev.parts, "contact": barrier}
    if fallback:
        return out + ((lambda: full_hessian(ev.projected())),)
    return out


class FreeBlock:
    """H[idx][:, idx] as CSC for the Hessians H (CSR, all dofs) of one Newton solve over the free
    dofs `idx`, or its lower triangle alone (`lower`: all CHOLMOD reads; SuperLU needs the whole
    block); kept by the Factorizer across a sheet's solves. Where each entry of the block sits in H's data is found once per pattern (scipy's
    indexing run on the entry numbers); after that a block is one gather of H's data, the same
    numbers in the same places as the indexing gives. Without contact every iteration's Hessian has
    the energy's scatter pattern; contact changes it, and the map is found again. At 10k triangles
    (30k free dofs, 1.6M entries) 24–35 ms for the indexing, 13–16 ms for the whole block's gather."""

    def __init__(self, idx: np.ndarray, lower: bool = False):
        self.idx, self.lower = idx, lower
        self._pattern = None
        self.diagonal = None  # the positions of the block's diagonal in its data (`diagonal_positions`)

    def __call__(self, hess: sp.csr_matrix) -> sp.csc_matrix:
        pattern = (hess.indptr, hess.indices)
        if not same_pattern(self._pattern, pattern):
            numbers = sp.csr_matrix((np.arange(1, hess.nnz + 1, dtype=np.float64), hess.indices, hess.indptr),
                                    shape=hess.shape)
            block = numbers[self.idx][:, self.idx].tocsc()
            if self.lower:
                block = sp.tril(block, format="csc")
                block.sort_indices()
            self._take = block.data.astype(np.int64) - 1
            self._indices, self._indptr = block.indices, block.indptr
            self._pattern = (hess.indptr.copy(), hess.indices.copy())
            self.diagonal = diagonal_positions(block.indptr, block.indices)
        k = len(self.idx)
        return sp.csc_matrix((hess.data[self._take], self._indices, self._indptr), shape=(k, k))


def minimize(energy, q0: np.ndarray, free: np.ndarray, f: np.ndarray, inertia: Inertia | None,
             tolerance: float, max_iterations: int, element_size: float, factorizer: Factorizer,
             contacts: tuple = (), stress_positions: np.ndarray | None = None,
             stop: Callable[[float, int], bool] | None = None) -> NewtonResult:
    """Newton on Φ from q0 (prescribed dofs already at their targets, above the ground) over the
    `free` (dofs,) bool dofs; see the module docstring. f: (3n,) N applied forces and gravity;
    contacts: barrier terms (pipeline.sim.shell.contact) in Φ; no step goes into contact. Once a
    full step is below CHORD_BELOW × tolerance the next steps are chord steps (`_chord_step`).
    stress_positions: (n, 3) m, the converged positions the substep starts from; where q0's differ,
    the iterations are mixed ones (the module docstring) while their steps are at least
    MIXED_BELOW × tolerance, starting from the membrane stress there; a mixed step never ends
    Newton (the last one's factor may serve the chord steps). stop: called with Φ after every
    accepted step that did not end Newton (mixed steps that go on mixing excepted), and the most
    iterations Newton may still take; True ends Newton there, unconverged (the tear loop's
    finalists that cannot reach the lookahead's floor, `mechanics.HopelessBelow`)."""
    q = np.array(q0, dtype=np.float64)
    idx = np.flatnonzero(free)
    nx = 3 * energy.n_vertices
    mixed = None  # the mixed iterations' membrane stress (m, 3) Pa, or None: the exact Hessian
    if stress_positions is not None and not np.array_equal(np.ravel(stress_positions), q[:nx]):
        mixed = energy.membrane_stress(stress_positions)
    is_x = idx < nx
    timing = {"assembly": 0.0, "solve": 0.0, "line_search": 0.0}
    factorizations = 0
    residual = 0.0
    if not len(idx):
        return NewtonResult(q, 0, 0.0, True, 0, timing, float(objective(energy, q, f, inertia, 0, contacts)[0]))
    free_block = factorizer.free_block(idx)
    kept, pairs, last = None, [], None  # chord steps: the kept factor's solve, (s, y) pairs, the last step's size
    value = grad = None
    # max_iterations bounds the iterations that factorize; the chord steps between them as many again
    it = newton_steps = 0
    while True:
        chord = kept is not None
        if (not chord and newton_steps == max_iterations) or it == 2 * max_iterations:
            break
        it += 1
        newton_steps += not chord
        t0 = time.perf_counter()
        if chord:
            g = grad[idx]
            residual = float(np.abs(g).max())
            t1 = time.perf_counter()
            step = _chord_step(kept, pairs, g)
        else:
            value, grad, hess, _, projected = objective(energy, q, f, inertia, 2, contacts, project=False,
                                                        fallback=True, stress=mixed)
            if grad is None:  # the contact barrier is infinite here (the objective gives no derivatives)
                raise StageError(IN_CONTACT)
            if not (np.isfinite(value) and np.isfinite(grad).all()):
                raise StageError(NOT_FINITE)
            g = grad[idx]
            residual = float(np.abs(g).max())
            H = free_block(hess)
            t1 = time.perf_counter()
            timing["assembly"] += t1 - t0
            exact = _exact_step(factorizer, H, g, free_block.diagonal)
            factorizations += 1
            if exact is None:  # the exact Hessian is indefinite here: the projected one (same pass)
                t2 = time.perf_counter()
                timing["solve"] += t2 - t1
                H = free_block(projected())
                t1 = time.perf_counter()
                timing["assembly"] += t1 - t2
                step, solve, tries = _projected_step(factorizer, H, g, free_block.diagonal)
                factorizations += tries
            else:
                step, solve = exact
            pairs = []
        t2 = time.perf_counter()
        timing["solve"] += t2 - t1
        slope = float(g @ step)
        if chord and not slope < 0.0:  # not a descent direction: a fresh factor
            kept = None
            continue
        alpha = 1.0
        if contacts:
            full = np.zeros(len(q))
            full[idx] = step
            x_now, dx = q[:nx].reshape(-1, 3), full[:nx].reshape(-1, 3)
            alpha = min(term.max_step(x_now, dx) for term in contacts)
        bounded = alpha < 1.0  # the ground shortened the step: only a small full step means converged
        trial = q.copy()
        for _ in range(MAX_HALVINGS):
            trial[idx] = q[idx] + alpha * step
            v, _, _, _ = objective(energy, trial, f, inertia, 0, contacts)
            if np.isfinite(v) and v <= value + ARMIJO * alpha * min(slope, 0.0):
                break
            alpha *= 0.5
        else:
            timing["line_search"] += time.perf_counter() - t2
            if chord or mixed is not None:  # a poor chord or mixed direction: an exact factor
                kept = mixed = None
                continue
            # no decrease found: at the floor of round-off; q stays
            return NewtonResult(q, it, residual, _size(step, is_x, element_size) < tolerance, factorizations, timing,
                                value)
        timing["line_search"] += time.perf_counter() - t2
        q_before, q, value = q, trial, v  # Φ at q: an evaluation of any order gives the same value
        size = _size(step if bounded else alpha * step, is_x, element_size)
        was_mixed = mixed is not None
        if was_mixed:  # the stress the step predicts
            full = np.zeros(len(q))
            full[idx] = step
            mixed = mixed + alpha * (energy.linearized_stress(q_before[:nx], full[:nx]) - mixed)
            if size >= MIXED_BELOW * tolerance:
                last = size
                continue
            mixed = None  # on to chord steps on this factor, or exact ones; this step cannot end Newton
        if (not was_mixed and size < tolerance
                and (not chord or _chord_error(size, last) < CHORD_ERROR * tolerance)):
            value, grad, _, _ = objective(energy, q, f, inertia, 1, contacts)
            return NewtonResult(q, it, float(np.abs(grad[idx]).max()), True, factorizations, timing, value)
        if stop is not None and stop(value, 2 * max_iterations - it):
            return NewtonResult(q, it, residual, False, factorizations, timing, value, stopped=True)
        # chord steps while full steps stay small and each shrinks to CHORD_RATIO of the one before
        kept = solve if (alpha == 1.0 and size < CHORD_BELOW * tolerance
                         and not (chord and size > CHORD_RATIO * last)) else None
        last = size
        if kept is not None:
            t3 = time.perf_counter()
            value, grad, _, _ = objective(energy, q, f, inertia, 1, contacts)
            timing["assembly"] += time.perf_counter() - t3
            s_k, y_k = q[idx] - q_before[idx], grad[idx] - g
            if float(s_k @ y_k) > 1e-12 * float(np.linalg.norm(s_k) * np.linalg.norm(y_k)):
                pairs = (pairs + [(s_k, y_k, 1.0 / float(s_k @ y_k))])[-LBFGS_PAIRS:]
    if value is None:  # no iteration ran (max_iterations 0)
        value = objective(energy, q, f, inertia, 0, contacts)[0]
    return NewtonResult(q, it, residual, False, factorizations, timing, float(value))


def _chord_error(size: float, last: float) -> float:
    """The error left after a chord step of `size` that followed one of `last` (m): the geometric
    tail size r/(1 − r) of steps contracting by r = size/last (∞ when they do not contract)."""
    r = size / last if last > 0.0 else 1.0
    return size * r / (1.0 - r) if r < 1.0 else float("inf")


def _chord_step(solve, pairs: list, g: np.ndarray) -> np.ndarray:
    """−B⁻¹ g for the L-BFGS matrix B built on the kept factor (B₀⁻¹ = `solve`, the Hessian of the
    last factorized iterate) from the (s, y, 1/sᵀy) pairs of the steps since (Nocedal's two-loop
    recursion); B is positive definite (every pair has sᵀy > 0), so the step descends."""
    r = g.copy()
    coefficients = []
    for s_k, y_k, rho in reversed(pairs):  # loops over at most LBFGS_PAIRS pairs
        a = rho * float(s_k @ r)
        coefficients.append(a)
        r -= a * y_k
    r = solve(r)
    for (s_k, y_k, rho), a in zip(pairs, reversed(coefficients)):
        r += (a - rho * float(y_k @ r)) * s_k
    return -r


def _exact_step(factorizer: Factorizer, H: sp.csc_matrix, g: np.ndarray, diagonal: np.ndarray | None = None):
    """(the Newton step −(H + μI)⁻¹ g with the exact Hessian H of the free dofs (μ the proximal
    shift), the factor's solve), or None when H + μI is not positive definite. diagonal: the
    positions of H's diagonal in its data (FreeBlock.diagonal) or None."""
    shift = _proximal_shift(H, diagonal)
    try:
        return factorizer.factor(_plus_diagonal(H, np.full(len(g), shift), diagonal), -g)
    except np.linalg.LinAlgError:
        return None


def _projected_step(factorizer: Factorizer, H: sp.csc_matrix, g: np.ndarray, diagonal: np.ndarray | None = None):
    """(the step −(H + μI)⁻¹ g with the projected Hessian H (μ the proximal shift, grown 100-fold
    while a factorization meets a non-positive pivot), the factor's solve, the number of
    factorizations it took); diagonal as in `_exact_step`."""
    shift = _proximal_shift(H, diagonal)
    for tries in range(1, 9):
        try:
            x, solve = factorizer.factor(_plus_diagonal(H, np.full(len(g), shift), diagonal), -g)
            return x, solve, tries
        except np.linalg.LinAlgError:
            shift = max(shift * 100.0, 1e-300)
    raise StageError("the shell's Newton system is not positive definite even with a large shift "
                     "(a degenerate sheet or extreme loads)")


def _proximal_shift(H: sp.spmatrix, diagonal: np.ndarray | None) -> float:
    """μ = PROXIMAL × the largest diagonal entry of H (diagonal: its data positions, or None)."""
    return PROXIMAL * float((H.diagonal() if diagonal is None else H.data[diagonal]).max(initial=0.0))


def _plus_diagonal(A: sp.spmatrix, d: np.ndarray, diagonal: np.ndarray | None = None,
                   copy: bool = True) -> sp.spmatrix:
    """A + diag(d) with A's stored pattern kept (its diagonal must be stored). scipy's sparse sum
    drops entries that come out exactly 0, so a bending Hessian's pattern flickered by a few entries
    between Newton iterations and CHOLMOD re-analysed every one (37 of 37 at 10k triangles: 6.8 s of
    a 28 s frame). diagonal: the positions of A's diagonal entries in A.data (found once per
    pattern), which makes it one indexed add instead of scipy's copy and setdiag (the same sums:
    bit for bit; 10–17 ms → about 3 ms at 10k triangles); copy=False adds into A itself."""
    if diagonal is None:
        out = A.copy()
        out.setdiag(out.diagonal() + d)
        return out
    out = A.copy() if copy else A
    out.data[diagonal] += d
    return out


def _size(step: np.ndarray, is_x: np.ndarray, element_size: float) -> float:
    """The step's size for the stopping test (m): its largest position update, or its largest
    edge-dof update times the mean element size when that is larger."""
    dx = float(np.abs(step[is_x]).max(initial=0.0))
    dphi = float(np.abs(step[~is_x]).max(initial=0.0)) * element_size
    return max(dx, dphi)
