"""Linear solvers for the static step F = K u, chosen by `[simulation] solver`.

- "splu": SuperLU (scipy) every step, MMD(Aᵀ+A) ordering in symmetric mode. The reference.
- "cholmod": Cholesky from SuiteSparse through scikit-sparse (built against Debian's
  `libsuitesparse-dev`, which `make setup` installs) on the lower triangle only. The first
  factorization computes a nested-dissection order; later steps assemble straight into that
  order (`elimination_index`; new dofs go last, a fresh order after REORDER_FRACTION new dofs),
  so only a cheap "natural" analysis is needed, and none while the pattern is unchanged. Falls
  back to "splu" when scikit-sparse is missing or K is not positive definite.
- "pcg": conjugate gradients warm-started from the previous step's displacement and preconditioned
  by the last factorization (of an earlier step's K, mapped onto the current dofs: vertex indices
  are stable under remeshing, new dofs get a Jacobi block). When CG needs more than
  `PCG_REFACTOR_ITERATIONS` iterations the matrix is factorized afresh, which becomes the next
  preconditioner. Measured here it needs 13–35 iterations after each break (every break changes K
  near the crack), which made it slower than refactorizing: kept as an option, not the default.
- "auto": "cholmod" when scikit-sparse is installed, else "splu" (measured: CHOLMOD factorizes the
  1058-node sheet in 1.8 ms against SuperLU's 2.9 ms, the 100k-node sheet in 0.65 s against 2.3 s).

All paths solve to the reference's accuracy: tests compare them with "splu" to 1e-8 relative.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import LinearOperator, cg, splu

PCG_RTOL = 1e-12
PCG_REFACTOR_ITERATIONS = 40


@dataclass(frozen=True, eq=False)
class Factor:
    """A factorization of K restricted to `free` (bool over the dofs of its time). `symbolic` and
    `pattern` (indptr, indices) let CHOLMOD reuse its analysis for an unchanged sparsity pattern."""

    solve: object  # callable (k,) -> (k,)
    free: np.ndarray
    kind: str
    symbolic: object = None
    pattern: tuple | None = None
    # CHOLMOD: the elimination order as global dof ids (reduced position p is dof order[p]) and how
    # many dofs were appended to it since it was last computed afresh.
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


def _same_pattern(a: tuple | None, b: tuple) -> bool:
    return a is not None and all(x.shape == y.shape and np.array_equal(x, y) for x, y in zip(a, b))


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


# Re-order from scratch once the dofs appended to a reused elimination order exceed this fraction.
REORDER_FRACTION = 0.02


def elimination_index(method: str, free: np.ndarray, cache: SolverCache | None) -> np.ndarray | None:
    """(N,) int32 position of every free dof in the system to assemble (−1: prescribed), or None
    for the plain numbering. For CHOLMOD the last factorization's fill-reducing order is reused:
    dofs that stayed free keep their order, new free dofs (a break appends vertices) go last, so
    the matrix arrives already permuted and needs only a cheap "natural" analysis. A fresh order
    (nested dissection) is computed when there is none, or after REORDER_FRACTION new dofs."""
    factor = cache.factor if cache is not None else None
    if (resolve_method(method, int(free.sum())) != "cholmod" or factor is None or factor.order is None
            or factor.appended > REORDER_FRACTION * len(factor.order)):
        return None
    N = len(free)
    order = factor.order[factor.order < N]
    order = order[free[order]]
    known = np.zeros(N, dtype=bool)
    known[order] = True
    order = np.concatenate([order, np.flatnonzero(free & ~known)])
    index = np.full(N, -1, dtype=np.int32)
    index[order] = np.arange(len(order), dtype=np.int32)
    return index


def factorize(Kff: sp.spmatrix, free: np.ndarray, kind: str, previous: Factor | None = None,
              lower: bool = False, index: np.ndarray | None = None) -> Factor:
    """Factorize the free block: "cholmod" when available (reusing `previous`'s symbolic analysis
    when the pattern is the same), else SuperLU. lower: Kff holds only its lower triangle (all
    that CHOLMOD reads); index: the numbering Kff was assembled in (`elimination_index`), None for
    the plain one."""
    if lower and not (kind == "cholmod" and cholmod_available()):
        Kff, lower = _full(Kff), False
    if kind == "cholmod" and cholmod_available():
        from sksparse.cholmod import CholmodNotPositiveDefiniteError, analyze

        Kc = sp.csc_matrix(Kff)
        Kc.sort_indices()
        pattern = (Kc.indptr, Kc.indices)
        dof_of = np.empty(Kc.shape[0], dtype=np.int64)  # the global dof of each reduced position
        if index is None:
            dof_of[:] = np.flatnonzero(free)
        else:
            dof_of[index[free]] = np.flatnonzero(free)
        appended = 0
        if previous is not None and previous.kind == "cholmod" and _same_pattern(previous.pattern, pattern):
            symbolic = previous.symbolic
            appended = previous.appended
        elif index is not None:
            symbolic = analyze(Kc, ordering_method="natural")  # already in fill-reducing order
            appended = (previous.appended if previous is not None else 0) + max(
                0, Kc.shape[0] - (len(previous.order) if previous is not None and previous.order is not None else 0))
        else:
            symbolic = analyze(Kc, ordering_method="nesdis")
        try:
            f = symbolic.cholesky(Kc)
            return Factor(solve=f, free=free, kind="cholmod", symbolic=symbolic, pattern=pattern,
                          order=dof_of[f.P()], appended=appended)
        except CholmodNotPositiveDefiniteError:
            # K lost definiteness (elements inverted after long plastic deformation): pivoted LU.
            lu = splu(_full(Kc) if lower else Kc, permc_spec="MMD_AT_PLUS_A")
            return Factor(solve=lu.solve, free=free, kind="splu")
    lu = splu(sp.csc_matrix(Kff), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
              options={"SymmetricMode": True})
    return Factor(solve=lu.solve, free=free, kind="splu")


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


def wants_lower(method: str, n_free: int) -> bool:
    """Whether `method` needs only the lower triangle of the free block (CHOLMOD reads no more)."""
    return resolve_method(method, n_free) == "cholmod"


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
               cache: SolverCache | None = None, values: np.ndarray | None = None, lower: bool = False,
               index: np.ndarray | None = None) -> tuple[np.ndarray, SolverCache]:
    """Solve the free block Kff x = rhs (k = free.sum() unknowns) by `method` and return the full
    u (N,): x on the free dofs, `values` (or 0) on the others; and the new cache. lower: Kff holds
    only its lower triangle (enough for "cholmod"; see `wants_lower`); index: the numbering of Kff
    and rhs from `elimination_index` (None: free dofs in increasing order)."""
    if index is not None:
        if resolve_method(method, int(free.sum())) != "cholmod":
            raise ValueError("an elimination index is only for the cholmod solver")
        u = np.zeros(len(free)) if values is None else np.where(free, 0.0, values)
        previous = cache.factor if cache is not None else None
        factor = factorize(Kff, free, "cholmod", previous, lower, index)
        u[free] = factor.solve(rhs)[index[free]]
        return u, SolverCache(u=u, factor=factor if factor.kind == "cholmod" else None, method=factor.kind)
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
