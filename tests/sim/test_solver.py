"""Every solver path gives the reference (SuperLU) displacement, including warm-started PCG across
a remesh; and the bench's quick mode runs (format only, no timing assertions)."""
from __future__ import annotations

import json

import numpy as np
import scipy.sparse as sp
import pytest

from pipeline.sim import solver
from pipeline.sim.fem import stiffness_matrix
from pipeline.sim.mesh import jittered_mesh
from pipeline.sim.remesh import break_node
from tests.conftest import E, NU, T


def _problem(mesh):
    K = stiffness_matrix(mesh.pos, mesh.tris, "cst", E, NU, T)
    n = mesh.n_nodes
    fixed = np.flatnonzero(mesh.rest[:, 1] < 1e-9)[:2]
    prescribed = np.zeros(2 * n, dtype=bool)
    prescribed[2 * fixed] = prescribed[2 * fixed + 1] = True
    f = np.zeros(2 * n)
    top = np.flatnonzero(mesh.rest[:, 1] > mesh.rest[:, 1].max() - 1e-9)
    f[2 * top[0]], f[2 * top[-1]] = -5.0, 5.0
    return K, f, prescribed


@pytest.fixture(scope="module")
def meshes():
    m0 = jittered_mesh(0.3, 0.2, 16, 0.3, np.random.default_rng(0))
    centre = int(np.argmin(np.linalg.norm(m0.rest - [0.15, 0.1], axis=1)))
    m1 = break_node(m0, centre, np.array([0.0, 1.0])).mesh  # a remeshed sheet: new dofs appended
    return m0, m1


@pytest.mark.parametrize("method", ["splu", "cholmod", "pcg", "auto"])
def test_every_solver_matches_the_reference(meshes, method):
    m0, m1 = meshes
    cache = None
    for mesh in (m0, m1):  # the second solve warm-starts from the first (pcg) across the remesh
        K, f, prescribed = _problem(mesh)
        ref = solver.solve("splu", K, f, prescribed)[0]
        u, cache = solver.solve(method, K, f, prescribed, cache)
        assert np.linalg.norm(u - ref) <= 1e-8 * np.linalg.norm(ref)
        assert np.all(u[prescribed] == 0.0)
    if method == "pcg":
        assert cache.method == "pcg" and cache.iterations > 0 and not cache.factorized
    if method == "cholmod":
        assert cache.method == ("cholmod" if solver.cholmod_available() else "splu")


def test_prescribed_values_are_imposed(meshes):
    m0, _ = meshes
    K, f, prescribed = _problem(m0)
    values = np.where(prescribed, 1e-4, 0.0)
    for method in ("splu", "cholmod"):
        u, _ = solver.solve(method, K, np.zeros_like(f), prescribed, values=values)
        np.testing.assert_allclose(u[prescribed], 1e-4)
        # a rigid translation of every fixed dof moves the whole sheet rigidly
        np.testing.assert_allclose(u, 1e-4, rtol=1e-8)


def test_cholmod_reuses_its_analysis_for_an_unchanged_pattern(meshes):
    if not solver.cholmod_available():
        pytest.skip("scikit-sparse is not installed (make setup installs it)")
    m0, _ = meshes
    K, f, prescribed = _problem(m0)
    _, c1 = solver.solve("cholmod", K, f, prescribed)
    _, c2 = solver.solve("cholmod", 1.5 * K, f, prescribed, c1)
    assert c2.factor.symbolic is c1.factor.symbolic


def test_bench_quick_mode_writes_its_results(tmp_path, monkeypatch):
    import bench.__main__ as bench

    monkeypatch.setattr(bench, "bench_texture", lambda out, repeats: {
        "turbulence_mtexel_per_s": 1.0, "turbulence": {"min": 1.0, "max": 1.0}, "step_s": 0.1,
        "step": {"min": 0.1, "max": 0.1}})
    monkeypatch.setattr(bench, "bench_render", lambda out, quick: {
        "variant": "x", "width": 1, "height": 1, "spp": 1, "preview": True, "render_s": 1.0,
        "samples_per_s": 1.0, "outside_s": 0.1, "overhead_percent": 10.0})
    monkeypatch.setattr(bench, "PAPER_SIZES", [(8, 0), (12, 1)])
    assert bench.main(["--quick", "--out", str(tmp_path)]) == 0
    results = json.loads((tmp_path / "results.json").read_text())
    rows = results["simulation"]["rows"]
    assert [r["triangles"] for r in rows] == [64, 144]
    for r in rows:
        assert set(r["seconds"]) == {"solve", "tensor", "remesh", "arrays", "write", "total"}
        assert r["paper_seconds"] > 0 and r["spread"][0] <= r["spread"][1]
    assert np.isfinite(results["simulation"]["growth_exponent"])
    md = (tmp_path / "results.md").read_text()
    assert "| 64 |" in md and "Texture" in md and "Render" in md


@pytest.mark.parametrize("simplicial", [True, False])  # a simplicial LDLᵀ, or CHOLMOD's choice (supernodal LLᵀ)
def test_indefinite_matrix_falls_back_to_pivoted_lu(simplicial, monkeypatch):
    if not solver.cholmod_available():
        pytest.skip("scikit-sparse is not installed (make setup installs it)")
    import scipy.sparse as sp

    if not simplicial:
        monkeypatch.setattr(solver, "SIMPLICIAL_BELOW", 0)
    mesh = jittered_mesh(0.3, 0.2, 40, 0.3, np.random.default_rng(1))  # large enough for supernodal LLᵀ
    K, f, prescribed = _problem(mesh)
    shift = 0.5 * np.median(K.diagonal())
    K = sp.csr_matrix(K - shift * sp.identity(K.shape[0]))  # symmetric, not positive definite
    u, cache = solver.solve("cholmod", K, f, prescribed)
    free = ~prescribed
    residual = (K @ u - f)[free]
    assert np.linalg.norm(residual) <= 1e-8 * np.linalg.norm(f)
    assert cache.method == "splu"


@pytest.mark.parametrize("method", ["splu", "cholmod", "pcg"])
def test_lower_triangle_system_gives_the_same_solution(meshes, method):
    from pipeline.sim.fem import cst_stiffness, free_system

    m0, _ = meshes
    Ke, dofs = cst_stiffness(m0.pos, m0.tris, E, NU, T)
    K, f, prescribed = _problem(m0)
    free = ~prescribed
    full, rhs = free_system(len(free), Ke, dofs, free, f)
    low, rhs_low = free_system(len(free), Ke, dofs, free, f, lower=True)
    assert low.nnz < 0.6 * full.nnz
    dense = full.toarray()  # equal up to summation order: entries that cancel to ~0 differ by ulps
    np.testing.assert_allclose((low + low.T - sp.diags(low.diagonal())).toarray(), dense, rtol=1e-12,
                               atol=1e-15 * np.abs(dense).max())
    ref = solver.solve_free("splu", full, rhs, free)[0]
    u = solver.solve_free(method, low, rhs_low, free, lower=True)[0]
    assert np.linalg.norm(u - ref) <= 1e-8 * np.linalg.norm(ref)


def _element_problem(mesh, model="cst"):
    from pipeline.sim.fem import element_matrices

    Ke, dofs = element_matrices(mesh.pos, mesh.tris, model, E, NU, T)
    _, f, prescribed = _problem(mesh)
    return Ke, dofs, f, ~prescribed[0::2]


@pytest.mark.parametrize("method", ["splu", "cholmod", "pcg"])
@pytest.mark.parametrize("model", ["cst", "truss"])
def test_element_solve_matches_the_reference_across_a_remesh(meshes, method, model):
    from pipeline.sim.fem import stiffness_matrix

    cache = None
    for step, mesh in enumerate(meshes):
        Ke, dofs, f, free_nodes = _element_problem(mesh, model)
        values = np.where(np.repeat(free_nodes, 2), 0.0, 1e-5 * np.arange(2 * mesh.n_nodes) / mesh.n_nodes)
        u, cache = solver.solve_elements(method, Ke, dofs, free_nodes, f, cache, values)
        K = stiffness_matrix(mesh.pos, mesh.tris, model, E, NU, T)
        ref = solver.solve("splu", K, f, ~np.repeat(free_nodes, 2), values=values)[0]
        assert np.linalg.norm(u - ref) <= 1e-8 * np.linalg.norm(ref)
        if method == "cholmod" and solver.cholmod_available():
            # the second solve keeps the first one's node order and appends the new nodes
            assert sorted(cache.factor.order.tolist()) == np.flatnonzero(free_nodes).tolist()
            assert cache.factor.appended == (0 if step == 0 else int(free_nodes.sum()) - len(first_order))
            if step == 0:
                first_order = cache.factor.order
            else:
                assert np.array_equal(cache.factor.order[:len(first_order)], first_order)


def test_element_solve_reuses_pattern_and_analysis_for_an_unchanged_topology(meshes):
    if not solver.cholmod_available():
        pytest.skip("scikit-sparse is not installed (make setup installs it)")
    m0, _ = meshes
    Ke, dofs, f, free_nodes = _element_problem(m0)
    _, c1 = solver.solve_elements("cholmod", Ke, dofs, free_nodes, f)
    u2, c2 = solver.solve_elements("cholmod", 2.0 * Ke, dofs, free_nodes, f, c1)
    assert c2.factor.lower is c1.factor.lower and c2.factor.symbolic is c1.factor.symbolic
    np.testing.assert_allclose(2.0 * u2, c1.u, rtol=1e-10, atol=1e-12 * np.abs(c1.u).max())


def test_element_solve_of_an_indefinite_matrix_falls_back_to_pivoted_lu():
    if not solver.cholmod_available():
        pytest.skip("scikit-sparse is not installed (make setup installs it)")
    from pipeline.sim.fem import assemble

    mesh = jittered_mesh(0.3, 0.2, 40, 0.3, np.random.default_rng(1))
    Ke, dofs, f, free_nodes = _element_problem(mesh)
    Ke = Ke * np.where(np.arange(len(Ke)) % 3 == 0, -1.0, 1.0)[:, None, None]  # inverted elements
    u, cache = solver.solve_elements("cholmod", Ke, dofs, free_nodes, f)
    free = np.repeat(free_nodes, 2)
    residual = (assemble(len(free), Ke, dofs) @ u - f)[free]
    assert cache.method == "splu"
    assert np.linalg.norm(residual) <= 1e-8 * np.linalg.norm(f)


def test_one_blas_thread_limits_every_library_and_keeps_its_controller_until_an_import(monkeypatch):
    """Inside one_blas_thread every loaded BLAS and OpenMP library runs one thread, and each gets
    back its own count on exit; the library list is found once and found again after an import
    (a new module may bring a native library)."""
    import sys
    import types

    from threadpoolctl import ThreadpoolController

    def counts():
        return [lib.num_threads for lib in ThreadpoolController().lib_controllers]

    solver.cholmod_available()  # loads CHOLMOD's BLAS, as one_blas_thread does first
    with ThreadpoolController().limit(limits=2):
        before = counts()
        with solver.one_blas_thread():
            inside = counts()
            first = solver._CONTROLLER[1]
        assert counts() == before
        assert inside and all(n == 1 for n in inside)
        with solver.one_blas_thread():
            assert solver._CONTROLLER[1] is first  # nothing imported: the same controller
        monkeypatch.setitem(sys.modules, "tearsheet_test_new_module", types.ModuleType("tearsheet_test_new_module"))
        with solver.one_blas_thread():
            assert solver._CONTROLLER[1] is not first
            assert all(n == 1 for n in counts())
        assert counts() == before
