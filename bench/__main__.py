"""`make bench`: measured speed of every stage, written to build/bench/results.{json,md}.

Simulation: per-step time (solve, stress + separation tensor, fracture + remesh, write) on sheets of
the paper's sizes (Table 1: 64 … 576 triangles) beside the paper's reported times, and on larger
sheets; every step breaks a node (τ is set just above zero) so remeshing is always measured.
Texture and render: the hooks of those stages, when present. Each figure is the median over
repeated runs, with its spread (min–max). QUICK=1 (or --quick) runs a reduced set.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from pipeline import simulate as sim
from pipeline.scene import parse_scene

ROOT = Path(__file__).resolve().parents[1]

# Paper Table 1: (elements, nodes, seconds per step) on their machine.
PAPER_TABLE = [(64, 98, 0.7), (144, 242, 1.8), (256, 450, 4.9), (400, 722, 12.2), (576, 1058, 22.2)]


def bench_scene(resolution: int, aspect: float = 0.5) -> object:
    """The default scene's set-up on a sheet of 0.297 m × aspect·0.297 m at `resolution` cells
    along x; τ tiny so that every step breaks a node."""
    text = (ROOT / "scenes" / "default.toml").read_text()
    h = 0.297 * aspect
    text = text.replace("height = 0.210", f"height = {h!r}").replace("0.210]", f"{h!r}]")
    text = text.replace("resolution = 24", f"resolution = {resolution}").replace("toughness = 5.0", "toughness = 1e-6")
    return parse_scene(text, f"bench_r{resolution}.toml")


def time_simulation(resolution: int, steps: int, repeats: int) -> dict:
    """Median per-step seconds by phase over `repeats` runs of `steps` steps each."""
    per_run = []
    for _ in range(repeats):
        scene = bench_scene(resolution)
        state = sim.initial_state(scene)
        n0, m0 = state.mesh.n_nodes, state.mesh.n_tris
        rows = []
        for k in range(1, steps + 1):
            t0 = time.perf_counter()
            state, report = sim.step(state, scene, k)
            t1 = time.perf_counter()
            sim.step_files(scene, state, report)
            t2 = time.perf_counter()
            rows.append({**report.seconds, "write": t2 - t1, "total": t2 - t0, "broke": report.broken is not None})
        per_run.append(rows)
    phases = ["solve", "tensor", "remesh", "write", "total"]
    med = {p: statistics.median(r[p] for rows in per_run for r in rows) for p in phases}
    totals = [statistics.median(r["total"] for r in rows) for rows in per_run]
    return {"resolution": resolution, "nodes": n0, "triangles": m0, "steps": steps, "repeats": repeats,
            "breaks_per_step": statistics.mean(r["broke"] for rows in per_run for r in rows),
            "seconds": med, "spread": [min(totals), max(totals)]}


def growth_exponent(rows: list[dict]) -> float:
    """Least-squares slope of log(step time) against log(nodes)."""
    x = np.log([r["nodes"] for r in rows])
    y = np.log([r["seconds"]["total"] for r in rows])
    return float(np.polyfit(x, y, 1)[0])


def machine() -> dict:
    info = {"python": platform.python_version(), "platform": platform.platform(), "cpus": os.cpu_count(),
            "numpy": np.__version__}
    try:
        from threadpoolctl import threadpool_info
        info["blas"] = [f"{d.get('internal_api')} {d.get('version')} ({d.get('num_threads')} threads)"
                        for d in threadpool_info()]
    except ImportError:
        cfg = np.show_config(mode="dicts") if hasattr(np, "show_config") else {}
        blas = cfg.get("Build Dependencies", {}).get("blas", {}) if isinstance(cfg, dict) else {}
        info["blas"] = f"{blas.get('name', '?')} {blas.get('version', '')}".strip()
    return info


def markdown(results: dict) -> str:
    lines = [f"# tearsheet benchmark ({'quick' if results['quick'] else 'full'})", "",
             f"Machine: {results['machine']['cpus']} CPUs, {results['machine']['platform']}, numpy "
             f"{results['machine']['numpy']}, BLAS {results['machine']['blas']}", "",
             "## Simulation, per step (median; every step breaks a node)", "",
             "| triangles | nodes | solve ms | tensor ms | remesh ms | write ms | step ms (spread) | paper s | speed-up |",
             "|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in results["simulation"]["rows"]:
        s = r["seconds"]
        paper = r.get("paper_seconds")
        speedup = f"{paper / s['total']:.0f}x" if paper is not None else "–"
        lines.append(f"| {r['triangles']} | {r['nodes']} | {1e3 * s['solve']:.2f} | {1e3 * s['tensor']:.2f} | "
                     f"{1e3 * s['remesh']:.2f} | {1e3 * s['write']:.2f} | {1e3 * s['total']:.2f} "
                     f"({1e3 * r['spread'][0]:.2f}–{1e3 * r['spread'][1]:.2f}) | "
                     f"{paper if paper is not None else '–'} | "
                     f"{speedup} |")
    lines += ["", f"Growth exponent of step time against nodes: {results['simulation']['growth_exponent']:.2f}"]
    for key, title in (("texture", "Texture"), ("render", "Render")):
        if key in results:
            lines += ["", f"## {title}", "", "```", json.dumps(results[key], indent=1), "```"]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench", description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", default=os.environ.get("QUICK", "") not in ("", "0"),
                   help="reduced set (also QUICK=1)")
    p.add_argument("--out", type=Path, default=ROOT / "build" / "bench")
    args = p.parse_args(argv)
    quick = args.quick
    repeats, steps = (2, 5) if quick else (5, 10)
    # Paper sizes: 2:1 sheets with 8 … 24 cells along x give 64 … 576 triangles; 45 gives 1058 nodes.
    sizes = [(8, 0), (12, 1), (16, 2), (20, 3), (24, 4), (45, None)]
    rows = []
    for res, paper_idx in sizes:
        r = time_simulation(res, steps, repeats)
        if paper_idx is not None:
            r["paper_triangles"], r["paper_nodes"], r["paper_seconds"] = PAPER_TABLE[paper_idx]
        rows.append(r)
        print(f"simulation: {r['triangles']} triangles, {r['nodes']} nodes: {1e3 * r['seconds']['total']:.2f} ms/step",
              flush=True)
    results = {"quick": quick, "machine": machine(),
               "simulation": {"rows": rows, "growth_exponent": growth_exponent(rows)}}
    try:
        from pipeline.texture import bench_texture
        results["texture"] = bench_texture(quick=quick)
    except ImportError:
        pass
    try:
        from render.bench import bench_render
        results["render"] = bench_render(quick=quick)
    except ImportError:
        pass
    args.out.mkdir(parents=True, exist_ok=True)
    from pipeline.fileio import write_bytes, write_json
    write_json(args.out / "results.json", results)
    md = markdown(results)
    write_bytes(args.out / "results.md", md.encode())
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
