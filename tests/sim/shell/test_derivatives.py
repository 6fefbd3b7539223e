"""The analytic gradient and Hessian against central finite differences of the energy (and of the
analytic gradient), for the membrane, the bending and the total, at random non-flat states with
free boundary edges and clamped edges, on the compiled element pass and on numpy's; the projected
Hessians are PSD; evaluation is deterministic."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.sim.shell import bending, kernels
from pipeline.sim.shell.energy import ShellEnergy
from tests.sim.shell.cases import E, NU, mesh_of
from pipeline.sim.fem import plane_stress_matrix

FD_STEP = 1e-7  # m and rad: central differences, truncation ~1e-14 relative, round-off ~1e-9
FD_RTOL = 1e-6  # max |analytic − FD| / max |analytic|


def random_state(energy: ShellEnergy, rng: np.random.Generator, bend: float = 1.0) -> np.ndarray:
    """A non-flat, stretched and sheared state with random edge dofs (up to ~0.3 rad)."""
    r = energy.rest
    x = np.column_stack([r @ np.array([[1.02, 0.01], [-0.02, 0.99]]).T,
                         bend * (3.0 * r[:, 0] ** 2 - 2.0 * r[:, 0] * r[:, 1])])
    x += rng.normal(scale=2e-4, size=x.shape)
    return np.concatenate([x.ravel(), rng.normal(scale=0.1, size=energy.n_edges)])


def small_energy(clamp: bool | str, tilted_director: bool = False) -> ShellEnergy:
    """clamp: False, True (the x = 0 boundary edges) or "box" (every edge with both ends at
    x < 8 mm: boundary and interior edges of a box clamp)."""
    mesh = mesh_of("jittered", 0.02, 0.015, 3, seed=4)
    D = plane_stress_matrix(E, NU) * np.random.default_rng(1).uniform(0.8, 1.2, size=(len(mesh.tris), 1, 1))
    plain = ShellEnergy(mesh.rest, mesh.tris, D, 1e-3)
    if not clamp:
        return plain
    if clamp == "box":
        inside = mesh.rest[:, 0] < 8e-3
        clamped = inside[plain.topology.edges].all(axis=1)
        assert (clamped & ~plain.topology.boundary).any()
    else:
        clamped = plain.topology.boundary_edges_where(mesh.rest, lambda p: p[:, 0] < 1e-9)
    directors = None
    if tilted_director:
        directors = np.tile([0.2, -0.1, 1.0], (plain.n_edges, 1))
    return ShellEnergy(mesh.rest, mesh.tris, D, np.linspace(0.8e-3, 1.2e-3, len(mesh.tris)), clamped_edges=clamped,
                       clamp_directors=directors)


def fd_gradient(energy, q, terms):
    g = np.zeros_like(q)
    for i in range(len(q)):
        qp, qm = q.copy(), q.copy()
        qp[i] += FD_STEP
        qm[i] -= FD_STEP
        g[i] = (energy.evaluate(qp, 0, terms=terms).value - energy.evaluate(qm, 0, terms=terms).value) / (2 * FD_STEP)
    return g


def fd_hessian(energy, q, terms):
    H = np.zeros((len(q), len(q)))
    for i in range(len(q)):
        qp, qm = q.copy(), q.copy()
        qp[i] += FD_STEP
        qm[i] -= FD_STEP
        H[:, i] = (energy.evaluate(qp, 1, terms=terms).grad - energy.evaluate(qm, 1, terms=terms).grad) / (2 * FD_STEP)
    return H


def relative_error(a, b):
    return np.abs(a - b).max() / np.abs(b).max()


CASES = [("membrane",), ("bending",), ("membrane", "bending")]


@pytest.mark.parametrize("compiled", [True, False], ids=["numba", "numpy"])
@pytest.mark.parametrize("clamp, tilted", [(False, False), (True, False), (True, True), ("box", False), ("box", True)])
@pytest.mark.parametrize("terms", CASES)
def test_gradient_and_hessian_match_finite_differences(terms, clamp, tilted, compiled, monkeypatch):
    """On both element passes: the compiled kernels (pipeline.sim.shell.kernels) and numpy's."""
    if compiled and not kernels.AVAILABLE:
        pytest.skip("numba is not installed (the `fast` extra)")
    monkeypatch.setattr(kernels, "AVAILABLE", compiled)
    energy = small_energy(clamp, tilted)
    rng = np.random.default_rng(7)
    q = random_state(energy, rng)
    ev = energy.evaluate(q, 2, project=False, terms=terms)
    assert ev.value > 0.0
    assert relative_error(fd_gradient(energy, q, terms), ev.grad) < FD_RTOL
    H = ev.hess.toarray()
    assert relative_error(fd_hessian(energy, q, terms), H) < FD_RTOL
    assert np.abs(H - H.T).max() <= 1e-12 * np.abs(H).max()


def test_bending_blocks_match_finite_differences_on_their_own_scale():
    energy = small_energy(True)
    q = random_state(energy, np.random.default_rng(3))
    H = energy.evaluate(q, 2, project=False, terms=("bending",)).hess.toarray()
    Hfd = fd_hessian(energy, q, ("bending",))
    k = 3 * energy.n_vertices
    for block in (np.s_[:k, :k], np.s_[:k, k:], np.s_[k:, k:]):
        assert relative_error(Hfd[block], H[block]) < FD_RTOL


def test_clamped_edge_dofs_do_not_enter_the_energy():
    energy = small_energy(True)
    q = random_state(energy, np.random.default_rng(5))
    ev = energy.evaluate(q, 2, project=False)
    dofs = energy.clamped_edge_dofs
    assert len(dofs) == 2  # the x = 0 side of the 3 × 2 cell mesh
    assert np.all(ev.grad[dofs] == 0.0) and abs(ev.hess[dofs]).sum() == 0.0
    q2 = q.copy()
    q2[dofs] += 0.3
    assert energy.evaluate(q2, 0).value == ev.value


@pytest.mark.parametrize("project", [True, "eigen", "gauss-newton"])
def test_projected_hessian_is_positive_semidefinite(project):
    energy = small_energy(True)
    q = random_state(energy, np.random.default_rng(11), bend=20.0)
    q[:3 * energy.n_vertices] *= 0.9  # compressed: the membrane's geometric stiffness is negative
    exact = np.linalg.eigvalsh(energy.evaluate(q, 2, project=False).hess.toarray())
    H = energy.evaluate(q, 2, project=project).hess.toarray()
    w = np.linalg.eigvalsh(H)
    assert exact.min() < -1e-6 * exact.max()  # the state is indefinite: projection has work to do
    assert w.min() >= -1e-10 * w.max()


def test_projection_keeps_the_hessian_at_the_stress_free_flat_state():
    energy = small_energy(True)
    q = energy.initial_dofs(np.column_stack([energy.rest, np.zeros(energy.n_vertices)]))
    exact = energy.evaluate(q, 2, project=False).hess
    for project in (True, "gauss-newton"):
        H = energy.evaluate(q, 2, project=project).hess
        assert abs(H - exact).max() <= 1e-9 * abs(exact).max()


def test_evaluation_is_deterministic():
    energy = small_energy(True)
    q = random_state(energy, np.random.default_rng(2))
    a = energy.evaluate(q, 2, project=True)
    b = energy.evaluate(q, 2, project=True)
    c = small_energy(True).evaluate(q, 2, project=True)
    for other in (b, c):
        assert other.value == a.value
        assert other.grad.tobytes() == a.grad.tobytes()
        assert other.hess.data.tobytes() == a.hess.data.tobytes()
        assert np.array_equal(other.hess.indices, a.hess.indices)


@pytest.mark.parametrize("terms", CASES)
@pytest.mark.parametrize("clamp", [False, "box"])
def test_the_fallback_hessian_equals_a_projected_evaluation_bit_for_bit(clamp, terms):
    """`evaluate(..., project=False, fallback=True).projected()` (Newton's fallback, from the exact
    evaluation's element pass) is the Hessian of `evaluate(..., project=True)` to the last bit, on a
    compressed, bent state where the projection changes it; the exact Hessian, value and gradient
    are those of a plain exact evaluation."""
    energy = small_energy(clamp)
    q = random_state(energy, np.random.default_rng(12), bend=20.0)
    q[:3 * energy.n_vertices] *= 0.9
    both = energy.evaluate(q, 2, project=False, terms=terms, fallback=True)
    exact = energy.evaluate(q, 2, project=False, terms=terms)
    projected = energy.evaluate(q, 2, project=True, terms=terms)
    got = both.projected()
    assert abs(got - exact.hess).max() > 1e-6 * abs(exact.hess).max()  # the projection has work to do
    assert np.array_equal(got.indptr, projected.hess.indptr) and np.array_equal(got.indices, projected.hess.indices)
    assert got.data.tobytes() == projected.hess.data.tobytes()
    assert both.hess.data.tobytes() == exact.hess.data.tobytes()
    assert both.value == exact.value and both.grad.tobytes() == exact.grad.tobytes()
    assert exact.projected is None
    with pytest.raises(ValueError, match="fallback"):
        energy.evaluate(q, 2, project=True, fallback=True)


def test_the_membrane_hessian_takes_a_given_stress_in_its_geometric_stiffness_alone():
    """Newton's mixed first iteration (`newton.minimize`) gives the membrane Hessian a stress of its
    own. Against second differences of quadratic functions (exact up to round-off): with stress 0
    the face Hessian is w BᵀDB, B the central difference of the Green strain (quadratic in x); a
    stress S adds the Hessian of w Sᵀε(x) with S held fixed; and the stress at x itself gives the
    exact Hessian bit for bit, the energy and gradient never change."""
    from pipeline.sim.shell.membrane import green_strain, deformation_gradient, membrane_terms

    energy = small_energy(False)
    x = random_state(energy, np.random.default_rng(7))[:3 * energy.n_vertices].reshape(-1, 3)
    args = (x, energy.tris, energy.grad, energy.area, energy.thickness, energy.D, 2)
    m, w, h = len(energy.tris), energy.area * energy.thickness, 1e-3
    exact = membrane_terms(*args)
    same = membrane_terms(*args, stress=energy.membrane_stress(x))
    for a, b in zip(exact, same):
        assert np.array_equal(a, b)

    def strain(shift):  # (m, 3) Green strain of every face with its corners moved by shift (m, 9)
        corners = x[energy.tris] + shift.reshape(m, 3, 3)
        flat = corners.reshape(-1, 3)
        tris = np.arange(3 * m).reshape(m, 3)
        return green_strain(deformation_gradient(flat, tris, energy.grad))

    unit = np.eye(9)
    B = np.stack([(strain(np.tile(h * unit[i], (m, 1))) - strain(np.tile(-h * unit[i], (m, 1)))) / (2 * h)
                  for i in range(9)], axis=2)  # (m, 3, 9)
    _, g0, H0 = membrane_terms(*args, stress=np.zeros((m, 3)))
    assert np.array_equal(g0, exact[1])
    material = w[:, None, None] * np.transpose(B, (0, 2, 1)) @ energy.D @ B
    assert relative_error(H0, material) < 1e-9
    S = np.random.default_rng(8).normal(scale=1e6, size=(m, 3))
    phi = lambda shift: w * np.einsum("mi,mi->m", S, strain(shift))  # noqa: E731
    geometric = np.zeros((m, 9, 9))
    for i in range(9):  # loops over the 81 second differences of a 9-dof face
        for j in range(9):
            e_i, e_j = np.tile(h * unit[i], (m, 1)), np.tile(h * unit[j], (m, 1))
            geometric[:, i, j] = (phi(e_i + e_j) - phi(e_i - e_j) - phi(e_j - e_i) + phi(-e_i - e_j)) / (4 * h * h)
    H = membrane_terms(*args, stress=S)[2]
    assert relative_error(H - H0, geometric) < 1e-9


def test_unknown_projection_or_term_is_an_error():
    energy = small_energy(False)
    q = random_state(energy, np.random.default_rng(0))
    with pytest.raises(ValueError, match="project"):
        energy.evaluate(q, 2, project="newton")
    with pytest.raises(ValueError, match="unknown term"):
        energy.evaluate(q, 0, terms=("shear",))


def _literal_cross_jacobian(p, q, pc, qc):
    """`bending._cross_jacobian` as a loop over the position blocks (its form before the constant map)."""
    J = np.zeros((len(p), 3, 3 * len(pc)))
    mq, mp = -bending.cross_matrix(q), bending.cross_matrix(p)
    for j in range(len(pc)):
        if pc[j]:
            J[:, :, 3 * j:3 * j + 3] += pc[j] * mq
        if qc[j]:
            J[:, :, 3 * j:3 * j + 3] += qc[j] * mp
    return J


def _literal_cross_second(g, pc, qc):
    """`bending._cross_second` as a loop over the block pairs: ∂²/∂p∂q (g·p × q) = −[g]×, ∂²/∂q∂p = [g]×."""
    nb = len(pc)
    G = bending.cross_matrix(g)
    H = np.zeros((len(g), 3 * nb, 3 * nb))
    for j in range(nb):
        for l in range(nb):
            c = pc[j] * qc[l]
            if c:
                H[:, 3 * j:3 * j + 3, 3 * l:3 * l + 3] -= c * G
                H[:, 3 * l:3 * l + 3, 3 * j:3 * j + 3] += c * G
    return H


@pytest.mark.parametrize("pc, qc", [(bending._V_P, bending._V_Q), (bending._W_P, bending._W_Q),
                                    (bending._C_P, bending._C_Q), ((-1, 1, 0), (-1, 0, 1))])
def test_cross_product_derivatives_equal_the_literal_block_loops_bit_for_bit(pc, qc):
    """The constant linear maps that form the cross products' Jacobian and second derivatives in one
    matrix product give the loops' values exactly (entries with exact zeros, −0 and large and small
    magnitudes included): the shell's results do not depend on which form runs."""
    rng = np.random.default_rng(7)
    k = 500
    p, q, g = (rng.standard_normal((k, 3)) * 10.0 ** rng.uniform(-8, 8, (k, 1)) for _ in range(3))
    g[:20] = 0.0
    g[20:40, 1] = -0.0
    p[40:60] = -0.0
    assert bending._cross_jacobian(p, q, pc, qc).tobytes() == _literal_cross_jacobian(p, q, pc, qc).tobytes()
    assert bending._cross_second(g, pc, qc).tobytes() == _literal_cross_second(g, pc, qc).tobytes()


@pytest.mark.parametrize("kind", ["grid", "jittered"])
def test_edge_stencil_positions_are_the_csr_entries_of_their_dof_pairs(kind):
    """The data positions of the edge stencils' Hessians (gathered from a face beside each edge)
    are, for every one of the 12 × 12 dof pairs of every edge, the CSR entry of that (row, column)
    pair, found literally by a search of the pattern's sorted (row, column) keys; boundary edges
    (one face, the missing vertex replaced by the edge's first) included."""
    mesh = mesh_of(kind, 0.02, 0.015, 4, seed=2)
    energy = ShellEnergy(mesh.rest, mesh.tris, plane_stress_matrix(E, NU), 1e-3)
    pattern = energy.pattern()
    got = energy._edge_positions()
    stencil = bending.edge_stencil(energy.topology)  # (e, 4)
    dofs = (3 * stencil[:, :, None] + np.arange(3)).reshape(len(stencil), 12)
    rows = np.repeat(np.arange(energy.n_dofs), np.diff(pattern.indptr))
    keys = rows * energy.n_dofs + pattern.indices  # sorted: CSR rows in order, columns sorted
    assert np.all(np.diff(keys) > 0)
    wanted = dofs[:, :, None] * energy.n_dofs + dofs[:, None, :]
    expected = np.searchsorted(keys, wanted)
    assert np.array_equal(keys[expected], wanted)  # every pair is in the pattern
    assert energy.topology.boundary.any()
    assert got.shape == expected.shape and np.array_equal(got, expected)
