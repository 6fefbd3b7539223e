"""Mesh convergence of crack paths: the default scene's crack at several mesh resolutions, the
Hausdorff distance (rest space, m) between successive resolutions, for both fracture criteria.

`python -m pipeline.sim.convergence [--resolutions 36 72 144] [--mesh jittered] [--seed 1]` prints one
row per criterion. A run steps until a crack has separated the sheet (or none grows for `patience`
steps), up to a step budget that grows with the resolution, since a crack
advances by about one element per step.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from pipeline.sim import simulate as sim
from pipeline.sim.mesh import components
from pipeline.scene import Scene, load_scene
from pipeline.sim.stage import simulate

ROOT = Path(__file__).resolve().parents[2]
DEFAULT_SCENE = ROOT / "scenes" / "default.toml"
# Point loads are singular (σ ~ F/(t r)) and so mesh-dependent whatever the criterion: the
# convergence study spreads the default scene's loads and supports over this radius (m).
LOAD_RADIUS = 0.01


def convergence_scene(resolution: int, criterion: str, mesh: str = "jittered", seed: int = 1,
                      load_radius: float = LOAD_RADIUS, base: Path = DEFAULT_SCENE) -> Scene:
    """The default scene at `resolution` cells along x, with `[material] criterion`, the mesh kind
    and a radius (m) for every fixed point and force set."""
    scene = load_scene(base)
    changes: dict = {"sheet": {"resolution": resolution, "mesh": mesh}, "material": {"criterion": criterion},
                     "simulation": {"seed": seed}}
    if load_radius:
        changes["loads"] = {kind: [{**e, "radius": load_radius} for e in entries]
                            for kind, entries in scene.document()["loads"].items()}
    return scene.replace(changes, name=f"convergence_{criterion}_r{resolution}")


def crack_polylines(state: sim.State) -> list[np.ndarray]:
    """Every crack of `state` as a (k, 2) rest-space polyline (m)."""
    return [state.mesh.rest[list(c.groups)] for c in state.cracks]


def sample_polylines(polylines: list[np.ndarray], spacing: float) -> np.ndarray:
    """(p, 2) points along the polylines no farther than `spacing` (m) apart, vertices included."""
    pts = []
    for poly in polylines:
        for a, b in zip(poly[:-1], poly[1:]):
            count = max(1, int(np.ceil(np.linalg.norm(b - a) / spacing)))
            t = np.arange(count)[:, None] / count
            pts.append(a + t * (b - a))
        pts.append(poly[-1:])
    return np.concatenate(pts) if pts else np.zeros((0, 2))


def hausdorff(a: list[np.ndarray], b: list[np.ndarray], spacing: float = 2.5e-4) -> float:
    """Symmetric Hausdorff distance (m) between two sets of polylines (inf if one is empty)."""
    pa, pb = sample_polylines(a, spacing), sample_polylines(b, spacing)
    if len(pa) == 0 or len(pb) == 0:
        return float("inf") if len(pa) + len(pb) else 0.0
    return float(max(cKDTree(pb).query(pa)[0].max(), cKDTree(pa).query(pb)[0].max()))


def run_to_separation(scene: Scene, max_steps: int, patience: int = 10) -> tuple[sim.State, int]:
    """Step `scene` until a crack has cut the sheet in two, no node broke for `patience` steps, or
    `max_steps`; the state and the number of steps taken. Later cracks (around the supports of
    the separated halves) are not part of the path."""
    quiet = 0
    for s in simulate(scene.replace({"simulation": {"steps": max_steps}})):
        if s.index == 0:
            continue
        quiet = 0 if s.report.breaks else quiet + 1
        if s.report.breaks and components(s.state.mesh.n_nodes, s.state.mesh.tris)[0] > 1:
            return s.state, s.index
        if quiet >= patience:
            return s.state, s.index
    return s.state, max_steps


def crack_paths(resolutions: tuple[int, ...], criterion: str, mesh: str = "jittered", seed: int = 1,
                steps_per_cell: float = 40.0 / 24.0) -> list[list[np.ndarray]]:
    """The rest-space crack polylines of the default scene at each resolution."""
    out = []
    for r in resolutions:
        state, _ = run_to_separation(convergence_scene(r, criterion, mesh, seed), int(np.ceil(steps_per_cell * r)))
        out.append(crack_polylines(state))
    return out


def successive_distances(paths: list[list[np.ndarray]]) -> list[float]:
    """Hausdorff distances (m) between the paths of successive resolutions."""
    return [hausdorff(a, b) for a, b in zip(paths[:-1], paths[1:])]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m pipeline.sim.convergence", description=__doc__.splitlines()[0])
    p.add_argument("--resolutions", type=int, nargs="+", default=[36, 72, 144])
    p.add_argument("--mesh", choices=("grid", "jittered"), default="jittered")
    p.add_argument("--seed", type=int, default=1)
    args = p.parse_args(argv)
    res = tuple(args.resolutions)
    print(f"Hausdorff distance (mm) between crack paths at successive resolutions {res}, {args.mesh} mesh, "
          f"seed {args.seed}")
    for criterion in ("paper", "length_scaled"):
        t0 = time.perf_counter()
        paths = crack_paths(res, criterion, args.mesh, args.seed)
        d = successive_distances(paths)
        lengths = [sum(float(np.linalg.norm(np.diff(q, axis=0), axis=1).sum()) for q in pp) for pp in paths]
        def fmt(x: float, a: list, b: list) -> str:
            return "no crack" if not (a and b) else f"{x * 1e3:7.2f}"

        print(f"{criterion:>14}: " + "  ".join(f"{a}→{b}: {fmt(x, pa, pb)}" for a, b, x, pa, pb
                                               in zip(res, res[1:], d, paths[:-1], paths[1:]))
              + "   crack length (mm): " + ", ".join(f"{x * 1e3:.0f}" for x in lengths)
              + f"   ({time.perf_counter() - t0:.1f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
