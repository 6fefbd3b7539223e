"""Linear solvers for the static step F = K u, chosen by `[simulation] solver`.

- "splu": SuperLU (scipy) every step, MMD(Aᵀ+A) ordering in symmetric mode. The reference.
- "cholmod": Cholesky from SuiteSparse through scikit-sparse (built against Debian's
  `libsuitesparse-dev`, which `make setup` installs) on the lower triangle only. A step assembles
  K's free block straight into CHOLMOD's input (pipeline.sim.assembly: node-based pattern, carried
  across breaks by appending). The first factorization computes a fill-reducing order of the
  nodes (AMD below AMD_BELOW nodes, METIS nested dissection above); later steps keep it (nodes
  that stay free keep their place, new nodes go last, a fresh order after REORDER_FRACTION new
  nodes), so only a cheap "natural" analysis is needed, and none while the pattern is unchanged.
  Simplicial factors below SIMPLICIAL_BELOW dofs. Falls back to "splu" when scikit-sparse is
  missing or K is not positive definite.
- "pcg": conjugate gradients warm-started from the previous step's displacement and preconditioned
  by the last factorization (of an earlier step's K, mapped onto the current dofs: vertex indices
  are stable under remeshing, new dofs get a Jacobi block). When CG needs more than
  `PCG_REFACTOR_ITERATIONS` iterations the matrix is factorized afresh, which becomes the next
  preconditioner. Measured here it needs 13–35 iterations after each break (every break changes K
  near the crack), which made it slower than refactorizing: kept as an option, not the default.
- "auto": "cholmod" when scikit-sparse is installed, else "splu" (measured: CHOLMOD factorizes the
  1058-node sheet in 1.0 ms against SuperLU's 2.9 ms, the 100k-node sheet in 0.42 s against 2.3 s).

All paths solve to the reference's accuracy: tests compare them with "splu" to 1e-8 relative.

A simulation step runs its BLAS on one thread (`one_blas_thread`): CHOLMOD's supernodal factor
(above SIMPLICIAL_BELOW dofs) sums its blocks in an order that depends on the number of BLAS
threads, so a 10k-triangle drape frame gave other bytes with OPENBLAS_NUM_THREADS=1 than with 2
(measured), and a farm job (which sets the thread variables to its core count) would not have
reproduced a workstation's run.
"""
from __future__ import annotations

import sys
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import LinearOperator, cg, splu

from pipeline.errors import StageError
from pipeline.sim.assembly import LowerPattern, lower_matrix, lower_pattern, natural_positions, node_graph, update_pattern
from pipeline.sim.fem import free_system, prescribed_load

PCG_RTOL = 1e-12
PCG_REFACTOR_ITERATIONS = 40


# (the number of modules imported when it was made, threadpoolctl's ThreadpoolController) or None
_CONTROLLER: tuple | None = None


def threadpool_controller():
    """threadpoolctl's controller of the BLAS and OpenMP libraries loaded in the process, kept while
    no module has been imported since it was made, and made again after any import (the way a new
    native library comes in): finding the libraries takes 0.7 ms (1.2 ms with Mitsuba loaded, 2 ms
    with numba too), which every simulation step paid (`one_blas_thread`: a third to a half of a
    64-triangle step of the paper's mechanics), and every tear round of the shell
    (pipeline.sim.shell.workers asks whether a fork is safe); a kept controller's limit takes
    0.02 ms."""
    from threadpoolctl import ThreadpoolController

    global _CONTROLLER
    if _CONTROLLER is None or _CONTROLLER[0] != len(sys.modules):
        _CONTROLLER = (len(sys.modules), ThreadpoolController())
    return _CONTROLLER[1]


@contextmanager
def one_blas_thread():
    """Inside: every BLAS and OpenMP library loaded in the process (numpy's, and the system OpenBLAS
    that CHOLMOD calls, loaded here first: threadpoolctl sees only loaded libraries) on one thread,
    whatever the machine's cores or OPENBLAS_NUM_THREADS; restored on exit (`threadpool_controller`,
    kept between steps)."""
    cholmod_available()
    with threadpool_controller().limit(limits=1):
        yield


@dataclass(frozen=True, eq=False)
class Factor:
    """A factorization of K restricted to `free` (bool over the dofs of its time). `symbolic` and
    `pattern` (indptr, indices) let CHOLMOD reuse its analysis for an unchanged sparsity pattern."""

    solve: object  # callable (k,) -> (k,)
    free: np.ndarray
    kind: str
    symbolic: object = None
    pattern: tuple | None = None
    # CHOLMOD from element matrices: the assembly pattern, the elimination order as node ids
    # (position p is node order[p]) and how many nodes were appended to it since it was computed.
    lower: LowerPattern | None = None
    order: np.ndarray | None = None
    appended: int = 0


@dataclass(frozen=True, eq=False)
class SolverCache:
    """What one step leaves for the next: the full solution (N,), the last factorization, and the
    statistics of this solve (method used, CG iterations, whether it factorized)."""

    u: np.ndarray
    factor: Factor | None
    method: str
    iterations: int = 0
    factorized: bool = True


def cholmod_available() -> bool:
    try:
        import sksparse.cholmod  # noqa: F401
    except ImportError:
        return False
    return True


def same_pattern(a: tuple | None, b: tuple) -> bool:
    """Whether two sparsity patterns (indptr, indices) are the same (a None pattern never is)."""
    return a is not None and all(x.shape == y.shape and np.array_equal(x, y) for x, y in zip(a, b))


def diagonal_positions(indptr: np.ndarray, indices: np.ndarray) -> np.ndarray | None:
    """The positions of the diagonal entries of a square CSR or CSC matrix with this pattern in its
    data array, (n,), or None unless every diagonal entry is stored exactly once."""
    n = len(indptr) - 1
    major = np.repeat(np.arange(n), np.diff(indptr))
    pos = np.flatnonzero(indices == major)
    if len(pos) != n or not np.array_equal(major[pos], np.arange(n)):
        return None
    return pos


def resolve_method(method: str, n_free: int) -> str:
    """The solver `method` stands for: "auto" is "cholmod" when scikit-sparse is installed, else
    "splu"; "cholmod" without scikit-sparse is "splu"."""
    if method == "auto":
        method = "cholmod"
    if method == "cholmod" and not cholmod_available():
        return "splu"
    return method


def _full(lower: sp.spmatrix) -> sp.csc_matrix:
    """The symmetric matrix whose lower triangle is `lower`."""
    return sp.csc_matrix(lower + sp.tril(lower, -1).T)


# CHOLMOD's own switch picks supernodal (BLAS) factors from ~1k nodes on, which measured slower here
# below ~5k nodes (1058 nodes: 2.5 ms supernodal, 1.0 ms simplicial; 3.3k: 6.9 / 5.7 ms; 10k:
# 25 / 32 ms): below this many free dofs the factor is simplicial.
SIMPLICIAL_BELOW = 12_000


def _analysis_mode(n_free: int) -> str:
    return "simplicial" if n_free < SIMPLICIAL_BELOW else "auto"


# Re-order from scratch once the dofs appended to a reused elimination order exceed this fraction.
REORDER_FRACTION = 0.02


def _splu(A: sp.csc_matrix, **options):
    """SuperLU of A; a singular A (a piece free to move, or stiffness lost to underflow or to flat
    truss triangles) raises StageError instead of SuperLU's RuntimeError."""
    try:
        return splu(A, **options)
    except RuntimeError as exc:
        raise StageError(f"the stiffness matrix is singular (SuperLU: {exc}): part of the sheet has no "
                         "stiffness left (extreme loads or material, a sheet size float64 cannot resolve, "
                         "or flat truss triangles)") from None


def definite_cholesky(symbolic, Kc: sp.csc_matrix, in_place: bool = False):
    """CHOLMOD's numeric factor of Kc with `symbolic` (in_place: into `symbolic` itself, a Factor the
    caller owns, with the same numbers); raises CholmodNotPositiveDefiniteError when Kc is not
    positive definite. A simplicial factor is LDLᵀ, which runs through an indefinite K without
    complaint: its D shows it (a supernodal LLᵀ raises by itself)."""
    from sksparse.cholmod import CholmodNotPositiveDefiniteError

    if in_place:
        symbolic.cholesky_inplace(Kc)
        factor = symbolic
    else:
        factor = symbolic.cholesky(Kc)
    if Kc.shape[0] < SIMPLICIAL_BELOW and not (factor.D() > 0.0).all():
        raise CholmodNotPositiveDefiniteError("D has a nonpositive entry")
    return factor


def _cholmod_factor(Kc: sp.csc_matrix, symbolic, only_lower: bool, free: np.ndarray, **fields) -> Factor:
    """Numeric Cholesky of Kc with `symbolic`; pivoted LU (SuperLU) when Kc is not positive
    definite (elements inverted after long plastic deformation). only_lower: Kc holds its lower
    triangle only; fields: kept on the Factor."""
    from sksparse.cholmod import CholmodNotPositiveDefiniteError

    try:
        factor = definite_cholesky(symbolic, Kc)
        return Factor(solve=factor, free=free, kind="cholmod", symbolic=symbolic, **fields)
    except CholmodNotPositiveDefiniteError:
        lu = _splu(_full(Kc) if only_lower else Kc, permc_spec="MMD_AT_PLUS_A")
        return Factor(solve=lu.solve, free=free, kind="splu")


def factorize(Kff: sp.spmatrix, free: np.ndarray, kind: str, previous: Factor | None = None,
              lower: bool = False) -> Factor:
    """Factorize the free block: "cholmod" when available (reusing `previous`'s symbolic analysis
    when the pattern is the same), else SuperLU. lower: Kff holds only its lower triangle (all
    that CHOLMOD reads)."""
    if lower and not (kind == "cholmod" and cholmod_available()):
        Kff, lower = _full(Kff), False
    if kind == "cholmod" and cholmod_available():
        from sksparse.cholmod import analyze

        Kc = sp.csc_matrix(Kff)
        Kc.sort_indices()
        pattern = (Kc.indptr, Kc.indices)
        if previous is not None and previous.kind == "cholmod" and same_pattern(previous.pattern, pattern):
            symbolic = previous.symbolic
        else:
            symbolic = analyze(Kc, ordering_method="nesdis", mode=_analysis_mode(Kc.shape[0]))
        return _cholmod_factor(Kc, symbolic, lower, free, pattern=pattern)
    lu = _splu(sp.csc_matrix(Kff), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
              options={"SymmetricMode": True})
    return Factor(solve=lu.solve, free=free, kind="splu")


def node_positions(free_nodes: np.ndarray, previous: Factor | None) -> np.ndarray | None:
    """(n,) int64 elimination position of every free node (−1: prescribed) from `previous`'s node
    order: nodes that stay free keep their order, new free nodes (a break appends vertices) go
    last. None when a fresh order is due: no previous order, or more than REORDER_FRACTION of the
    nodes appended since the last fresh one."""
    if previous is None or previous.kind != "cholmod" or previous.order is None \
            or previous.appended > REORDER_FRACTION * len(previous.order):
        return None
    n = len(free_nodes)
    order = previous.order[previous.order < n]
    order = order[free_nodes[order]]
    known = np.zeros(n, dtype=bool)
    known[order] = True
    order = np.concatenate([order, np.flatnonzero(free_nodes & ~known)])
    position = np.full(n, -1, dtype=np.int64)
    position[order] = np.arange(len(order))
    return position


# Node orders: AMD below this many free nodes (1058 nodes: factor 0.94 ms against 1.05 ms with
# nested dissection, less fill), METIS nested dissection above (100k nodes: 0.42 s against 0.58 s).
AMD_BELOW = 5_000


def _node_order(graph: sp.csc_matrix) -> np.ndarray:
    """A fill-reducing order of a node graph (`assembly.node_graph`; CHOLMOD's AMD or METIS), as a
    permutation."""
    from sksparse.cholmod import analyze

    f = graph.shape[0]
    # analyze reads the pattern only; a dominant diagonal keeps the matrix formally definite
    return analyze(graph + sp.identity(f, format="csc") * (1.0 + np.diff(graph.indptr).max()),
                   ordering_method="amd" if f < AMD_BELOW else "nesdis").P()


def factorize_elements(Ke: np.ndarray, corners: np.ndarray, free_nodes: np.ndarray, previous: Factor | None
                       ) -> tuple[Factor, np.ndarray]:
    """CHOLMOD factorization of the free block of the elements' K (pipeline.sim.assembly) in the node
    order of `previous` (or a fresh one); returns it and the (n,) elimination positions of the
    nodes. Ke: (k, d, d); corners: (k, d/2) node ids; free_nodes: (n,) bool."""
    from sksparse.cholmod import analyze

    position = node_positions(free_nodes, previous)
    appended = 0
    if position is None:  # a fresh order: the node graph in natural numbering, ordered by AMD or METIS
        perm = _node_order(node_graph(corners, natural_positions(free_nodes)))
        position = np.full(len(free_nodes), -1, dtype=np.int64)
        position[np.flatnonzero(free_nodes)[perm]] = np.arange(len(perm))
    else:
        appended = previous.appended + max(0, int(free_nodes.sum()) - len(previous.order))
    old = previous.lower if previous is not None else None
    pattern = update_pattern(old, corners, position) if old is not None else None
    if pattern is None:
        pattern = lower_pattern(corners, position)
    Kc = lower_matrix(pattern, Ke)
    symbolic = previous.symbolic if pattern is old else analyze(Kc, ordering_method="natural",
                                                                  mode=_analysis_mode(Kc.shape[0]))
    order = np.empty(pattern.n_free // 2, dtype=np.int64)
    order[position[free_nodes]] = np.flatnonzero(free_nodes)
    factor = _cholmod_factor(Kc, symbolic, True, np.repeat(free_nodes, 2), lower=pattern, order=order,
                             appended=appended)
    return factor, position


def _preconditioner(factor: Factor, free: np.ndarray, diag: np.ndarray) -> LinearOperator:
    """The old factor applied on the dofs it knows, Jacobi on the others; free: current (N,) bool."""
    n_old = len(factor.free)
    old_free = np.zeros(len(free), dtype=bool)
    old_free[:n_old] = factor.free
    both = old_free & free
    cur_index = np.cumsum(free) - 1  # position of each free dof in the reduced vector
    sel_in = cur_index[both]  # reduced positions of dofs the factor covers
    old_index = (np.cumsum(factor.free) - 1)[both[:n_old]]
    rest = np.ones(int(free.sum()), dtype=bool)
    rest[sel_in] = False
    inv_diag = 1.0 / diag[rest]
    k_old = int(factor.free.sum())

    def apply(r: np.ndarray) -> np.ndarray:
        r = np.asarray(r).ravel()
        full = np.zeros(k_old)
        full[old_index] = r[sel_in]
        out = np.empty_like(r)
        out[sel_in] = factor.solve(full)[old_index]
        out[rest] = r[rest] * inv_diag
        return out

    k = int(free.sum())
    return LinearOperator((k, k), matvec=apply, dtype=np.float64)


def solve(method: str, K: sp.csr_matrix, f: np.ndarray, prescribed: np.ndarray,
          cache: SolverCache | None = None, values: np.ndarray | None = None) -> tuple[np.ndarray, SolverCache]:
    """Solve K u = f with the `prescribed` dofs at `values` (default 0) by `method`.

    K: (N, N) sparse stiffness (N/m); f: (N,) loads (N); prescribed: (N,) bool; cache: the previous
    step's SolverCache or None. Returns u (N,) in m and the new cache.
    """
    free = ~prescribed
    K = sp.csr_matrix(K)
    Kff = K[free][:, free]
    rhs = f[free]
    if prescribed.any() and values is not None:
        rhs = rhs - K[free][:, prescribed] @ np.asarray(values)[prescribed]
    return solve_free(method, Kff, rhs, free, cache, values)


def solve_static(K: sp.spmatrix, f: np.ndarray, prescribed: np.ndarray,
                 values: np.ndarray | None = None) -> np.ndarray:
    """The reference solve: u (N,) of K u = f with `prescribed` dofs at `values` (0 if None), SuperLU."""
    return solve("splu", K, f, prescribed, values=values)[0]


def solve_free(method: str, Kff: sp.spmatrix, rhs: np.ndarray, free: np.ndarray,
               cache: SolverCache | None = None, values: np.ndarray | None = None, lower: bool = False
               ) -> tuple[np.ndarray, SolverCache]:
    """Solve the free block Kff x = rhs (k = free.sum() unknowns) by `method` and return the full
    u (N,): x on the free dofs, `values` (or 0) on the others; and the new cache. lower: Kff holds
    only its lower triangle (enough for "cholmod")."""
    N = len(free)
    u = np.zeros(N) if values is None else np.where(free, 0.0, values)
    if not free.any():
        return u, SolverCache(u=u, factor=None, method=method, factorized=False)
    method = resolve_method(method, int(free.sum()))
    if lower and method != "cholmod":
        Kff, lower = _full(Kff), False
    direct = "cholmod" if method == "cholmod" else "splu"
    if method == "pcg" and cache is not None and cache.factor is not None:
        x0 = np.zeros(N)
        x0[: len(cache.u)] = cache.u
        iterations = [0]

        def count(_):
            iterations[0] += 1

        M = _preconditioner(cache.factor, free, Kff.diagonal())
        x, info = cg(Kff, rhs, x0=x0[free], rtol=PCG_RTOL, atol=0.0, maxiter=PCG_REFACTOR_ITERATIONS, M=M,
                     callback=count)
        if info == 0:
            u[free] = x
            return u, SolverCache(u=u, factor=cache.factor, method="pcg", iterations=iterations[0], factorized=False)
        direct = cache.factor.kind  # not converged: factorize afresh with the same library
    previous = cache.factor if cache is not None else None
    factor = factorize(Kff, free, "cholmod" if method in ("cholmod", "pcg") else direct, previous, lower)
    u[free] = factor.solve(rhs)
    used = "pcg" if method == "pcg" else factor.kind
    return u, SolverCache(u=u, factor=factor if method in ("pcg", "cholmod") else None, method=used)


def solve_elements(method: str, Ke: np.ndarray, dofs: np.ndarray, free_nodes: np.ndarray, f: np.ndarray,
                   cache: SolverCache | None = None, values: np.ndarray | None = None
                   ) -> tuple[np.ndarray, SolverCache]:
    """Solve K u = f for K assembled from element matrices, every dof of the nodes not in
    `free_nodes` prescribed at `values` (default 0); the simulation's entry point.

    Ke: (k, d, d) N/m; dofs: (k, d) global dofs (x₀, y₀, x₁, y₁, … of each element's nodes);
    free_nodes: (n,) bool; f: (2n,) N; values: (2n,) m or None. Returns u (2n,) m and the cache.
    "cholmod" assembles the lower triangle in its kept node order (`factorize_elements`); the
    other methods the free block in natural order (fem.free_system)."""
    free = np.repeat(free_nodes, 2)
    if resolve_method(method, int(free.sum())) == "cholmod" and free.any():
        u = np.zeros(len(free)) if values is None else np.where(free, 0.0, values)
        previous = cache.factor if cache is not None else None
        factor, position = factorize_elements(Ke, dofs[:, 0::2] // 2, free_nodes, previous)
        g = prescribed_load(len(free), Ke, dofs, free, f, values)
        index = np.stack([2 * position, 2 * position + 1], axis=-1).ravel()  # dof positions, < 0 prescribed
        rhs = np.empty(int(free.sum()))
        rhs[index[free]] = g[free]
        u[free] = factor.solve(rhs)[index[free]]
        return u, SolverCache(u=u, factor=factor if factor.kind == "cholmod" else None, method=factor.kind)
    Kff, rhs = free_system(len(free), Ke, dofs, free, f, values)
    return solve_free(method, Kff, rhs, free, cache, values)
