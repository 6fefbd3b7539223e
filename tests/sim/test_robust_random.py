"""Issue 12's stress test: seeded random scenes of the example kind (small sheets, few steps, both
models, grids and jittered meshes, forces, grips and ramps), every step's invariants checked: finite
values, valid rest and current meshes, no node moved or left farther than the runaway bounds. A
scene that the simulation stops with its one-line StageError has published nothing wrong (a pass of
that invariant); most must run to the end."""
from __future__ import annotations


import numpy as np
import pytest

from pipeline.errors import StageError
from pipeline.scene import Scene, SceneError
from pipeline.sim.mesh import mesh_problems
from pipeline.sim.simulate import initial_state
from pipeline.sim.stage import simulate
from pipeline.tolerances import TOL
from tests.conftest import scene_with

N_SCENES = 200


def _changes(rng: np.random.Generator) -> dict:
    """One random scene's sections, drawn from `rng`."""
    w, h = (float(v) for v in rng.uniform(0.1, 0.4, size=2))

    def on_edge() -> list[float]:
        t = float(rng.uniform())
        return [[t * w, 0.0], [t * w, h], [0.0, t * h], [w, t * h]][int(rng.integers(4))]

    forces = []
    for _ in range(int(rng.integers(1, 4))):
        angle, size = rng.uniform(0.0, 2.0 * np.pi), float(rng.uniform(2.0, 40.0))
        force = {"at": on_edge(), "force": [size * np.cos(angle), size * np.sin(angle)]}
        if rng.uniform() < 0.2:
            force["keys"] = [[0, 0.0], [int(rng.integers(2, 10)), 1.0]]
        if rng.uniform() < 0.15:
            force["radius"] = float(rng.uniform(0.005, 0.02))
        forces.append(force)
    loads = {"fixed": [{"at": on_edge()} for _ in range(2)], "force": forces}
    if rng.uniform() < 0.2:
        angle = rng.uniform(0.0, 2.0 * np.pi)
        loads["grip"] = [{"at": on_edge(), "displacement": [2e-4 * np.cos(angle), 2e-4 * np.sin(angle)]}]
    return {
        "sheet": {"width": w, "height": h, "resolution": int(rng.integers(5, 13)),
                  "mesh": str(rng.choice(["grid", "jittered"]))},
        "material": {"youngs_modulus": float(10 ** rng.uniform(8.5, 10.0)),
                     "poisson_ratio": float(rng.uniform(0.0, 0.45)),
                     "thickness": float(rng.uniform(5e-5, 2e-4)), "toughness": float(rng.uniform(0.5, 10.0)),
                     "model": str(rng.choice(["cst", "truss"], p=[0.65, 0.35]))},
        "loads": loads,
        "simulation": {"steps": int(rng.integers(8, 25)), "seed": int(rng.integers(1 << 16)),
                       "max_breaks_per_step": int(rng.choice([1, 1, 1, 2]))},
    }


def random_scene(seed: int) -> Scene:
    """The seed's scene: the first draw of its generator whose loads snap to distinct, free nodes."""
    rng = np.random.default_rng(seed)
    for _ in range(50):
        try:
            scene = scene_with("default", name=f"random{seed}", **_changes(rng))
            initial_state(scene)
            return scene
        except SceneError:
            continue
    raise AssertionError(f"seed {seed}: no valid scene in 50 draws")


def run_checked(scene: Scene) -> tuple[int, str | None]:
    """Simulate `scene` checking every yielded step's invariants; returns the last step published
    and the StageError's message if one stopped it."""
    diag = float(np.hypot(scene.sheet.width, scene.sheet.height))
    previous, last = None, -1
    try:
        for s in simulate(scene):
            mesh = s.state.mesh
            for name, values in (("positions", mesh.pos), ("zeta_max", s.report.zeta_max),
                                 ("sigma_max", s.report.sigma_max)):
                assert np.isfinite(values).all(), f"{scene.name} step {s.index}: non-finite {name}"
            problems = mesh_problems(mesh)
            assert problems == [], f"{scene.name} step {s.index}: {problems}"
            if previous is not None:
                moved = np.hypot(*(mesh.pos[:len(previous)] - previous).T).max()
                assert moved <= TOL.runaway_step * diag, f"{scene.name} step {s.index}: moved {moved / diag} diagonals"
            outside = np.hypot(np.maximum(np.maximum(-mesh.pos[:, 0], mesh.pos[:, 0] - scene.sheet.width), 0.0),
                               np.maximum(np.maximum(-mesh.pos[:, 1], mesh.pos[:, 1] - scene.sheet.height), 0.0))
            assert outside.max() <= TOL.runaway_reach * diag, f"{scene.name} step {s.index}: far outside"
            previous, last = mesh.pos.copy(), s.index
    except StageError as exc:
        message = str(exc)
        assert "\n" not in message and message.startswith(f"step {last + 1}/{scene.simulation.steps}: "), message
        return last, message
    assert last == scene.simulation.steps
    return last, None


@pytest.mark.slow
def test_random_scenes_publish_only_valid_steps():
    stopped = {}
    models = {"cst": 0, "truss": 0}
    for seed in range(N_SCENES):
        scene = random_scene(seed)
        models[scene.material.model] += 1
        _, message = run_checked(scene)
        if message is not None:
            stopped[seed] = (scene.material.model, message)
    print(f"{N_SCENES} scenes ({models}), {len(stopped)} stopped "
          f"({sum(m == 'truss' for m, _ in stopped.values())} truss)")
    for seed, (model, message) in sorted(stopped.items()):
        print(f"  seed {seed} ({model}): {message[:110]}")
    assert min(models.values()) >= N_SCENES // 5  # both models are exercised
    assert len(stopped) <= N_SCENES // 5  # most run to the end: the generator stays of the example kind
