"""Timing of the shell energy (not collected by pytest): construction, the first order-2 evaluate
(which builds the scatter pattern) and repeated evaluates per projection, at 1k, 10k, 100k
triangles. Run: .venv/bin/python -m bench.shell_energy [sizes...]"""
from __future__ import annotations

import sys
import time

import numpy as np

from pipeline.sim.fem import plane_stress_matrix
from pipeline.sim.mesh import grid_mesh
from pipeline.sim.shell.energy import ShellEnergy


def bent_state(energy: ShellEnergy, rng: np.random.Generator) -> np.ndarray:
    """A non-flat, slightly stretched state with random edge dofs."""
    rest = energy.rest
    x = np.column_stack([1.01 * rest, 0.5 * (rest[:, 0] - 0.1) ** 2 + 0.2 * rest[:, 0] * rest[:, 1]])
    return np.concatenate([x.ravel(), rng.normal(scale=1e-3, size=energy.n_edges)])


def best(f, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        f()
        times.append(time.perf_counter() - t0)
    return min(times)


def main(sizes: list[int]) -> None:
    rng = np.random.default_rng(0)
    D = plane_stress_matrix(4e9, 0.3)
    for triangles in sizes:
        res = int(round(np.sqrt(triangles / 2)))
        mesh = grid_mesh(0.2, 0.2, res)
        repeat = 3 if triangles <= 20000 else 1
        t_build = best(lambda: ShellEnergy(mesh.rest, mesh.tris, D, 1e-4), repeat)
        energy = ShellEnergy(mesh.rest, mesh.tris, D, 1e-4)
        q = bent_state(energy, rng)
        t0 = time.perf_counter()
        energy.pattern()
        t_pattern = time.perf_counter() - t0
        row = {"build": t_build, "pattern": t_pattern}
        row["order0"] = best(lambda: energy.evaluate(q, 0), repeat)
        row["order1"] = best(lambda: energy.evaluate(q, 1), repeat)
        for project in (False, "gauss-newton", "eigen"):
            row[f"order2 {project}"] = best(lambda: energy.evaluate(q, 2, project=project), repeat)
        print(f"{len(mesh.tris):7d} triangles, {energy.n_dofs} dofs: "
              + ", ".join(f"{k} {v:.3f} s" for k, v in row.items()), flush=True)


if __name__ == "__main__":
    main([int(s) for s in sys.argv[1:]] or [1000, 10000, 100000])
