"""Newton's Factorizer (pipeline.sim.shell.newton): its factor is refactorized in place, and every
factorization gives the bytes a fresh CHOLMOD factor of the same matrix gives, in both of
CHOLMOD's modes, after an indefinite matrix was refused and after the pattern changed."""
from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from pipeline.sim.solver import SIMPLICIAL_BELOW, cholmod_available, diagonal_positions

pytestmark = pytest.mark.skipif(not cholmod_available(), reason="CHOLMOD (scikit-sparse) is not installed")


def _grid_laplacian(side: int, shift: float) -> sp.csc_matrix:
    """The lower triangle (all CHOLMOD reads, as Newton's FreeBlock hands it) of the 5-point
    Laplacian of a side × side grid plus shift·I: positive definite for shift > 0."""
    d = sp.diags([-1.0, 2.0, -1.0], [-1, 0, 1], shape=(side, side))
    eye = sp.identity(side)
    A = sp.kron(d, eye) + sp.kron(eye, d) + shift * sp.identity(side * side)
    L = sp.tril(A).tocsc()
    L.sort_indices()
    return L


def _fresh_solve(A: sp.csc_matrix, b: np.ndarray, mode: str) -> np.ndarray:
    from sksparse.cholmod import analyze

    return analyze(A, ordering_method="nesdis", mode=mode).cholesky(A)(b)


@pytest.mark.parametrize("side", [12, 112])  # 144 dofs (simplicial) and 12,544 (supernodal)
def test_in_place_factors_give_a_fresh_factors_bytes(side):
    from pipeline.sim.shell.newton import Factorizer

    mode = "simplicial" if side * side < SIMPLICIAL_BELOW else "supernodal"
    rng = np.random.default_rng(side)
    b = rng.standard_normal(side * side)
    fz = Factorizer()
    for shift in (0.5, 1e-3, 3.0):  # one pattern, new values: refactorized in place
        A = _grid_laplacian(side, shift)
        x, solve = fz.factor(A, b)
        expected = _fresh_solve(A, b, mode)
        assert np.array_equal(x, expected) and np.array_equal(solve(b), expected)
    # an indefinite matrix of the same pattern is refused, and the next factor is right again
    bad = _grid_laplacian(side, -5.0)
    with pytest.raises(np.linalg.LinAlgError):
        fz.factor(bad, b)
    A = _grid_laplacian(side, 0.25)
    x, _ = fz.factor(A, b)
    assert np.array_equal(x, _fresh_solve(A, b, mode))
    # another pattern: a new factor of its own
    other = _grid_laplacian(side + 1, 0.5)
    b2 = rng.standard_normal(other.shape[0])
    mode2 = "simplicial" if other.shape[0] < SIMPLICIAL_BELOW else "supernodal"
    x, _ = fz.factor(other, b2)
    assert np.array_equal(x, _fresh_solve(other, b2, mode2))
    # a second Factorizer on the same analyses (a trial's, beside the sheet's) factors into its own
    # copy: the first one's factor keeps its numbers
    x_first, solve_first = fz.factor(A, b)
    hits = fz.analyses.hits
    fz2 = Factorizer(fz.analyses)
    A2 = _grid_laplacian(side, 7.0)
    x2, _ = fz2.factor(A2, b)
    assert fz.analyses.hits == hits + 1  # it used the shared analysis
    assert np.array_equal(x2, _fresh_solve(A2, b, mode))
    assert np.array_equal(solve_first(b), x_first)


def _random_spd(side: int, seed: int) -> sp.csc_matrix:
    """The lower triangle of a random symmetric positive-definite matrix on a side × side grid's
    9-point stencil (random negative couplings, diagonally dominant: the pattern of a mesh's
    stiffness, not a Laplacian's numbers)."""
    rng = np.random.default_rng(seed)
    n = side * side
    i, j = np.divmod(np.arange(n), side)
    rows, cols = [], []
    for di, dj in ((0, 1), (1, -1), (1, 0), (1, 1)):  # each neighbour once
        ok = (i + di < side) & (j + dj >= 0) & (j + dj < side)
        rows.append(np.flatnonzero(ok))
        cols.append((i[ok] + di) * side + j[ok] + dj)
    r, c = np.concatenate(rows), np.concatenate(cols)
    w = -rng.uniform(0.1, 1.0, len(r))
    off = sp.csc_matrix((w, (r, c)), shape=(n, n))
    off = off + off.T
    A = off + sp.diags(1.0 + np.asarray(abs(off).sum(axis=1)).ravel())
    L = sp.tril(A).tocsc()
    L.sort_indices()
    return L


@pytest.mark.parametrize("make", [lambda: _grid_laplacian(112, 0.5), lambda: _random_spd(113, 7)],
                         ids=["grid", "random"])
def test_an_analysis_from_a_learnt_permutation_gives_nested_dissections_bytes(make):
    """A worker's analysis hands its permutation back (`recording`); another process's Analyses
    that learnt it analyses the pattern in CHOLMOD's natural order on the permuted matrix
    (PermutedAnalysis), and its factors and solves are the nested-dissection ones bit for bit."""
    from pipeline.sim.shell.newton import Analyses, Factorizer, PermutedAnalysis

    A = make()
    assert A.shape[0] >= SIMPLICIAL_BELOW  # supernodal, where the permutation is kept
    b = np.random.default_rng(3).standard_normal(A.shape[0])
    worker = Analyses()
    (x_worker, solve_worker), recorded = worker.recording(lambda: Factorizer(worker).factor(A, b))
    assert len(recorded) == 1 and recorded[0][3] is not None
    stage = Analyses()
    stage.learn(recorded)
    fz = Factorizer(stage)
    x, solve = fz.factor(A, b)
    assert isinstance(stage.find((A.indptr, A.indices), ("supernodal",)), PermutedAnalysis)
    assert np.array_equal(x, x_worker) and np.array_equal(x, _fresh_solve(A, b, "supernodal"))
    c = np.random.default_rng(4).standard_normal(A.shape[0])  # the kept factor's solve (chord steps)
    assert np.array_equal(solve(c), solve_worker(c))
    # refactorized in place with new values, and through a refused indefinite matrix
    B = A.copy()
    B.data = B.data * (1.0 + 0.5 * np.random.default_rng(5).random(B.nnz))
    B.data[diagonal_positions(B.indptr, B.indices)] += 1.0
    assert np.array_equal(fz.factor(B, b)[0], _fresh_solve(B, b, "supernodal"))
    bad = A.copy()
    bad.data[diagonal_positions(bad.indptr, bad.indices)[:1]] = -1e3
    with pytest.raises(np.linalg.LinAlgError):
        fz.factor(bad, b)
    assert np.array_equal(fz.factor(A, b)[0], x)


def test_simplicial_patterns_keep_no_permutation():
    """Below SIMPLICIAL_BELOW dofs CHOLMOD's simplicial factor of a permuted matrix differs at
    round-off from nested dissection's, so no permutation is kept or handed back there."""
    from pipeline.sim.shell.newton import Analyses, Factorizer

    A = _grid_laplacian(20, 0.5)
    analyses = Analyses()
    _, recorded = analyses.recording(lambda: Factorizer(analyses).factor(A, np.ones(A.shape[0])))
    assert len(recorded) == 1 and recorded[0][3] is None
    assert analyses.orderings.find((A.indptr, A.indices)) is None
