"""The shell's ground plane (`[simulation] ground`, pipeline.sim.shell.contact): the barrier's
derivatives against finite differences, a line search that never crosses the plane, a dropped sheet
resting on the ground that carries exactly its weight, a sagging strip caught by the ground (and
passing through the same height without it), force balance, and the scene key's errors."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline import parse_scene
from pipeline.scene import SceneError
from pipeline.sim.shell.contact import Ground, ground_for
from pipeline.sim.stage import simulate

E, NU, T, RHO, G = 4.0e9, 0.3, 1.0e-4, 800.0, 9.81


def _ground(n: int, rng: np.random.Generator) -> tuple[Ground, np.ndarray]:
    ground = Ground(height=-0.01, dhat=1e-4, stiffness=rng.uniform(1.0, 2.0, n), active=rng.random(n) < 0.8)
    x = rng.normal(size=(n, 3)) * 1e-3
    x[:, 2] = -0.01 + rng.uniform(1e-6, 2e-4, n)  # half of them inside the contact distance
    return ground, x


def test_barrier_gradient_and_hessian_match_finite_differences():
    rng = np.random.default_rng(4)
    ground, x = _ground(200, rng)
    g, H = ground.derivatives(x)
    eps = 1e-10
    for i in np.flatnonzero(ground.active & (ground.distance(x) < ground.dhat))[:40]:
        d = ground.distance(x)[i]
        h = min(eps, 1e-3 * d)
        xp, xm = x.copy(), x.copy()
        xp[i, 2] += h
        xm[i, 2] -= h
        fd = (ground.energy(xp) - ground.energy(xm)) / (2 * h)
        assert fd == pytest.approx(g[i], rel=1e-5, abs=1e-12)
        fd2 = (ground.derivatives(xp)[0][i] - ground.derivatives(xm)[0][i]) / (2 * h)
        assert fd2 == pytest.approx(H[i], rel=1e-5)
    assert (H >= 0).all()  # convex
    far = ground.distance(x) >= ground.dhat
    assert (g[far] == 0).all() and (H[far] == 0).all() and (g[~ground.active] == 0).all()
    # C² at the contact distance: b, b', b'' all vanish there
    at = x.copy()
    at[:, 2] = ground.height + ground.dhat * (1 - 1e-9)
    gd, Hd = ground.derivatives(at)
    assert np.abs(gd).max() < 1e-12 and np.abs(Hd).max() < 1e-6


def test_no_line_search_step_crosses_the_ground():
    rng = np.random.default_rng(5)
    ground, x = _ground(500, rng)
    dx = rng.normal(size=x.shape) * 1e-3
    alpha = ground.max_step(x, dx)
    assert 0 < alpha <= 1
    d0, d1 = ground.distance(x), ground.distance(x + alpha * dx)
    a = ground.active
    assert (d1[a] >= (1 - 0.9) * d0[a] - 1e-18).all()
    assert np.isfinite(ground.energy(x + alpha * dx))


def _sheet(doc_simulation: dict, **sheet) -> dict:
    return {"sheet": {"width": 0.05, "height": 0.05, "resolution": 6, **sheet},
            "material": {"youngs_modulus": E, "poisson_ratio": NU, "thickness": T, "density": RHO},
            "simulation": {"mechanics": "shell", **doc_simulation}}


def test_a_dropped_sheet_never_passes_the_ground_and_rests_carrying_its_weight():
    """Falls 5 mm (free fall would take it 8.5 mm in the first frame), lands, rests within one
    thickness above the plane; at rest the ground's reaction is the sheet's weight (to 1e-6)."""
    doc = _sheet({"ground": -0.005, "steps": 6, "substeps": 4, "damping_mass": 5.0})
    steps = list(simulate(parse_scene(doc, "drop")))
    for s in steps:
        assert s.state.x[:, 2].min() > -0.005
    last = steps[-1]
    above = last.state.x[:, 2] + 0.005
    assert (above > 0).all() and (above <= T).all()
    (reaction,) = [r["reaction"] for r in last.report.loads if r["kind"] == "ground"]
    weight = RHO * T * 0.05 * 0.05 * G
    assert reaction[2] == pytest.approx(weight, rel=1e-6)
    assert abs(reaction[0]) < 1e-12 and abs(reaction[1]) < 1e-12
    assert last.report.energy["contact"] > 0


def _strip(ground: float | None) -> list:
    """A 0.1 × 0.02 m strip clamped at x ≤ 5 mm sagging under gravity (static: tip ≈ 29 mm down)."""
    sim = {"integrator": "static", "steps": 2, "substeps": 4}
    if ground is not None:
        sim["ground"] = ground
    doc = {"sheet": {"width": 0.1, "height": 0.02, "resolution": 20},
           "material": {"youngs_modulus": E, "poisson_ratio": 0.0, "thickness": T, "density": RHO},
           "loads": {"fixed": [{"box": [[0.0, 0.0], [0.005, 0.02]]}]},
           "simulation": {"mechanics": "shell", **sim}}
    return list(simulate(parse_scene(doc, "strip")))


def test_a_sagging_strip_is_caught_by_the_ground_and_the_forces_balance():
    free = _strip(None)[-1]
    assert free.state.x[:, 2].min() < -0.02  # without the ground it sags through z = −0.01
    steps = _strip(-0.01)
    for s in steps:
        assert s.state.x[:, 2].min() > -0.01
    last = steps[-1]
    touching = last.state.x[:, 2] + 0.01 < T
    assert touching.sum() >= 3  # the tip lies on the ground
    loads = {r["kind"]: np.array(r["reaction"]) for r in last.report.loads}
    weight = RHO * T * 0.1 * 0.02 * G
    assert loads["ground"][2] > 0.05 * weight
    assert loads["fixed"][2] + loads["ground"][2] == pytest.approx(weight, rel=1e-5)


def test_contact_is_deterministic():
    doc = _sheet({"ground": -0.005, "steps": 2, "substeps": 2})
    a = [s.state.x.tobytes() for s in simulate(parse_scene(doc, "drop"))]
    b = [s.state.x.tobytes() for s in simulate(parse_scene(doc, "drop"))]
    assert a == b


def test_ground_errors_name_the_key():
    with pytest.raises(SceneError, match=r"\[simulation\]\.ground"):
        parse_scene(_sheet({"ground": 0.0}), "bad")
    paper = {"sheet": {"width": 0.1, "height": 0.1, "resolution": 4},
             "loads": {"fixed": [{"at": [0.0, 0.0]}, {"at": [0.1, 0.0]}]}, "simulation": {"ground": -0.01}}
    with pytest.raises(SceneError, match=r"\[simulation\]\.ground: only the shell"):
        parse_scene(paper, "bad")


def test_ground_for_is_none_without_the_key_and_scales_with_the_weight():
    mass = np.array([1e-6, 2e-6])
    assert ground_for(None, T, mass, np.array([0, 0, -G]), np.ones(2, bool)) is None
    g = ground_for(-0.01, T, mass, np.array([0, 0, -G]), np.ones(2, bool))
    assert g.dhat == T and g.stiffness[1] == pytest.approx(2 * g.stiffness[0])


# --- contact between the sheet's pieces (ipctk) --------------------------------------------------
ipctk = pytest.importorskip("ipctk")


def _two_squares(gap: float):
    """Two 1 cm squares (2 triangles each) far apart in rest space, stacked `gap` apart in z."""
    from pipeline.sim.shell.contact import SheetContact

    sq = np.array([[0.0, 0.0], [0.01, 0.0], [0.01, 0.01], [0.0, 0.01]])
    rest = np.concatenate([sq, sq + [0.05, 0.0]])
    tris = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    contact = SheetContact.build(rest, tris, T, np.full(8, 1e-6), np.array([0.0, 0.0, -G]))
    x = np.column_stack([np.concatenate([sq, sq + [0.002, 0.003]]), np.r_[np.zeros(4), np.full(4, gap)]])
    return contact, x


def test_sheet_contact_gradient_matches_finite_differences_and_pushes_apart():
    contact, x = _two_squares(0.4 * T)
    value, grad, hess = contact.terms(x, 2)
    assert value > 0
    assert grad[2::3][:4].sum() > 0 > grad[2::3][4:].sum()  # the force −∇E pushes the squares apart
    rng = np.random.default_rng(6)
    d = rng.normal(size=x.shape) * 1e-6
    h = 1e-3
    fd = (contact.terms(x + h * d, 0)[0] - contact.terms(x - h * d, 0)[0]) / (2 * h)
    assert fd == pytest.approx(float(grad @ d.ravel()), rel=1e-4)
    assert np.linalg.eigvalsh(hess.toarray()).min() > -1e-9 * np.abs(hess.toarray()).max()  # PSD


def test_sheet_contact_weight_scale_and_no_step_passes_through():
    contact, x = _two_squares(0.5 * T)
    dx = np.zeros_like(x)
    dx[4:, 2] = -2 * T  # the upper square straight through the lower one
    alpha = contact.max_step(x, dx)
    assert 0 < alpha < 0.25
    assert np.isfinite(contact.terms(x + alpha * dx, 0)[0])
    far, _ = _two_squares(2 * T)
    assert far.terms(_two_squares(2 * T)[1], 0)[0] == 0.0  # beyond d̂: no energy


def test_a_line_search_sweeps_no_node_beyond_the_sweep_cap():
    """A Newton step far longer than the contact's exclusion radius is cut to MAX_SWEEP radii before
    the broad phase (its swept boxes, and so its candidates, stay that short), and contact inside
    the cut path is still found: the upper square sent 1 m sideways goes MAX_SWEEP radii, sent 1 m
    down through the lower one it stops before touching it."""
    from pipeline.sim.shell.contact import MAX_SWEEP

    contact, x = _two_squares(3.0 * T)
    assert contact.radius == pytest.approx(2.5 * np.hypot(0.01, 0.01))
    dx = np.zeros_like(x)
    dx[4:, 0] = 1.0
    alpha = contact.max_step(x, dx)
    assert alpha == pytest.approx(MAX_SWEEP * contact.radius / 1.0, rel=1e-12)
    lo, hi = contact.swept[:2]
    assert (hi - lo).max() == pytest.approx(MAX_SWEEP * contact.radius, rel=1e-12)
    dx = np.zeros_like(x)
    dx[4:, 2] = -1.0
    x_over = x.copy()
    x_over[4:, :2] = x[:4, :2]  # right above the lower square, 3 d̂ up
    alpha = contact.max_step(x_over, dx)
    assert 0.0 < alpha < 3.0 * T
    assert np.isfinite(contact.terms(x_over + alpha * dx, 0)[0])
    small = np.full_like(x, 1e-4)
    assert contact.max_step(x, small) == 1.0


def test_barrier_terms_from_the_line_search_candidates_equal_a_fresh_broad_phase():
    """`max_step` keeps its swept candidates for the points the line search tries: at every point
    between x and x + dx the barrier's value, gradient and Hessian are those of a contact that runs
    its own broad phase (to the last bit), and a point outside the swept boxes gets a fresh one."""
    contact, x = _two_squares(3.0 * T)  # beyond d̂: no pair active at the start
    fresh, _ = _two_squares(3.0 * T)
    rng = np.random.default_rng(11)
    dx = np.zeros_like(x)
    dx[4:] = [0.004, -0.002, -2.8 * T] + rng.normal(size=(4, 3)) * 0.1 * T  # down into d̂ and sideways
    alpha = contact.max_step(x, dx)
    assert contact.swept is not None and alpha > 0.5
    active = 0
    for a in (0.0, 0.25, 0.5, 0.95 * alpha, alpha, 1.4):  # the last one lies outside the swept boxes
        y = x + a * dx
        v0, g0, h0 = contact.terms(y, 2)
        v1, g1, h1 = fresh.terms(y, 2)
        assert v0 == v1 and np.array_equal(g0, g1)
        assert (h0 - h1).count_nonzero() == 0
        active += v0 > 0
    assert active >= 2  # the path does pass through the barrier's range


def _folded(gap: float, cells: int = 12):
    """A 6 × 2 cm grid sheet folded in half along x = 3 cm, its upper half `gap` above the lower
    (n, 3), with its SheetContact."""
    from pipeline.sim.shell.contact import SheetContact

    u, v = np.meshgrid(np.linspace(0.0, 0.06, 3 * cells + 1), np.linspace(0.0, 0.02, cells + 1))
    rest = np.column_stack([u.ravel(), v.ravel()])
    k = 3 * cells + 1
    quads = np.array([[j * k + i, j * k + i + 1, (j + 1) * k + i + 1, (j + 1) * k + i]
                      for j in range(cells) for i in range(3 * cells)])
    tris = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    contact = SheetContact.build(rest, tris, T, np.full(len(rest), 1e-6), np.array([0.0, 0.0, -G]))
    upper = rest[:, 0] > 0.03
    x = np.column_stack([np.where(upper, 0.06 - rest[:, 0], rest[:, 0]), rest[:, 1], np.where(upper, gap, 0.0)])
    return contact, x


def test_the_compiled_broad_phase_never_misses_a_candidate_of_ipctk():
    """`SheetContact._quiet` (kernels.any_candidate) answers for ipctk's broad phase only where it
    finds no candidate pair at all: on a folded sheet whose halves lie from a tenth to 30 × d̂ apart
    and on the sheet unfolded and bent, perturbed and swept along random steps, wherever ipctk's
    broad phase (with its filter) keeps a candidate the compiled one says so; both answers occur
    (the unfolded sheet's quiet); and a contact with the compiled broad phase gives the same
    collision-free steps and barrier terms, to the bit, as one without."""
    from pipeline.sim.shell.contact import SheetContact

    rng = np.random.default_rng(21)
    answers, found = set(), 0
    for gap in (0.1, 0.5, 0.9, 1.0, 1.1, 1.5, 2.0, 3.0, 10.0, 30.0, None):
        contact, x = _folded(T if gap is None else gap * T)
        if gap is None:  # unfolded, bent: no pair near another
            x = np.column_stack([contact.primitives[2], 2.0 * contact.primitives[2][:, 0] ** 2])
        plain = SheetContact(mesh=contact.mesh, potential=contact.potential, dhat=contact.dhat, radius=contact.radius)
        for trial in range(4):
            y = x + rng.normal(size=x.shape) * 0.2 * T * trial
            dx = rng.normal(size=x.shape) * T * trial
            cand = ipctk.Candidates()
            cand.build(contact.mesh, np.asfortranarray(y), T)
            quiet = contact._quiet(y, y, T)
            assert not (len(cand) and quiet), (gap, trial)
            answers.add(quiet)
            found += len(cand) > 0
            lo, hi = np.minimum(y, y + dx), np.maximum(y, y + dx)
            cand = ipctk.Candidates()
            cand.build(contact.mesh, np.asfortranarray(y), np.asfortranarray(y + dx), 0.5 * T, ipctk.LBVH())
            quiet = contact._quiet(lo, hi, 0.5 * T)
            assert not (len(cand) and quiet), (gap, trial)
            answers.add(quiet)
            assert contact.max_step(y, dx) == plain.max_step(y, dx)
            for z in (y, y + 0.5 * dx, y + 2.0 * dx):  # inside and outside the swept boxes
                v0, g0, h0 = contact.terms(z, 2)
                v1, g1, h1 = plain.terms(z, 2)
                assert v0 == v1 or (np.isinf(v0) and np.isinf(v1))
                if np.isfinite(v0):
                    assert np.array_equal(g0, g1) and (h0 - h1).count_nonzero() == 0
    assert answers == {True, False} and found > 10


def test_the_sparse_filter_answers_as_the_python_one():
    """ipctk's own broad phase runs with the C++ sparse filter (`SheetContact._broad_phase_mesh`),
    installed on a contact mesh the first time the compiled broad phase cannot answer: it gives the
    Python filter's answer for every excluded pair, both orders, a vertex with itself and random
    pairs, and ipctk keeps the same candidates in the same order with either (a folded sheet's
    static and swept broad phases)."""
    from pipeline.sim.shell.contact import SheetContact

    contact, x = _folded(0.5 * T)
    n = len(x)
    python = contact.mesh.can_collide
    near = contact.excluded.copy()
    rng = np.random.default_rng(5)
    pairs = np.concatenate([near, near[:, ::-1], np.repeat(np.arange(n)[:, None], 2, axis=1),
                            rng.integers(0, n, size=(4000, 2))])
    before = [python(int(i), int(j)) for i, j in pairs]
    y, dx = x + rng.normal(size=x.shape) * 0.1 * T, rng.normal(size=x.shape) * T
    builds = []
    for mesh in (contact.mesh, None):
        mesh = mesh or contact._broad_phase_mesh()
        static, swept = ipctk.Candidates(), ipctk.Candidates()
        static.build(mesh, np.asfortranarray(y), T)
        swept.build(mesh, np.asfortranarray(y), np.asfortranarray(y + dx), 0.5 * T, ipctk.LBVH())
        builds.append([[c.vertex_ids(mesh.edges, mesh.faces) for c in kind]
                       for cand in (static, swept) for kind in (cand.ee_candidates, cand.fv_candidates)])
    sparse = contact.mesh.can_collide
    assert contact.excluded is None and sparse is not python
    assert [sparse(int(i), int(j)) for i, j in pairs] == before
    assert not any(before[:2 * len(near) + n]) and any(before)
    assert builds[0] == builds[1] and all(len(b) for b in builds[0])


def test_a_cut_sheet_at_rest_has_no_contact_between_its_coincident_copies():
    from pipeline.sim.shell.mechanics import initial_state

    state = initial_state(parse_scene(_flap_doc(True, steps=1), "flap"))
    assert state.sheet_contact is not None
    value, grad, _ = state.sheet_contact.terms(np.array(state.x), 1)
    assert value == 0.0 and not np.any(grad)


def _flap_doc(contact: bool, steps: int = 8) -> dict:
    """A strip cut across at x = 5 cm: piece A (x < 5 cm) clamped flat, piece B (soft) gripped at its
    far end, lifted 6 cm (higher than B is long, so B hangs clear of A), carried over A and lowered to
    2 mm above it: B's hanging part comes down on A."""
    cut = {"points": [[0.05, 0.0], [0.05, 0.04]]}
    return {"sheet": {"width": 0.1, "height": 0.04, "resolution": 20, "cuts": [cut]},
            "material": {"youngs_modulus": 4e7, "poisson_ratio": 0.3, "thickness": T, "density": RHO},
            "loads": {"fixed": [{"box": [[0.0, 0.0], [0.045, 0.04]]}],
                      "grip": [{"box": [[0.095, 0.0], [0.1, 0.04]],
                                "path": [[0, 0, 0, 0], [2, 0, 0, 0.06], [4, -0.07, 0, 0.06], [6, -0.07, 0, 0.002]]}]},
            "simulation": {"mechanics": "shell", "steps": steps, "substeps": 2, "damping_mass": 10.0,
                           "contact": contact}}


def _b_below_a(step) -> int:
    """B's nodes below A's plane inside A's clamped rectangle."""
    from pipeline.sim.mesh import components

    x, rest = step.state.x, step.state.mesh.rest
    _, label = components(step.state.mesh.n_nodes, step.state.mesh.tris)
    b = label == label[np.argmax(rest[:, 0])]
    over = (x[:, 0] > 0) & (x[:, 0] < 0.045) & (x[:, 1] > 0) & (x[:, 1] < 0.04)
    return int(np.count_nonzero(b & over & (x[:, 2] < 0)))


def test_a_torn_piece_swung_over_another_does_not_pass_through_it():
    """Without contact 66 of B's nodes end up through A (step 8); with it none at any step (B comes
    down on A and folds over it: the only difference between the two runs is the barrier), and
    the same bytes on a rerun (3 steps)."""
    assert _b_below_a(list(simulate(parse_scene(_flap_doc(False), "flap")))[-1]) > 10
    steps = list(simulate(parse_scene(_flap_doc(True), "flap")))
    assert all(_b_below_a(s) == 0 for s in steps)
    again = [list(simulate(parse_scene(_flap_doc(True, steps=3), "flap")))[-1].state.x.tobytes() for _ in range(2)]
    assert again[0] == again[1] == steps[3].state.x.tobytes()


def test_contact_without_ipctk_is_one_error_naming_the_key(monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "ipctk" else real(name, *a))
    with pytest.raises(SceneError, match=r"\[simulation\]\.contact: contact needs the optional package ipctk"):
        list(simulate(parse_scene(_flap_doc(True, steps=1), "flap")))
