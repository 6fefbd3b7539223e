"""Newton's Factorizer (pipeline.sim.shell.newton): its factor is refactorized in place, and every
factorization gives the bytes a fresh CHOLMOD factor of the same matrix gives, in both of
CHOLMOD's modes, after an indefinite matrix was refused and after the pattern changed."""
from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from pipeline.sim.solver import SIMPLICIAL_BELOW, cholmod_available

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
