"""The compiled element pass (pipeline.sim.shell.kernels, numba) against the numpy formulation it
replaces, which stays the reference (and runs where numba is not installed): the same energies,
gradients and Hessians to round-off on bent, stretched states with free, clamped and box-clamped
edges and a cut sheet, every projection, a given mixed stress; the scatter is np.bincount's bytes,
the altitudes, the reduced coordinates and the membrane strains numpy's, and Uᵀ (K U) numpy's where
BLAS sums by fused multiply-adds. The finite-difference checks (test_derivatives.py) run on both passes."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.sim.fem import plane_stress_matrix
from pipeline.sim.shell import bending, kernels
from pipeline.sim.shell.energy import EdgePart, FacePart, ShellEnergy, reduced_hessian
from pipeline.sim.shell.membrane import membrane_terms
from tests.sim.shell.cases import E, NU, mesh_of
from tests.sim.shell.test_derivatives import random_state, small_energy

pytestmark = pytest.mark.skipif(not kernels.AVAILABLE, reason="numba is not installed (the `fast` extra)")

# Round-off of the two summation orders: entries are sums of up to ~10⁴-fold cancelling products,
# so the bound is relative to the largest entry of the array compared.
RTOL = 1e-11


def both(monkeypatch, f):
    """f() with the compiled kernels, then with numpy alone."""
    monkeypatch.setattr(kernels, "AVAILABLE", True)
    compiled = f()
    monkeypatch.setattr(kernels, "AVAILABLE", False)
    return compiled, f()


def assert_close(a, b, rtol=RTOL):
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape
    scale = np.abs(b).max()
    assert scale > 0.0
    assert np.abs(a - b).max() <= rtol * scale, (np.abs(a - b).max(), scale)


def cut_energy() -> ShellEnergy:
    """A jittered sheet with a slit: the faces above and below a line share no vertex along it (the
    crack's two sides are boundary edges inside the sheet), as a break leaves it."""
    mesh = mesh_of("jittered", 0.04, 0.03, 6, seed=3)
    rest, tris = mesh.rest.copy(), mesh.tris.copy()
    centroid = rest[tris].mean(axis=1)
    on_line = np.abs(rest[:, 1] - np.median(rest[:, 1])) < 1e-3
    assert on_line.any()
    above = centroid[:, 1] > np.median(rest[:, 1])
    copies = np.flatnonzero(on_line & (rest[:, 0] < 0.02))
    new_index = np.full(len(rest), -1)
    new_index[copies] = len(rest) + np.arange(len(copies))
    rest = np.vstack([rest, rest[copies]])
    moved = np.where(above[:, None] & (new_index[tris] >= 0), new_index[tris], tris)
    energy = ShellEnergy(rest, moved, plane_stress_matrix(E, NU), 1e-4)
    uncut = ShellEnergy(mesh.rest, mesh.tris, plane_stress_matrix(E, NU), 1e-4)
    assert energy.topology.boundary.sum() > uncut.topology.boundary.sum()  # the slit's sides
    return energy


ENERGIES = {"free": lambda: small_energy(False), "clamped": lambda: small_energy(True, True),
            "box": lambda: small_energy("box", True), "cut": cut_energy}


@pytest.mark.parametrize("project", [False, True, "eigen"])
@pytest.mark.parametrize("case", sorted(ENERGIES))
def test_the_compiled_pass_gives_the_numpy_numbers(monkeypatch, case, project):
    energy = ENERGIES[case]()
    q = random_state(energy, np.random.default_rng(4), bend=5.0)
    for order in (0, 1, 2):
        got, want = both(monkeypatch, lambda: energy.evaluate(q, order, project=project))
        assert got.parts["membrane"] == pytest.approx(want.parts["membrane"], rel=1e-13)
        assert got.parts["bending"] == pytest.approx(want.parts["bending"], rel=1e-13)
        if order >= 1:
            assert_close(got.grad, want.grad)
        if order == 2:
            assert np.array_equal(got.hess.indptr, want.hess.indptr)
            assert np.array_equal(got.hess.indices, want.hess.indices)
            assert_close(got.hess.data, want.hess.data)
    if project is False:  # Newton's fallback and a mixed stress
        stress = np.random.default_rng(5).normal(scale=1e6, size=(len(energy.tris), 3))
        got, want = both(monkeypatch, lambda: energy.evaluate(q, 2, project=False, fallback=True, stress=stress))
        assert_close(got.hess.data, want.hess.data)
        assert_close(got.projected().data, want.projected().data)


def test_each_kernel_gives_the_numpy_numbers(monkeypatch):
    """Kernel by kernel, on a 10 × 10 grid sheet bent, stretched and perturbed."""
    mesh = mesh_of("grid", 0.05, 0.05, 10)
    energy = ShellEnergy(mesh.rest, mesh.tris, plane_stress_matrix(E, NU), 1e-4)
    rng = np.random.default_rng(9)
    x = random_state(energy, rng, bend=10.0)[:3 * energy.n_vertices].reshape(-1, 3)
    top, none = energy.topology, np.zeros(energy.n_edges, dtype=bool)
    for order in (0, 1, 2):
        got, want = both(monkeypatch, lambda: bending.edge_angles(x, top, none, energy.directors, order))
        for a, b in zip(got, want):
            if b is not None:
                assert_close(a, b)
        stress = rng.normal(scale=1e6, size=(len(energy.tris), 3))
        for s in (None, stress):
            got, want = both(monkeypatch, lambda: membrane_terms(x, energy.tris, energy.grad, energy.area,
                                                                 energy.thickness, energy.D, order, s))
            for a, b in zip(got, want):
                assert (a is None) == (b is None)
                if b is not None:
                    assert_close(a, b)
    sff = bending.FaceSFF(x, np.zeros(energy.n_edges), energy.tris, top, none, energy.directors, 2)
    c, base = rng.normal(size=(len(energy.tris), 3)), rng.normal(size=(len(energy.tris), 9, 9))
    got, want = both(monkeypatch, lambda: sff.plus_altitude_part(base, c))
    assert_close(got - base, want - base)


def blas_sums_by_fma(monkeypatch) -> bool:
    """Whether numpy's batched products give the compiled `reduced_hessian`'s bytes on random
    matrices (this machine's BLAS sums by fused multiply-adds in order), which they match to
    round-off in any case."""
    rng = np.random.default_rng(15)
    U, K, base = rng.normal(size=(50, 6, 21)), rng.normal(size=(50, 6, 6)), rng.normal(size=(50, 9, 9))
    got, want = both(monkeypatch, lambda: reduced_hessian(U, K, base))
    assert_close(got, want, rtol=1e-14)
    return got.tobytes() == want.tobytes()


def test_the_scatter_is_np_bincount_bit_for_bit(monkeypatch):
    """kernels.scatter of formed element matrices gives np.bincount's bytes; kernels.scatter_reduced,
    which forms the face and edge parts as it scatters them, gives the bytes of the parts formed by
    numpy and scattered by np.bincount where BLAS sums by fused multiply-adds (as
    `reduced_hessian` does), else theirs to round-off; with and without the edge part, on a box
    clamp's sheet (its border's clamped interior edges take their own Hessians)."""
    energy = small_energy("box")
    q = random_state(energy, np.random.default_rng(6))
    face, edge = energy.element_terms(q, 2, project=False)[3]
    assert isinstance(face, FacePart) and isinstance(edge, EdgePart) and len(edge.ic)
    formed = face.array(), edge.array()
    got, want = both(monkeypatch, lambda: energy.pattern().assemble(formed[0], (formed[1], energy._edge_positions())))
    assert got.data.tobytes() == want.data.tobytes()
    got, want = both(monkeypatch, lambda: energy.pattern().assemble(formed[0]))
    assert got.data.tobytes() == want.data.tobytes()
    exact = kernels.FMA and blas_sums_by_fma(monkeypatch)
    for H in ((face, edge), (face, None)):
        got, want = both(monkeypatch, lambda: energy._assemble(H))
        assert np.array_equal(got.indices, want.indices) and np.array_equal(got.indptr, want.indptr)
        assert_close(got.data, want.data, rtol=1e-14)
        if exact:
            assert got.data.tobytes() == want.data.tobytes()


def test_the_altitudes_and_reduced_coordinates_are_numpy_s_bytes(monkeypatch):
    """kernels.altitudes and kernels.reduced_coordinates repeat numpy's operations in numpy's order
    (FaceSFF's rows of ∇h and of the slots' angle gradients are copies), so they give its bytes:
    compared with the edges' angles held fixed (those differ at round-off, above) on free, clamped,
    box-clamped (a clamped interior edge) and cut sheets, and on random and flat triangles."""
    rng = np.random.default_rng(11)
    for flat in (False, True):
        x = rng.normal(size=(40, 3))
        if flat:
            x[:, 2] = 0.0  # −0 and +0 zeros: the sums must start where numpy's do
        tris = np.array([rng.choice(40, 3, replace=False) for _ in range(60)])
        for order in (0, 1):
            got, want = both(monkeypatch, lambda: bending.face_altitudes(x, tris, order)[:2])
            assert got[0].tobytes() == want[0].tobytes()
            assert order == 0 or got[1].tobytes() == want[1].tobytes()
    for case in sorted(ENERGIES):
        energy = ENERGIES[case]()
        x, phi = energy.split(random_state(energy, np.random.default_rng(12), bend=5.0))
        args = (x, energy.topology, energy.clamped, energy.directors, 2)
        angles, clamped = bending.edge_angles(*args), bending.clamped_interior_angles(*args)
        monkeypatch.setattr(bending, "edge_angles", lambda *a: angles)
        monkeypatch.setattr(bending, "clamped_interior_angles", lambda *a: clamped)
        got, want = both(monkeypatch, lambda: bending.FaceSFF(x, phi, energy.tris, energy.topology, energy.clamped,
                                                              energy.directors, 2))
        for name in ("U", "L", "II", "h"):
            assert getattr(got, name).tobytes() == getattr(want, name).tobytes(), (case, name)
        monkeypatch.undo()
        if case == "box":
            assert len(clamped[0])  # the box's border: a clamped interior edge takes its own angles


def test_the_strains_and_stresses_are_numpy_s_bytes(monkeypatch):
    """kernels.green_strains repeats numpy's operations in numpy's order, so the membrane stress and
    the mixed iterations' linearized stress (ShellEnergy.membrane_stress, .linearized_stress) are
    numpy's bytes: on free, clamped, box-clamped and cut sheets bent and stretched, flat and at rest
    (whose −0 and +0 zeros test where the sums start), and with random displacements."""
    rng = np.random.default_rng(13)
    for case in sorted(ENERGIES):
        energy = ENERGIES[case]()
        bent = random_state(energy, np.random.default_rng(14), bend=5.0)[:3 * energy.n_vertices]
        rest = np.column_stack([energy.rest, np.zeros(energy.n_vertices)]).ravel()
        for x in (bent, rest, -rest):
            dx = rng.normal(scale=1e-3, size=x.shape)
            for f in (lambda: energy.membrane_stress(x), lambda: energy.linearized_stress(x, dx),
                      lambda: energy.linearized_stress(x, np.zeros_like(x))):
                got, want = both(monkeypatch, f)
                assert got.tobytes() == want.tobytes(), case


def test_the_dihedral_kernel_skips_only_exact_zeros():
    """The dihedral kernel's sums run over the Jacobian's nonzero rows alone; the rows it keeps are
    every row where a perturbed stencil's Jacobian can be nonzero, checked against the full (9, 12)
    Jacobian formed the long way (∂(v, w, a)/∂(x_a, x_b, x_o0, x_o1) by finite differences)."""
    nz, n_nz = kernels._jacobian_nonzeros()
    keep = np.zeros((9, 12), dtype=bool)
    for j in range(12):
        keep[nz[j, :n_nz[j]], j] = True
    rng = np.random.default_rng(13)
    X = rng.normal(size=(4, 3))

    def vwa(X):
        xa, xb, x0, x1 = X
        return np.concatenate([np.cross(xa - x0, xb - x0), np.cross(xb - x1, xa - x1), xb - xa])

    J = np.zeros((9, 12))
    for j in range(12):
        d = np.zeros(12)
        d[j] = 1e-6
        J[:, j] = (vwa(X + d.reshape(4, 3)) - vwa(X - d.reshape(4, 3))) / 2e-6
    assert np.all(np.abs(J[~keep]) < 1e-12)  # what it skips is zero
    assert np.all(np.abs(J[keep]) > 1e-6)  # and every row it keeps is used (random positions: no zero there)


def test_the_compiled_reduced_hessian_sums_as_blas_does(monkeypatch):
    """kernels.reduced_hessian (Uᵀ (K U) + the corners' block) against numpy's two batched products:
    to round-off always, and where this machine's BLAS sums by fused multiply-adds in order (probed
    on random matrices: so it does on this project's machines), to the byte on the reduced
    coordinates of free, clamped, box-clamped and cut sheets, whose exact zeros test the sums'
    start (+0.0) too."""
    if not kernels.FMA:
        pytest.skip("the CPU has no fused multiply-add: numpy's products run")
    blas_fma = blas_sums_by_fma(monkeypatch)
    rng = np.random.default_rng(15)
    for case in sorted(ENERGIES):
        energy = ENERGIES[case]()
        x, phi = energy.split(random_state(energy, np.random.default_rng(16), bend=5.0))
        sff = bending.FaceSFF(x, phi, energy.tris, energy.topology, energy.clamped, energy.directors, 2)
        assert np.any(sff.U == 0.0)
        m = len(energy.tris)
        K = np.transpose(sff.L, (0, 2, 1)) @ energy.Q @ sff.L + sff.rank_coefficients(rng.normal(size=(m, 3)))
        base = rng.normal(size=(m, 9, 9))
        got, want = both(monkeypatch, lambda: reduced_hessian(sff.U, K, base))
        assert_close(got, want, rtol=1e-14)
        if blas_fma:
            assert got.tobytes() == want.tobytes(), case


def _every_pair_candidate(lo, hi, edges, faces, rest, r2) -> bool:
    """`kernels.any_candidate`'s question asked of every pair of primitives at once (numpy)."""
    d2 = np.sum((rest[:, None, :] - rest[None, :, :]) ** 2, axis=-1)
    may = (d2 >= r2) & ~np.eye(len(rest), dtype=bool)

    def meet(ids_a, ids_b):  # (p, k) and (q, l) vertex ids: whether the boxes of every pair overlap
        alo, ahi = lo[ids_a].min(axis=1), hi[ids_a].max(axis=1)
        blo, bhi = lo[ids_b].min(axis=1), hi[ids_b].max(axis=1)
        return np.all((alo[:, None] <= bhi[None]) & (blo[None] <= ahi[:, None]), axis=-1)

    def any_may(ids_a, ids_b):  # whether some cross vertex pair of every pair may collide
        return np.any(may[ids_a[:, None, :, None], ids_b[None, :, None, :]], axis=(2, 3))

    def disjoint(ids_a, ids_b):
        return ~np.any(ids_a[:, None, :, None] == ids_b[None, :, None, :], axis=(2, 3))

    ee = meet(edges, edges) & disjoint(edges, edges) & any_may(edges, edges)
    verts = np.arange(len(rest))[:, None]
    fv = meet(faces, verts) & disjoint(faces, verts) & any_may(faces, verts)
    return bool(ee.any() or fv.any())


def test_any_candidate_answers_as_every_pair_tested():
    """The compiled broad phase (cells, counting sort, one test cell per pair, the rest-space
    shortcut `_surely_excluded`) gives the answer of every pair tested on a small sheet folded, bent and
    perturbed, with static and swept boxes and exclusion radii from half an edge to the whole
    sheet, some of them exactly a vertex pair's rest distance (a pair at the radius may collide)."""
    rng = np.random.default_rng(8)
    k = 9
    u, v = np.meshgrid(np.linspace(0.0, 0.04, k), np.linspace(0.0, 0.02, k // 2 + 1))
    rest = np.column_stack([u.ravel(), v.ravel()]) + rng.uniform(-1e-4, 1e-4, (u.size, 2))
    quads = [[j * k + i, j * k + i + 1, (j + 1) * k + i + 1, (j + 1) * k + i]
             for j in range(k // 2) for i in range(k - 1)]
    faces = np.array([[q[0], q[1], q[2]] for q in quads] + [[q[0], q[2], q[3]] for q in quads], np.int64)
    edges = np.unique(np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1), axis=0)
    edge = 0.005
    answers = []
    for trial in range(40):
        fold = rng.uniform(0.0, 0.003) if trial % 2 else None
        x = np.column_stack([rest, 0.5 * rest[:, 0] ** 2])
        if fold is not None:  # the right half folded back over the left, `fold` above it
            right = rest[:, 0] > 0.02
            x[right] = np.column_stack([0.04 - rest[right, 0], rest[right, 1], np.full(right.sum(), fold)])
        x += rng.normal(size=x.shape) * 2e-4 * (trial % 3)
        dx = rng.normal(size=x.shape) * 1e-3 * (trial % 4)
        pad = rng.uniform(0.0, 1e-3)
        lo, hi = np.minimum(x, x + dx) - pad, np.maximum(x, x + dx) + pad
        pair = rng.integers(0, len(rest), 2)
        for r2 in ((0.5 * edge) ** 2, (2.5 * edge) ** 2, (6.0 * edge) ** 2, 0.01,
                   float(np.sum((rest[pair[0]] - rest[pair[1]]) ** 2))):
            got = kernels.any_candidate(np.ascontiguousarray(lo), np.ascontiguousarray(hi), edges, faces, rest, r2)
            assert got == _every_pair_candidate(lo, hi, edges, faces, rest, r2), (trial, r2)
            answers.append(got)
    assert 20 < sum(answers) < len(answers) - 20
