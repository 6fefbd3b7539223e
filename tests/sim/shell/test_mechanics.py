"""The shell mechanics through the scene API (`[simulation] mechanics = "shell"`, pipeline.sim.shell.
mechanics via pipeline.sim.stage.simulate), each test against an answer computed apart from the code:

- a strip turned rigidly by grips keeps zero energy and stress (its rotated copy is the answer);
- the Euler buckling load of a clamped–free strip, π² D b / (4 ℓ²), from a compressing grip's reaction;
- the first cantilever frequency (1.875² / 2π) √(D / (ρ t L⁴)) from zero crossings of the tip;
- with damping the mechanical energy never increases;
- a cantilever under (scaled-down) gravity deflects q L⁴ / (8 D) through the full Newton path;
- the reactions balance the applied forces and gravity (shell and paper mechanics);
- same scene, same bytes; every step's invariants; normals in the step PLY;
- a piece torn loose falls ½ g t² (implicit Euler) or is held (static);
- the new scene keys' error messages.

Material: E 4 GPa, ν 0, t 0.1 mm, ρ 800 kg/m³ (D = E t³ / 12 = 3.33e-4 N·m). A box clamp holds the
positions of the nodes in it, not the bending rotation at its edge (the fixed faces can still bend
through their edge directors), so a box clamp acts ≈ 0.6 element sizes inside its edge: against the
free length L_f from the box edge the clamped tests' error is O(h) (measured ≈ 1.3 h / L_f on the
frequency, ≈ 2.4 h / L_f on the tip deflection and on the two-clamp buckling load), which is why
they compare two resolutions.
"""
from __future__ import annotations

import numpy as np
import pytest

from pipeline import parse_scene
from pipeline.io.ply import read_ply
from pipeline.scene import SceneError
from pipeline.sim.mesh import components, mesh_problems
from pipeline.sim.stage import simulate, step_files
from tests.conftest import scene_with

E, NU, T, RHO = 4.0e9, 0.0, 1.0e-4, 800.0  # Pa, -, m, kg/m³
D = E * T**3 / 12.0  # N·m, plate rigidity for ν = 0
TOUGH = 1e9  # N: no node ever breaks in these tests (only pre-cut slits tear the sheet)


def shell_scene(width: float, height: float, resolution: int, loads: dict, name: str = "shell_test",
                sheet: dict | None = None, **simulation):
    """A grid shell scene of a `width` × `height` m sheet with the test material and `loads`."""
    return parse_scene({
        "sheet": {"width": width, "height": height, "resolution": resolution, **(sheet or {})},
        "material": {"youngs_modulus": E, "poisson_ratio": NU, "thickness": T, "density": RHO,
                     "toughness": TOUGH},
        "loads": loads,
        "simulation": {"mechanics": "shell", "steps": 1, **simulation},
    }, name)


def all_steps(scene) -> list:
    return list(simulate(scene))


def reaction(step, kind: str, index: int = 0) -> np.ndarray:
    """(3,) N the reaction of the step record's `kind` load `index`."""
    (r,) = [x["reaction"] for x in step.report.loads if x["kind"] == kind and x["index"] == index]
    return np.array(r)


def at_x(rest: np.ndarray, x: float) -> np.ndarray:
    """(n,) bool the nodes of the rest column at x."""
    return np.abs(rest[:, 0] - x) < 1e-9


def relative_error(value: float, exact: float) -> float:
    return abs(value / exact - 1.0)


# --- 1. rigid rotation ----------------------------------------------------------------------------

def rotation(axis: str, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    if axis == "x":
        return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


# A grip moves all its nodes by one offset, so a grip can carry a rigid rotation only if its nodes lie
# on a line parallel to the rotation axis: the long edges (y = 0, y = b) for an axis along x, the
# short edges (x = 0, x = L) for an axis along y. The axis passes through an off-centre point and the
# strip also translates, so no node is on the axis.
@pytest.mark.parametrize("axis", ["x", "y"])
def test_rigid_rotation_by_grips_keeps_zero_stress(axis):
    L, b, steps = 0.1, 0.02, 6
    turn = np.pi / 2  # 90° in 6 static steps (continuation)
    centre = np.array([L / 3, -b / 3, 0.004])
    shift = np.array([0.002, -0.001, 0.003])  # m, reached linearly with the rotation
    lines = ([((0.0, 0.0), (L, 0.0)), ((0.0, b), (L, b))] if axis == "x"
             else [((0.0, 0.0), (0.0, b)), ((L, 0.0), (L, b))])
    grips = []
    for p0, p1 in lines:
        p = np.array([*p0, 0.0])
        path = [[k, *((rotation(axis, turn * k / steps) - np.eye(3)) @ (p - centre) + shift * k / steps)]
                for k in range(1, steps + 1)]
        grips.append({"box": [list(p0), list(p1)], "path": path})
    scene = shell_scene(L, b, 20, {"grip": grips}, integrator="static", gravity=[0.0, 0.0, 0.0], steps=steps,
                        substeps=1, newton_tolerance=1e-10)
    # Zero: a strain of 1e-9 (the 15° step's linearized strain is 0.03, its Green strain 0 exactly).
    eps = 1e-9
    zero_energy = E * T * L * b * eps**2  # J: 8e-16
    zero_stress = E * eps  # Pa: 4
    for s in all_steps(scene)[1:]:
        R = rotation(axis, turn * s.index / steps)
        rest3 = np.column_stack([s.rest, np.zeros(len(s.rest))])
        expected = (rest3 - centre) @ R.T + centre + shift * s.index / steps
        assert np.abs(s.positions - expected).max() < 1e-9 * L, s.index  # the rotated copy, to 1e-9 L
        assert s.report.energy["membrane"] < zero_energy and s.report.energy["bending"] < zero_energy, s.report.energy
        assert np.abs(s.state.energy.membrane_stress(s.positions)).max() < zero_stress


# --- 2. Euler buckling ----------------------------------------------------------------------------

BUCKLING_SHORTENING = (0.5, 2.0, 4.0, 6.0)  # grip travel per step, in units of the critical shortening


def buckling_reactions(support: str, resolution: int, L: float = 0.1, b: float = 0.005):
    """(P / P_cr per step, max |z| per step) of a strip compressed along x by a grip, and P_cr (N).

    A grip prescribes all three components of its nodes, so its end cannot be free (it is held in z):
    the clamped–free strip is reached by symmetry instead. "clamped": both ends clamped by boxes two
    element rows long (a fixed box, a grip box); the clamped–clamped strip of free length L_f
    buckles at 4π² D b / L_f² = π² D b / (4 ℓ²) with ℓ = L_f / 4, its quarter from a clamp to the
    inflection point being a clamped–free strip (zero moment and shear there). "pinned": one node
    column fixed, one gripped (edge rotations free); P_cr = π² D b / L² = π² D b / (4 ℓ²) with ℓ =
    L / 2, each half a clamped–free strip (zero slope at mid-span). Imperfection: a z force of 1e-6 P_cr
    on the mid-span column (the symmetric first mode of both)."""
    h = L / resolution
    if support == "clamped":
        c = 2 * h
        free_length = L - 2 * c
        fixed, grip_box = {"box": [[0.0, 0.0], [c, b]]}, [[L - c, 0.0], [L, b]]
    else:
        free_length = L
        fixed, grip_box = {"box": [[0.0, 0.0], [0.0, b]]}, [[L, 0.0], [L, b]]
    ell = free_length / 4 if support == "clamped" else free_length / 2
    p_cr = np.pi**2 * D * b / (4 * ell**2)
    d_cr = p_cr * free_length / (E * T * b)  # m: the straight strip's shortening at P_cr
    path = [[0, 0.0, 0.0, 0.0]] + [[k, -f * d_cr, 0.0, 0.0] for k, f in enumerate(BUCKLING_SHORTENING, start=1)]
    loads = {"fixed": [fixed], "grip": [{"box": grip_box, "path": path}],
             "force": [{"box": [[L / 2 - h / 2, 0.0], [L / 2 + h / 2, b]], "force": [0.0, 0.0, 1e-6 * p_cr]}]}
    # The shortening at buckling is ~1e-7 m: Newton must resolve far below it.
    scene = shell_scene(L, b, resolution, loads, integrator="static", gravity=[0.0, 0.0, 0.0],
                        steps=len(BUCKLING_SHORTENING), substeps=1, newton_tolerance=1e-13, newton_iterations=200)
    steps = all_steps(scene)[1:]
    ratio = np.array([-reaction(s, "grip")[0] / p_cr for s in steps])  # the grip pushes in −x on the sheet
    lateral = np.array([np.abs(s.positions[:, 2]).max() for s in steps])
    return ratio, lateral, p_cr


# Measured (P at 6 × the critical shortening / P_cr): clamped 0.9944 (40 cells), 0.9987 (80) (the box
# clamps hold rotations; holding positions only they gave 0.933, 0.969); pinned 0.9947 (20), 0.9987
# (40) — O(h²), the bending discretization alone.
@pytest.mark.parametrize("support, resolutions", [("clamped", (40, 80)), ("pinned", (20, 40))])
def test_buckling_load_from_the_grip_reaction_is_the_clamped_free_euler_load(support, resolutions):
    errors = []
    for res in resolutions:
        ratio, lateral, _ = buckling_reactions(support, res)
        # Before buckling the reaction is the membrane's E t b δ / L_f (ν = 0), to 1e-4.
        assert relative_error(ratio[0], BUCKLING_SHORTENING[0]) < 1e-4, ratio
        # The plateau: 50 % more shortening changes the force by under 0.1 % while the strip bows out.
        assert abs(ratio[3] / ratio[2] - 1.0) < 1e-3, ratio
        assert lateral[3] > 1e3 * lateral[0], lateral
        errors.append(abs(ratio[3] - 1.0))
    assert errors[-1] < 0.05, errors  # within 5 % at the finer resolution
    assert errors[1] < errors[0], errors  # and the error falls with refinement


# --- 3. cantilever frequency ----------------------------------------------------------------------

def cantilever_frequency(resolution: int, L: float = 0.1, b: float = 0.005, per_period: int = 100):
    """(measured, analytic) first frequency (Hz) of a strip clamped by a box two element rows long.
    A tip force (static tip deflection 1e-5 m, linear regime) is held for a quarter period, then
    released; the period is twice the mean spacing of the tip z's zero crossings (linear
    interpolation between substeps), one substep per step."""
    h = L / resolution
    c = 2 * h
    free_length = L - c
    f_exact = 1.875**2 / (2 * np.pi) * np.sqrt(D / (RHO * T * free_length**4))
    dt = 1.0 / (f_exact * per_period)
    hold = per_period // 4
    force = 3 * D * b * 1e-5 / free_length**3  # N: tip deflection F L³ / (3 D b) = 1e-5 m
    loads = {"fixed": [{"box": [[0.0, 0.0], [c, b]]}],
             "force": [{"box": [[L, 0.0], [L, b]], "force": [0.0, 0.0, force], "keys": [[1, 1.0], [hold, 1.0],
                                                                                     [hold + 1, 0.0]]}]}
    scene = shell_scene(L, b, resolution, loads, gravity=[0.0, 0.0, 0.0], steps=hold + int(1.6 * per_period),
                        substeps=1, time_step=dt, newton_tolerance=1e-12)
    steps = all_steps(scene)
    tip = at_x(steps[0].rest, L)
    z = np.array([s.positions[tip, 2].mean() for s in steps])[hold + 1:]
    t = dt * np.arange(hold + 1, hold + 1 + len(z))
    i = np.flatnonzero(np.sign(z[:-1]) * np.sign(z[1:]) < 0)
    crossings = t[i] - z[i] * (t[i + 1] - t[i]) / (z[i + 1] - z[i])
    assert len(crossings) >= 3, crossings
    period = 2.0 * (crossings[-1] - crossings[0]) / (len(crossings) - 1)
    return 1.0 / period, f_exact


# Implicit Euler at 100 substeps per period (ωh = 0.063) lengthens the period by ≈ (ωh)²/3 = 0.13 %
# (its phase per step is atan ωh) and damps the amplitude by ≈ 18 % per period. Measured f / f_exact
# = 0.9954 (20 cells), 0.9981 (40) (box clamp holding rotations; positions only: 0.936, 0.968).
@pytest.mark.slow
def test_cantilever_first_frequency_matches_euler_bernoulli():
    errors = []
    for res in (20, 40):
        f, f_exact = cantilever_frequency(res)
        errors.append(relative_error(f, f_exact))
    assert errors[-1] < 0.05, errors
    assert errors[1] < errors[0], errors


# --- 4. energy with damping -----------------------------------------------------------------------

@pytest.mark.parametrize("damping_mass, damping_stiffness", [(2.0, 0.0), (0.0, 1e-4)])
def test_with_damping_the_mechanical_energy_never_increases(damping_mass, damping_stiffness):
    """A square sheet hanging from two corners falls and swings (jittered mesh, default gravity and
    frame, 4 substeps). Total = membrane + bending + kinetic + gravity (−Σ m g·(x − x_rest)), 0 at
    step 0. Tolerance: 1e-9 of the largest term (round-off and Newton's 1e-7 m stopping rule are far
    below it; the drops are ~1e-6 of it per step and more)."""
    scene = shell_scene(0.1, 0.1, 8, {"fixed": [{"at": [0.0, 0.1]}, {"at": [0.1, 0.1]}]},
                        sheet={"mesh": "jittered"}, steps=8, substeps=4, damping_mass=damping_mass,
                        damping_stiffness=damping_stiffness)
    energies = [s.report.energy for s in all_steps(scene)[1:]]
    total = np.array([0.0] + [sum(e[k] for k in ("membrane", "bending", "kinetic", "gravity")) for e in energies])
    scale = max(max(abs(e["gravity"]), e["kinetic"]) for e in energies)
    assert scale > 1e-5  # it did fall (J)
    assert np.diff(total).max() <= 1e-9 * scale, np.diff(total)


def swinging_sheet():
    """A 10 cm sheet held at its two top corners, falling and swinging (8 steps of 4 substeps): the
    scene of the mixed-iteration and chord-step comparisons."""
    return shell_scene(0.1, 0.1, 8, {"fixed": [{"at": [0.0, 0.1]}, {"at": [0.1, 0.1]}]}, steps=8, substeps=4,
                       damping_mass=0.5)


def largest_gap(run: list, other: list) -> float:
    """The largest distance (m) between the two runs' positions of one node at one step."""
    return max(float(np.abs(a.positions - b.positions).max()) for a, b in zip(run, other))


def tight(scene):
    """The scene solved to 1e-10 m (300 iterations allowed): the reference motion."""
    return scene.replace({"simulation": {"newton_tolerance": 1e-10, "newton_iterations": 300}}, name="tight")


def a4_drape(frames: int):
    """scenes/drape.toml (the A4 sheet falling from two corners) at resolution 24 (816 triangles)."""
    from pathlib import Path

    from pipeline.scene import load_scene

    path = Path(__file__).resolve().parents[3] / "scenes" / "drape.toml"
    return load_scene(path).replace({"sheet": {"resolution": 24}, "simulation": {"steps": frames}}, name="a4_drape")


def test_the_chord_endgame_gives_the_same_motion_with_fewer_factorizations(monkeypatch):
    """Once Newton's full steps are below CHORD_BELOW × newton_tolerance it reuses its last factor
    (L-BFGS chord steps, `newton._chord_step`). On the A4 drape's first 3 frames, with and without
    chord steps (CHORD_BELOW = 0), the motion must stay within 10 newton_tolerance of the tight
    solve, and the chord steps must save a tenth of the factorizations (measured 58 against 75)."""
    from pipeline.sim.shell import newton

    scene = a4_drape(3)
    reference = all_steps(tight(scene))
    chord = all_steps(scene)
    monkeypatch.setattr(newton, "CHORD_BELOW", 0.0)
    fresh = all_steps(scene)
    for run in (chord, fresh):
        gap = largest_gap(run, reference)
        assert gap < 10 * scene.simulation.newton_tolerance, gap
        assert all(x["converged"] for s in run[1:] for x in s.report.newton)
    counts = [sum(s.seconds["factorizations"] for s in run[1:]) for run in (chord, fresh)]
    assert counts[0] < 0.9 * counts[1], counts


def test_mixed_iterations_follow_the_motion_closer_in_fewer_factorizations(monkeypatch):
    """Newton's mixed iterations (`newton.minimize`'s stress_positions: the membrane stress an
    unknown of its own, from the substep's converged start) against plain Newton (stress_positions
    dropped) on the falling, swinging sheet: the mixed solve stays within 10 newton_tolerance of the
    tight solve at every step (measured 9.0e-7 m), plain Newton's did not (it stopped early where
    its steps crawled below the tolerance: 7.5e-5 m off by step 7), and the mixed one takes at most
    60 % of plain Newton's factorizations (measured 72 against 225)."""
    from pipeline.sim.shell import mechanics as shell

    scene = swinging_sheet()
    reference = all_steps(tight(scene))
    mixed = all_steps(scene)
    minimize = shell.minimize
    monkeypatch.setattr(shell, "minimize", lambda *a, stress_positions=None, **k: minimize(*a, **k))
    plain = all_steps(scene)
    assert largest_gap(mixed, reference) < 10 * scene.simulation.newton_tolerance, largest_gap(mixed, reference)
    assert largest_gap(plain, reference) > 10 * scene.simulation.newton_tolerance  # the case shows the difference
    assert all(x["converged"] for run in (mixed, plain) for s in run[1:] for x in s.report.newton)
    counts = [sum(s.seconds["factorizations"] for s in run[1:]) for run in (mixed, plain)]
    assert counts[0] < 0.6 * counts[1], counts


def small_flat_sheet():
    """(energy, x, q0) of a 20 × 15 mm jittered sheet, 1 mm thick, flat at rest: the Newton solves'
    own tests."""
    from pipeline.sim.fem import plane_stress_matrix
    from pipeline.sim.shell.energy import ShellEnergy
    from tests.sim.shell.cases import mesh_of

    mesh = mesh_of("jittered", 0.02, 0.015, 3, seed=4)
    energy = ShellEnergy(mesh.rest, mesh.tris, plane_stress_matrix(E, 0.3), 1e-3)
    x = np.column_stack([mesh.rest, np.zeros(energy.n_vertices)])
    return energy, x, energy.initial_dofs(x)


def test_mixed_iterations_end_where_plain_newton_does():
    """minimize's stress_positions: equal to the start's own positions, the solve is plain Newton's
    bit for bit. Elsewhere (the substep's converged start, here the sheet at rest, against a start
    with 20 µm of noise under random loads) the iterations are mixed until their steps are small: a
    mixed step never ends Newton (one iteration allowed: not converged), the converged solves agree
    within 10 tolerances, and the mixed one takes fewer factorizations (measured 7 against 49)."""
    from pipeline.sim.shell.newton import Factorizer, Inertia, minimize

    energy, x, q0 = small_flat_sheet()
    rng = np.random.default_rng(22)
    n = energy.n_vertices
    inertia = Inertia(mass=np.full(n, 1e-4), x_hat=x + [0.0, 0.0, -2e-4], x_start=x, q_start=q0, h=0.01)
    f = rng.normal(scale=1e-3, size=3 * n)
    free = np.ones(len(q0), dtype=bool)
    free[:2] = False
    start = q0 + np.where(free, rng.normal(scale=2e-5, size=len(q0)), 0.0)
    tol = 1e-9

    def solve(iterations, positions):
        return minimize(energy, start, free, f, inertia, tol, iterations, 0.005, Factorizer(),
                        stress_positions=positions)

    plain, same = solve(100, None), solve(100, start[:3 * n].reshape(n, 3))
    assert np.array_equal(plain.q, same.q) and (plain.iterations, plain.factorizations) == (same.iterations,
                                                                                          same.factorizations)
    mixed = solve(100, x)
    assert plain.converged and mixed.converged
    assert np.abs(mixed.q - plain.q)[:3 * n].max() < 10 * tol
    assert mixed.factorizations < plain.factorizations / 2, (mixed.factorizations, plain.factorizations)
    assert not solve(1, x).converged


def test_a_chord_step_meets_the_secant_condition_of_its_last_pair():
    """The L-BFGS matrix B of a chord step maps the last step's gradient change back to the step
    (B⁻¹ y = s, the secant condition), and with no pairs the step is the kept factor's Newton step."""
    from pipeline.sim.shell.newton import _chord_step

    rng = np.random.default_rng(3)
    n = 12
    R = rng.standard_normal((n, n))
    A0 = R @ R.T + n * np.eye(n)
    A1 = A0 + 0.3 * np.diag(rng.uniform(0.5, 2.0, n))  # the Hessian the steps see

    def solve(b):
        return np.linalg.solve(A0, b)

    g = rng.standard_normal(n)
    assert np.allclose(_chord_step(solve, [], g), -solve(g), rtol=1e-14, atol=0.0)
    pairs = []
    for _ in range(4):
        s = rng.standard_normal(n)
        y = A1 @ s
        pairs.append((s, y, 1.0 / float(s @ y)))
    s, y, _ = pairs[-1]
    assert np.allclose(-_chord_step(solve, pairs, y), s, rtol=1e-10, atol=1e-12 * float(np.abs(s).max()))
    assert float(g @ _chord_step(solve, pairs, g)) < 0.0  # a descent direction


def test_the_free_block_gather_equals_scipy_indexing_bit_for_bit():
    """Newton's free block (`FreeBlock`: one gather by a map found once per pattern) is H[idx][:, idx]
    as CSC to the last bit (or its lower triangle, as CHOLMOD gets it), explicit zeros kept, for the
    same pattern with new values and after the pattern changes (contact adds entries)."""
    import scipy.sparse as sp

    from pipeline.sim.shell.newton import FreeBlock

    rng = np.random.default_rng(8)
    n = 40
    A = sp.random(n, n, density=0.2, random_state=rng, format="csr")
    A = (A + A.T + sp.identity(n)).tocsr()
    A.data[::7] = 0.0  # explicit zeros stay in the pattern
    idx = np.flatnonzero(rng.random(n) < 0.7)
    B = sp.random(n, n, density=0.05, random_state=rng, format="csr")
    C = A.copy()
    C.data = rng.standard_normal(C.nnz)
    for lower in (False, True):  # the whole block; its lower triangle (what CHOLMOD reads)
        block = FreeBlock(idx, lower=lower)
        for H in (A, C, (A + B + B.T).tocsr()):  # same pattern, new values; a new pattern
            expected = H[idx][:, idx].tocsc()
            if lower:
                expected = sp.tril(expected, format="csc")
                assert expected.nnz < H[idx][:, idx].nnz
            got = block(H)
            assert got.format == "csc" and got.shape == expected.shape
            assert np.array_equal(got.indptr, expected.indptr) and np.array_equal(got.indices, expected.indices)
            assert np.array_equal(got.data.view(np.int64), expected.data.view(np.int64))


def test_newtons_fallback_hessian_equals_the_projected_objective_bit_for_bit():
    """objective(..., project=False, fallback=True)'s fifth item (the projected Hessian Newton falls
    back to where the exact one is indefinite, from the same evaluation) equals objective(...)'s
    Hessian to the last bit, with inertia, both dampings and a ground barrier in range."""
    from pipeline.sim.fem import plane_stress_matrix
    from pipeline.sim.shell.contact import Ground
    from pipeline.sim.shell.energy import ShellEnergy
    from pipeline.sim.shell.newton import Inertia, objective
    from tests.sim.shell.cases import mesh_of

    mesh = mesh_of("jittered", 0.02, 0.015, 3, seed=4)
    energy = ShellEnergy(mesh.rest, mesh.tris, plane_stress_matrix(E, 0.3), 1e-3)
    rng = np.random.default_rng(13)
    n = energy.n_vertices
    x = np.column_stack([0.9 * mesh.rest, 5.0 * mesh.rest[:, 0] ** 2]) + rng.normal(scale=2e-4, size=(n, 3))
    q = np.concatenate([x.ravel(), rng.normal(scale=0.1, size=energy.n_edges)])
    q0 = q + rng.normal(scale=1e-4, size=len(q))
    inertia = Inertia(mass=rng.uniform(1e-4, 2e-4, n), x_hat=x + 1e-4, x_start=x - 1e-4, q_start=q0, h=0.01,
                      alpha=0.5, beta=1e-3, K_start=energy.evaluate(q0, 2, project=True).hess)
    ground = Ground(height=float(x[:, 2].min()) - 5e-5, dhat=1e-4, stiffness=np.full(n, 1.0),
                    active=np.ones(n, dtype=bool))
    f = rng.normal(size=3 * n)
    value, grad, hess, parts, projected = objective(energy, q, f, inertia, 2, (ground,), project=False,
                                                    fallback=True)
    plain = objective(energy, q, f, inertia, 2, (ground,), project=False)
    expected = objective(energy, q, f, inertia, 2, (ground,))[2]
    assert parts["contact"] > 0.0  # the barrier is in range
    got = projected()
    assert abs(got - hess).max() > 0.0
    assert np.array_equal(got.indptr, expected.indptr) and np.array_equal(got.indices, expected.indices)
    assert got.data.tobytes() == expected.data.tobytes()
    assert value == plain[0] and grad.tobytes() == plain[1].tobytes() and hess.data.tobytes() == plain[2].data.tobytes()


def test_the_indexed_diagonal_add_equals_scipys_setdiag_bit_for_bit():
    """`_plus_diagonal` with the diagonal's data positions (`diagonal_positions`, found once per
    pattern) gives the numbers scipy's copy and setdiag give, in CSR and CSC and on a free block's
    lower triangle; the positions are those a literal loop over the rows finds, and a matrix with a
    diagonal entry not stored has none."""
    import scipy.sparse as sp

    from pipeline.sim.shell.newton import FreeBlock, _plus_diagonal
    from pipeline.sim.solver import diagonal_positions

    rng = np.random.default_rng(9)
    n = 30
    A = sp.random(n, n, density=0.2, random_state=rng, format="csr")
    A = (A + A.T + sp.identity(n)).tocsr()
    d = rng.standard_normal(n)
    block = FreeBlock(np.flatnonzero(rng.random(n) < 0.7), lower=True)
    for M in (A, A.tocsc(), block(A)):
        pos = diagonal_positions(M.indptr, M.indices)
        literal = [M.indptr[i] + list(M.indices[M.indptr[i]:M.indptr[i + 1]]).index(i) for i in range(M.shape[0])]
        assert pos.tolist() == literal
        dd = d[:M.shape[0]]
        got, expected = _plus_diagonal(M, dd, pos), _plus_diagonal(M, dd)
        assert np.array_equal(got.indices, expected.indices) and got.data.tobytes() == expected.data.tobytes()
        assert got is not M and not np.shares_memory(got.data, M.data)
    got_block = block(A)
    assert block.diagonal.tolist() == diagonal_positions(got_block.indptr, got_block.indices).tolist()
    B = A.tolil()
    B[3, 3] = 0.0  # lil drops it: no longer stored
    B = B.tocsr()
    assert diagonal_positions(B.indptr, B.indices) is None


def test_a_kept_analysis_is_the_one_cholmod_computes_again():
    """newton.Analyses: the same pattern (other values) gives the kept analysis, whose ordering is
    the one a fresh nested-dissection analysis finds; another pattern gets its own; the least
    recently used goes once KEPT are kept."""
    import scipy.sparse as sp

    from pipeline.sim.shell.newton import Analyses
    from pipeline.sim.solver import cholmod_available

    if not cholmod_available():
        pytest.skip("scikit-sparse (CHOLMOD) is not installed")
    from sksparse.cholmod import analyze

    rng = np.random.default_rng(10)

    def spd(n, density):
        A = sp.random(n, n, density=density, random_state=rng, format="csc")
        A = (A + A.T + n * sp.identity(n)).tocsc()
        A.sort_indices()
        return A

    cache = Analyses()
    A = spd(60, 0.05)
    B = A.copy()
    B.data = B.data * 2.0  # the same pattern
    first = cache.get(A, "simplicial")
    assert cache.get(B, "simplicial") is first and cache.hits == 1
    assert np.array_equal(first.P(), analyze(A, ordering_method="nesdis", mode="simplicial").P())
    others = [spd(60, 0.08) for _ in range(Analyses.KEPT)]
    assert all(cache.get(C, "simplicial") is not first for C in others) and cache.hits == 1
    assert cache.get(A, "simplicial") is not first  # evicted: analysed again
    assert cache.get(others[-1], "simplicial") is not None and cache.hits == 2


# --- 5. cantilever under gravity ------------------------------------------------------------------

def gravity_tip_deflection(resolution: int, L: float = 0.1, b: float = 0.01, g: float = 0.01):
    """(tip z, q L_f⁴ / (8 D)) of a strip clamped by a box two element rows long under gravity g (m/s²,
    scaled down from 9.81 so that the deflection, 3e-5 m, is 3e-4 L: the linear regime)."""
    c = 2 * L / resolution
    scene = shell_scene(L, b, resolution, {"fixed": [{"box": [[0.0, 0.0], [c, b]]}]}, integrator="static",
                        gravity=[0.0, 0.0, -g], substeps=1, newton_tolerance=1e-12)
    last = all_steps(scene)[-1]
    tip = last.positions[at_x(last.rest, L), 2].mean()
    return tip, -RHO * T * g * (L - c)**4 / (8 * D)


# Measured w / w_exact: 1.0043 (20 cells), 1.00095 (40), 1.00022 (80): the box clamp holds the
# rotation (its border edges are clamped); before it held positions only: 1.062 (40), 1.030 (80).
def test_cantilever_under_gravity_deflects_q_l4_over_8d():
    errors = []
    for res in (20, 40, 80):
        w, exact = gravity_tip_deflection(res)
        assert abs(w) < 1e-3 * 0.1  # ≪ L: the linear answer applies
        errors.append(relative_error(w, exact))
    assert errors[-1] < 0.005, errors
    assert errors[0] > errors[1] > errors[2], errors


# --- 6. force balance -----------------------------------------------------------------------------

def test_shell_reactions_balance_forces_and_gravity():
    """Static shell: a box clamp, a grip lifting and pulling the far end, a slanted point force and
    default gravity. Σ reactions (fixed + grip) + Σ forces + total weight ρ t W H g = 0, to 1e-6 of
    the largest of them (the weight from the rest area, not the code's lumped masses)."""
    W, H = 0.1, 0.02
    loads = {"fixed": [{"box": [[0.0, 0.0], [0.01, H]]}],
             "grip": [{"box": [[W, 0.0], [W, H]], "path": [[0, 0.0, 0.0, 0.0], [2, 1e-5, 0.0, 0.004]]}],
             "force": [{"at": [0.05, 0.01], "force": [0.01, 0.02, -0.005]}]}
    scene = shell_scene(W, H, 10, loads, integrator="static", steps=2, substeps=2, newton_tolerance=1e-10)
    weight = RHO * T * W * H * np.array(scene.simulation.gravity)
    for s in all_steps(scene)[1:]:
        terms = [reaction(s, "fixed"), reaction(s, "grip"), reaction(s, "force"), weight]
        scale = max(np.abs(r).max() for r in terms)
        assert np.abs(sum(terms)).max() < 1e-6 * scale, terms
        assert np.abs(reaction(s, "grip")).max() > np.abs(weight).max()  # the grip carries load


@pytest.mark.parametrize("forces", [None, [[-20.0, 3.0], [20.0, 5.0]]], ids=["default", "unbalanced"])
def test_paper_reactions_balance_the_forces(forces):
    """The paper's mechanics (scenes/default.toml, 3 steps): Σ fixed reactions + Σ forces = 0 in x
    and y to 1e-6 of the force. "unbalanced" adds upward components so the supports must carry 8 N."""
    changes = {"simulation": {"steps": 3}}
    if forces is not None:
        changes["loads"] = {"fixed": [{"at": [0.099, 0.0]}, {"at": [0.198, 0.0]}],
                            "force": [{"at": [0.136, 0.21], "force": forces[0]}, {"at": [0.161, 0.21], "force": forces[1]}]}
    scene = scene_with("default", changes)
    for s in all_steps(scene)[1:]:
        total = np.zeros(3)
        for r in s.report.loads:
            total += np.array(r["reaction"])
        assert np.abs(total[:2]).max() < 1e-6 * 20.0, (s.index, s.report.loads)
        if forces is not None:
            support = sum(np.array(r["reaction"]) for r in s.report.loads if r["kind"] == "fixed")
            assert abs(support[1] + 8.0) < 1e-6 * 20.0, support


# --- 7. determinism and invariants ----------------------------------------------------------------

def drape_scene():
    """A jittered sheet hanging from two corners with a slit, 3 frames."""
    return shell_scene(0.1, 0.08, 8, {"fixed": [{"at": [0.0, 0.08]}, {"at": [0.1, 0.08]}]},
                       sheet={"mesh": "jittered", "cuts": [{"points": [[0.05, 0.0], [0.05, 0.03]]}]}, steps=3,
                       damping_mass=1.0, seed=5)


def test_same_shell_scene_gives_the_same_bytes_and_valid_steps(tmp_path):
    scene = drape_scene()
    first, second = all_steps(scene), all_steps(scene)
    assert len(first) == len(second) == 4
    for a, b in zip(first, second):
        assert np.array_equal(a.positions, b.positions), a.index
        files_a, files_b = step_files(scene, a), step_files(scene, b)
        assert files_a == files_b, a.index
        assert np.isfinite(a.positions).all()
        assert mesh_problems(a.state.mesh) == [], a.index
        name = next(k for k in files_a if k.endswith(".ply"))
        (tmp_path / name).write_bytes(files_a[name])
        fields, faces = read_ply(tmp_path / name)
        normal = np.column_stack([fields["nx"], fields["ny"], fields["nz"]]).astype(np.float64)
        assert np.abs(np.linalg.norm(normal, axis=1) - 1.0).max() < 1e-6  # unit (float32)
        # Oriented like the counter-clockwise faces: positive on each vertex's summed face normals.
        x = np.column_stack([fields["x"], fields["y"], fields["z"]]).astype(np.float64)
        cross = np.cross(x[faces[:, 1]] - x[faces[:, 0]], x[faces[:, 2]] - x[faces[:, 0]])
        summed = np.zeros_like(x)
        for c in range(3):
            summed[:, c] = np.bincount(faces.ravel(), weights=np.repeat(cross[:, c], 3), minlength=len(x))
        assert (np.einsum("ij,ij->i", normal, summed) > 0.0).all(), a.index
    assert np.abs(first[-1].positions[:, 2]).max() > 1e-3  # it left the plane (m)


def test_a_triangle_collapsed_in_current_space_is_not_published():
    """published_problem refuses a step whose sheet has a triangle of (near) zero 3D area, naming one:
    node 0 moved onto node 1 collapses the triangles that hold both; the unmoved sheet passes."""
    from dataclasses import replace

    from pipeline.sim.shell import mechanics

    scene = drape_scene()
    state = mechanics.initial_state(scene)
    report = mechanics.initial_report(state)
    assert mechanics.published_problem(state, report) is None
    x = np.array(state.x)
    x[0] = x[1]
    problem = mechanics.published_problem(replace(state, x=x), report)
    held = np.count_nonzero((state.mesh.tris == 0).any(axis=1) & (state.mesh.tris == 1).any(axis=1))
    assert problem is not None and problem.startswith(f"{held} triangle(s) collapsed in current space")



@pytest.mark.parametrize("material, what", [({"thickness": 1e300}, "membrane stiffness E t"),
                                            ({"thickness": 1e120}, "bending stiffness E t³/12"),
                                            ({"density": 1e300, "thickness": 1e10}, "mass per area ρ t")])
def test_a_shell_material_beyond_float64_is_refused_naming_the_keys(material, what):
    with pytest.raises(SceneError, match=rf"\[material\].youngs_modulus = .*\[material\].thickness = .*"
                                         rf"\[material\].density = .*: the {what} is beyond float64"):
        drape_scene().replace({"material": material})


def test_a_sheet_whose_energy_overflows_float64_is_a_stage_error_naming_the_keys():
    """Stiffnesses within float64 whose element energies are not (E t³/12 about 1e305, times the
    curvature terms) make the potential infinite at Newton's first iterate: a StageError naming the
    material keys, not numpy's LinAlgError from the Hessian's projection."""
    from pipeline.errors import StageError

    scene = drape_scene().replace({"material": {"youngs_modulus": 1e300, "thickness": 1e2}})
    with pytest.raises(StageError, match=r"not finite at a Newton iterate .*youngs_modulus, thickness or density"):
        with np.errstate(over="ignore", invalid="ignore"):
            list(simulate(scene))


class _Touching:
    """A contact term whose barrier is infinite wherever it is asked (the sheet already in contact)."""

    def terms(self, x, order):
        return float("inf"), None, None


def test_newton_started_in_contact_is_a_stage_error_not_a_crash():
    """Where a Newton iterate is in contact (only prescribed dofs, which no barrier holds back, can
    put it there), Newton says so instead of failing on the missing derivatives."""
    from types import SimpleNamespace

    from pipeline.errors import StageError
    from pipeline.sim.shell import newton

    n = 3
    with pytest.raises(StageError, match="is in contact .*the grips or clamps moved the sheet's pieces into each"):
        newton.minimize(SimpleNamespace(n_vertices=n), np.zeros(3 * n), np.ones(3 * n, dtype=bool), np.zeros(3 * n),
                        None, 1e-6, 5, 0.01, newton.Factorizer(), contacts=(_Touching(),))

# --- 8. torn pieces -------------------------------------------------------------------------------

def torn_strip(integrator: str, substeps: int = 8):
    """A 0.1 × 0.02 m strip clamped at x ≤ 5 mm, cut fully across at x = 0.05 m before step 0: the
    far half has no anchor. 3 frames of `substeps` substeps, default gravity."""
    return shell_scene(0.1, 0.02, 20, {"fixed": [{"box": [[0.0, 0.0], [0.005, 0.02]]}]},
                       sheet={"cuts": [{"points": [[0.05, 0.0], [0.05, 0.02]]}]}, integrator=integrator,
                       steps=3, substeps=substeps)


def loose_nodes(step0) -> np.ndarray:
    mesh = step0.state.mesh
    count, label = components(mesh.n_nodes, mesh.tris)
    assert count == 2
    return label != label[np.flatnonzero(step0.state.fixed)[0]]


def test_a_torn_loose_piece_falls_freely():
    """Free fall under implicit Euler: after N substeps of h, z = −½ g h² N (N + 1), i.e. ½ g t²
    (1 + 1/N) — the continuum ½ g t² within 1/N (12.5 % after one frame of 8 substeps, 4.2 % after 3)."""
    scene = torn_strip("implicit_euler")
    steps = all_steps(scene)
    loose = loose_nodes(steps[0])
    g = -scene.simulation.gravity[2]
    h = scene.simulation.time_step / scene.simulation.substeps
    for s in steps[1:]:
        assert s.report.held_pieces == 0
        n = s.index * scene.simulation.substeps
        z = s.positions[loose, 2]
        discrete = -0.5 * g * h**2 * n * (n + 1)
        assert np.abs(z - discrete).max() < 1e-6 * abs(discrete), s.index  # every node: a rigid fall
        continuum = -0.5 * g * (n * h)**2
        assert relative_error(z.mean(), continuum) < 1.0 / n + 1e-6, s.index
        # It falls flat and unstrained: x, y stay at rest.
        assert np.abs(s.positions[loose, :2] - s.rest[loose]).max() < 1e-9


def bdf2_fall(g: float, h: float, substeps: int) -> list:
    """z (m) of a free fall from rest after each of `substeps` substeps of h, by a literal loop over
    the BDF2 recurrence with an implicit Euler first substep: z₁ = −g h², v₁ = z₁/h; then
    z̃ = (4zₙ − zₙ₋₁)/3, ṽ = (4vₙ − vₙ₋₁)/3, zₙ₊₁ = z̃ + ĥ ṽ − ĥ² g, vₙ₊₁ = (zₙ₊₁ − z̃)/ĥ, ĥ = 2h/3."""
    z, v = [0.0, -g * h * h], [0.0, -g * h]
    hb = 2.0 * h / 3.0
    for _ in range(substeps - 1):  # a scalar recurrence: the test's own answer, not the code's
        zt, vt = (4.0 * z[-1] - z[-2]) / 3.0, (4.0 * v[-1] - v[-2]) / 3.0
        z.append(zt + hb * vt - hb * hb * g)
        v.append((z[-1] - zt) / hb)
    return z


def test_a_torn_loose_piece_falls_by_the_bdf2_recurrence_at_second_order():
    """`integrator = "bdf2"`: the loose half falls rigidly along the BDF2 recurrence (`bdf2_fall`,
    to 1e-6 of the drop at every frame), and its error against ½ g t² falls 4x per doubling of the
    substeps (the first, implicit Euler substep's error h² g / 2 carried on: e = g h² / 2 · const),
    where implicit Euler's (½ g t h) halves: after 3 frames of 4, 8 and 16 substeps the error ratios
    must exceed 3.5, and BDF2's error at 8 substeps must be below a tenth of implicit Euler's."""
    errors = {}
    for substeps in (4, 8, 16):  # Newton to 1e-10 m: its 1 µm default is 5e-5 of the first drop at 16
        scene = torn_strip("bdf2", substeps).replace({"simulation": {"newton_tolerance": 1e-10}})
        steps = all_steps(scene)
        loose = loose_nodes(steps[0])
        g = -scene.simulation.gravity[2]
        h = scene.simulation.time_step / substeps
        expected = bdf2_fall(g, h, 3 * substeps)
        for s in steps[1:]:
            z = s.positions[loose, 2]
            discrete = expected[s.index * substeps]
            assert np.abs(z - discrete).max() < 1e-6 * abs(discrete), (substeps, s.index)
            assert np.abs(s.positions[loose, :2] - s.rest[loose]).max() < 1e-9
        t = 3 * scene.simulation.time_step
        errors[substeps] = abs(float(steps[-1].positions[loose, 2].mean()) + 0.5 * g * t * t)
        if substeps == 8:
            implicit_euler = 0.5 * g * t * h  # its discrete fall −½ g h² N (N + 1) against ½ g t²
    assert errors[4] / errors[8] > 3.5 and errors[8] / errors[16] > 3.5, errors
    assert errors[8] < 0.1 * implicit_euler, (errors, implicit_euler)


def pushed_cantilever(integrator: str, substeps: int) -> list:
    """A strip clamped over its first two element rows, its tip pushed by a force that ramps up over
    two frames and stays (tip deflection ~1 mm, no gravity), 8 frames of an eighth of its first
    period each: positions per frame."""
    L, b, res = 0.1, 0.005, 10
    c = 2 * L / res
    period = 2 * np.pi / 1.875**2 * np.sqrt(RHO * T * (L - c)**4 / D)
    loads = {"fixed": [{"box": [[0.0, 0.0], [c, b]]}],
             "force": [{"box": [[L, 0.0], [L, b]], "force": [0.0, 0.0, 3 * D * b * 1e-3 / (L - c)**3],
                        "keys": [[0, 0.0], [2, 1.0]]}]}
    scene = shell_scene(L, b, res, loads, gravity=[0.0, 0.0, 0.0], steps=8, substeps=substeps, time_step=period / 8,
                        newton_tolerance=1e-12, newton_iterations=300, integrator=integrator)
    return [s.positions for s in all_steps(scene)]


@pytest.mark.slow
def test_bdf2_follows_a_moving_cantilever_closer_than_implicit_euler():
    """Against the same cantilever at 256 substeps a frame (the reference motion), the largest
    position error of BDF2 at 8 and 16 substeps is at most a third of implicit Euler's, and falls
    faster with the substeps. Measured (512-substep reference): implicit Euler 2.2e-4, 1.3e-4 m,
    BDF2 5.4e-5, 2.3e-5 m (rates 0.82 and 1.23, both below the integrators' formal orders here)."""
    reference = pushed_cantilever("bdf2", 256)

    def error(run: list) -> float:
        return max(float(np.abs(a - b).max()) for a, b in zip(run, reference))

    ie = [error(pushed_cantilever("implicit_euler", n)) for n in (8, 16)]
    bdf2 = [error(pushed_cantilever("bdf2", n)) for n in (8, 16)]
    assert all(b < a / 3.0 for a, b in zip(ie, bdf2)), (ie, bdf2)
    assert bdf2[0] / bdf2[1] > ie[0] / ie[1], (ie, bdf2)


def test_a_torn_loose_piece_is_held_under_static():
    steps = all_steps(torn_strip("static"))
    loose = loose_nodes(steps[0])
    for s in steps[1:]:
        assert s.report.held_pieces == 1
        assert np.array_equal(s.positions[loose], steps[0].positions[loose]), s.index
        assert s.positions[~loose, 2].min() < -1e-4  # the anchored half sags under gravity (m)


# --- scene keys -----------------------------------------------------------------------------------

BASE_SHELL = parse_scene({"sheet": {"width": 0.1, "height": 0.05, "resolution": 8},
                          "simulation": {"mechanics": "shell", "steps": 1}}, "keys_shell")
BASE_PAPER = parse_scene({"sheet": {"width": 0.1, "height": 0.05, "resolution": 8},
                          "loads": {"fixed": [{"at": [0.0, 0.0]}, {"at": [0.1, 0.0]}]}, "simulation": {"steps": 1}},
                         "keys_paper")


@pytest.mark.parametrize("mechanics, changes, expected", [
    ("paper", {"simulation": {"integrator": "static"}}, "[simulation].integrator: only the shell"),
    ("paper", {"material": {"density": 700.0}}, "[material].density: only the shell"),
    ("shell", {"loads": {"fixed": [{"box": [[0.001, 0.001], [0.002, 0.002]]}]}},
     "[[loads.fixed]][1].box: the box [[0.001, 0.001], [0.002, 0.002]] holds no node"),
    ("paper", {"loads": {"force": [{"at": [0.05, 0.05], "force": [0.0, 0.0, 1.0]}]}},
     "[[loads.force]][1].force = [0.0, 0.0, 1.0]: a force out of the sheet's plane"),
    ("shell", {"loads": {"grip": [{"at": [0.1, 0.0], "path": [[2, 0.0, 0.0, 0.01], [1, 0.0, 0.0, 0.0]]}]}},
     "[[loads.grip]][1].path = [[2, 0.0, 0.0, 0.01], [1, 0.0, 0.0, 0.0]], expected"),
    ("shell", {"sheet": {"cuts": [{"points": [[0.05, 0.0]]}]}},
     "[[sheet.cuts]][1].points = [[0.05, 0.0]], expected a list of at least 2"),
    ("shell", {"material": {"model": "truss"}}, '[material].model = "truss": the shell\'s membrane is the '
     'constant-strain triangle; with [simulation] mechanics = "shell" only "cst"'),
    ("shell", {"simulation": {"solver": "pcg"}}, '[simulation].solver = "pcg": the shell\'s Newton takes CHOLMOD'),
], ids=["shell-key-in-paper", "density-in-paper", "empty-box", "z-force-in-paper", "path-t-decreasing",
        "cut-one-point", "truss-in-shell", "solver-in-shell"])
def test_scene_errors_name_the_key(mechanics, changes, expected):
    """One line naming the key; a box is checked against the mesh, before step 0 (the rest when parsed).
    A paper key the shell would ignore is refused unless it has the value the shell uses itself."""
    base = BASE_SHELL if mechanics == "shell" else BASE_PAPER
    with pytest.raises(SceneError) as info:
        next(simulate(scene_with(base, changes)))
    message = str(info.value)
    assert expected in message, message
    assert "\n" not in message
    if "path" in expected:
        assert "increasing" in message, message


def test_a_shell_scene_takes_the_paper_keys_at_the_values_it_uses():
    """[material] model = "cst" and [simulation] solver = "auto" (what the shell does itself) load in a
    shell scene; the other values are refused (test_scene_errors_name_the_key)."""
    scene = scene_with(BASE_SHELL, {"material": {"model": "cst"}, "simulation": {"solver": "auto"}})
    assert scene.material.model == "cst" and scene.simulation.solver == "auto"


# --- anchors tearing out (issue 14) ----------------------------------------------------------------

G = 9.81  # m/s²


def _pinned_sheet(cuts: list, load: dict) -> list:
    """A 0.1 m sheet hung in its plane (gravity −y) by `load`, with pre-cut slits `cuts`, 3 frames of
    4 implicit Euler substeps."""
    return all_steps(shell_scene(0.1, 0.1, 20, {"fixed": [load]}, sheet={"cuts": cuts}, steps=3, substeps=4,
                                 gravity=[0.0, -G, 0.0]))


def test_a_point_anchor_cut_loose_no_longer_pins_the_sheet():
    """A U-shaped slit from the top edge frees a 2 cm square around the point anchor: the square stays
    on the pin and the rest of the sheet falls freely — exactly the discrete free fall of implicit
    Euler after N substeps, ½ g h² N (N + 1) (to 1e-9)."""
    steps = _pinned_sheet([{"points": [[0.04, 0.1], [0.04, 0.08], [0.06, 0.08], [0.06, 0.1]]}], {"at": [0.05, 0.09]})
    for s in steps[1:]:
        count, label = components(s.state.mesh.n_nodes, s.state.mesh.tris)
        assert count == 2
        pinned = label == label[np.flatnonzero(s.state.fixed)[0]]
        drop = s.state.x[~pinned, 1] - s.rest[~pinned, 1]
        n, h = 4 * s.index, (1 / 24) / 4
        assert np.allclose(drop, -0.5 * G * h * h * n * (n + 1), rtol=1e-9)
        assert np.abs(s.state.x[pinned, :2] - s.rest[pinned]).max() < 1e-6


def test_a_box_clamp_holds_both_sides_of_a_cut_through_it():
    """A slit across the whole sheet through a box clamp: each half keeps the nodes it has inside the
    box, so neither falls (both hang, a far cry from the 8.3 cm of free fall after 3 frames)."""
    steps = _pinned_sheet([{"points": [[0.05, 0.0], [0.05, 0.1]]}], {"box": [[0.04, 0.08], [0.06, 0.1]]})
    last = steps[-1]
    count, label = components(last.state.mesh.n_nodes, last.state.mesh.tris)
    assert count == 2
    for piece in range(count):
        inside = label == piece
        assert (inside & last.state.fixed).any()
        assert np.abs(last.state.x[inside, 1] - last.rest[inside, 1]).max() < 0.02


def test_a_slit_on_a_jittered_mesh_stops_at_its_end_point():
    """A slit from the top edge of a 32 × 80 mm strip down to (16, 50) mm on a jittered mesh at
    resolution 30: its tip had landed 1.9 mm past the end point, not within half an element of it,
    and the cut turned back ("does not advance"). Now it stops there: the crack runs within one
    element of the slit's line and its tip is within one element of the end point."""
    from pipeline.sim.anchors import cut_sheet
    from pipeline.sim.simulate import initial_mesh

    scene = shell_scene(0.032, 0.08, 30, {}, sheet={"mesh": "jittered", "cuts": [{"points": [[0.016, 0.08], [0.016, 0.05]]}]})
    mesh, (crack,) = cut_sheet(scene, initial_mesh(scene))
    h = 0.08 / 30
    points = np.array([mesh.rest_of(g) for g in crack.groups])
    assert np.abs(points[:, 0] - 0.016).max() < h
    assert np.linalg.norm(points[np.argmin(points[:, 1])] - [0.016, 0.05]) < h


def test_newtons_result_carries_the_potential_an_evaluation_gives_at_its_result():
    """NewtonResult.value is Φ at the returned q, the same number objective(..., order=0) gives there
    (the tear loop takes a trial's potential from it instead of evaluating again): with inertia, both
    dampings and a ground barrier in range, on a converged solve, one cut short by the iteration
    limit (1 and 2 factorizing iterations) and one with no free dof."""
    from pipeline.sim.shell.contact import Ground
    from pipeline.sim.shell.newton import Factorizer, Inertia, minimize, objective

    energy, x, q0 = small_flat_sheet()
    rng = np.random.default_rng(21)
    n = energy.n_vertices
    inertia = Inertia(mass=np.full(n, 1e-4), x_hat=x + [0.0, 0.0, -2e-4], x_start=x, q_start=q0, h=0.01,
                      alpha=0.5, beta=1e-3, K_start=energy.evaluate(q0, 2, project=True).hess)
    ground = Ground(height=-2.5e-4, dhat=1e-4, stiffness=np.full(n, 1.0), active=np.ones(n, dtype=bool))
    f = rng.normal(scale=1e-3, size=3 * n)
    free = np.ones(len(q0), dtype=bool)
    free[:2] = False  # vertex 0 held in the plane: the sheet sinks towards the ground
    free[energy.clamped_edge_dofs] = False  # (none without clamps)
    start = q0 + np.where(free, rng.normal(scale=2e-5, size=len(q0)), 0.0)
    seen = set()
    for iterations in (1, 2, 50):
        r = minimize(energy, start, free, f, inertia, 1e-9, iterations, 0.005, Factorizer(), (ground,))
        seen.add(r.converged)
        assert r.value == objective(energy, r.q, f, inertia, 0, (ground,))[0]
    assert seen == {False, True}
    assert objective(energy, r.q, f, inertia, 0, (ground,))[3]["contact"] > 0.0  # the barrier is in range
    r = minimize(energy, start, np.zeros(len(q0), dtype=bool), f, inertia, 1e-9, 5, 0.005, Factorizer(), (ground,))
    assert r.iterations == 0 and r.value == objective(energy, start, f, inertia, 0, (ground,))[0]
