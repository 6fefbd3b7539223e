"""`make bench`: measured speed of every stage, written to build/bench/results.{json,md}.

Simulation: per-step time (solve, stress + separation tensor, fracture + remesh, write) on sheets of
the paper's sizes (Table 1: 64 … 576 triangles) beside the paper's reported times, and on larger
sheets; every step breaks a node (τ is set just above zero) so remeshing is always measured.
The shell mechanics: per frame of scenes/drape.toml (bench/shell.py). Texture and render: the hooks
of those stages, when present. Each figure is the median over
repeated runs, with its spread (min–max). QUICK=1 (or --quick) runs a reduced set.
"""
from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from pipeline.io.layout import BUILD_ROOT
from pipeline.scene import load_scene
from pipeline.sim import simulate as sim
from pipeline.sim.mesh import nearest_node
from pipeline.sim.stage import run, simulate, step_files

ROOT = Path(__file__).resolve().parents[1]

# Paper Table 1: (elements, nodes, seconds per step) on their machine.
PAPER_TABLE = [(64, 98, 0.7), (144, 242, 1.8), (256, 450, 4.9), (400, 722, 12.2), (576, 1058, 22.2)]


# Paper sizes: 2:1 sheets with 8 … 24 cells along x give 64 … 576 triangles; 45 gives 1058 nodes.
# (resolution, index into PAPER_TABLE or None)
# The paper's node counts do not follow from its element counts on any triangulation we know, so its
# last row (576 elements, 1058 nodes) is compared twice: by triangles (24) and by nodes (45).
PAPER_SIZES = [(8, 0), (12, 1), (16, 2), (20, 3), (24, 4), (45, 4)]


def bench_scene(resolution: int, aspect: float = 0.5, steps: int | None = None) -> object:
    """The default scene's set-up on a sheet of 0.297 m × aspect·0.297 m at `resolution` cells
    along x (loads on the top edge stay on it); τ tiny so that every step breaks a node."""
    scene = load_scene(ROOT / "scenes" / "default.toml")
    doc = scene.document()
    h = scene.sheet.width * aspect

    def on_top(entry: dict) -> dict:
        x, y = entry["at"]
        return {**entry, "at": [x, h if y == scene.sheet.height else y]}

    loads = {kind: [on_top(e) for e in entries] for kind, entries in doc["loads"].items()}
    changes = {"sheet": {"height": h, "resolution": resolution}, "material": {"toughness": 1e-6}, "loads": loads}
    if steps is not None:
        changes["simulation"] = {"steps": steps}
    return scene.replace(changes, name=f"bench_r{resolution}")


def time_simulation(resolution: int, steps: int, repeats: int) -> dict:
    """Median per-step seconds by phase over `repeats` runs of `steps` steps each (steps 1…steps of
    the one simulation loop, pipeline.simulate, and the step files it would write)."""
    per_run = []
    for _ in range(repeats):
        scene = bench_scene(resolution, steps=steps)
        loop = simulate(scene)
        first = next(loop)
        n0, m0 = first.state.mesh.n_nodes, first.state.mesh.n_tris
        rows = []
        while True:
            t0 = time.perf_counter()
            s = next(loop, None)
            if s is None:
                break
            t1 = time.perf_counter()
            step_files(scene, s)
            t2 = time.perf_counter()
            rows.append({**s.seconds, "write": t2 - t1, "total": t2 - t0, "broke": s.report.broken is not None})
        per_run.append(rows)
    phases = ["solve", "tensor", "remesh", "arrays", "write", "total"]
    med = {p: statistics.median(r[p] for rows in per_run for r in rows) for p in phases}
    # spread: the slowest and fastest run's median step when repeated, else the step times themselves
    totals = ([statistics.median(r["total"] for r in rows) for rows in per_run] if repeats > 1
              else [r["total"] for r in per_run[0]])
    return {"resolution": resolution, "nodes": n0, "triangles": m0, "steps": steps, "repeats": repeats,
            "breaks_per_step": statistics.mean(r["broke"] for rows in per_run for r in rows),
            "seconds": med, "spread": [min(totals), max(totals)]}


def time_remesh(resolution: int, breaks: int = 10) -> dict:
    """Per-break seconds of remeshing alone (break_node + crack bookkeeping): `breaks` successive
    breaks of neighbouring nodes down the middle of the bench sheet, one crack growing a cell at a
    time, outside the step (warm caches): the cost of the local edit itself, without the cache
    misses that a step's large arrays cause."""
    from pipeline.sim import cracks as crk
    from pipeline.sim.remesh import break_node

    scene = bench_scene(resolution)
    mesh = sim.initial_mesh(scene)
    nodes0 = mesh.n_nodes
    mesh.triangles_at(0)  # the vertex incidence is built once per simulation
    bounds = ((0.0, 0.0), (scene.sheet.width, scene.sheet.height))
    x, y, cell = scene.sheet.width / 2, scene.sheet.height / 2, scene.sheet.width / resolution
    # the nodes first (a scan of the sheet between breaks would flush the caches)
    nodes = [nearest_node(mesh.rest, (x, y + (j - breaks / 2) * cell))[0] for j in range(1, breaks + 1)]
    times, cracks = [], ()
    for j, node in enumerate(nodes, start=1):
        t0 = time.perf_counter()
        result = break_node(mesh, node, np.array([0.0, 1.0]), bounds)
        if result is not None:
            mesh = result.mesh
            cracks, _ = crk.grow(cracks, mesh, result.cuts, j)
        times.append(time.perf_counter() - t0)
    return {"nodes": nodes0, **_spread(times)}


def _log_slope(sizes: list, seconds: list) -> float:
    """Least-squares slope of log(seconds) against log(sizes)."""
    return float(np.polyfit(np.log(sizes), np.log(seconds), 1)[0])


def growth_exponent(rows: list[dict]) -> float:
    """Least-squares slope of log(step time) against log(nodes)."""
    return _log_slope([r["nodes"] for r in rows], [r["seconds"]["total"] for r in rows])


def frame_growth_exponent(rows: list[dict]) -> float:
    """Least-squares slope of log(frame time) against log(triangles) (the shell's rows)."""
    return _log_slope([r["triangles"] for r in rows], [r["total"] for r in rows])


def _spread(values: list[float]) -> dict:
    return {"median": statistics.median(values), "min": min(values), "max": max(values), "runs": len(values)}


def bench_texture(out: Path, repeats: int) -> dict:
    """Turbulence throughput and seconds per texture step of the default scene's last step."""
    from pipeline.texture import bake_step

    from .texture import bench_turbulence

    scene = load_scene(ROOT / "scenes" / "default.toml")
    run(scene, out, log=lambda s: None)  # fresh: an older build may be from another scene version
    rates = [bench_turbulence() for _ in range(repeats)]
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        bake_step(scene, out, scene.simulation.steps, log=lambda s: None)
        times.append(time.perf_counter() - t0)
    return {"turbulence_mtexel_per_s": statistics.median(rates), "turbulence": _spread(rates),
            "step_s": statistics.median(times), "step": _spread(times), "octaves": scene.texture.octaves}


def bench_render(out: Path, quick: bool) -> dict:
    """One frame of the default scene's last step at its settings (preview settings when quick)."""
    from .render import frame_stats

    scene = load_scene(ROOT / "scenes" / "default.toml")
    runs = [frame_stats(scene, scene.simulation.steps, out, preview=quick, noise=i == 0) for i in range(1 if quick else 3)]
    best = {k: statistics.median(r[k] for r in runs) for k in ("render_s", "outside_s", "samples_per_s",
                                                                  "overhead_percent")}
    return {**runs[0], **best, "preview": quick, "render": _spread([r["render_s"] for r in runs]),
            "outside": _spread([r["outside_s"] for r in runs])}


def bench_end_to_end(out: Path) -> dict:
    """Wall time of `make -j2 frames` on the default scene from a clean build folder."""
    import shutil
    import subprocess

    shutil.rmtree(out, ignore_errors=True)
    t0 = time.perf_counter()
    proc = subprocess.run(["make", "-j2", "--no-print-directory", "frames", f"OUT={out}"], cwd=ROOT,
                          capture_output=True, text=True)
    seconds = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"make frames failed:\n{proc.stderr[-2000:]}")
    return {"command": "make -j2 frames", "seconds": seconds, "frames": len(list((out / "frames").glob("*.exr")))}


def machine() -> dict:
    from pipeline.sim.solver import cholmod_available

    info = {"python": platform.python_version(), "platform": platform.platform(), "cpus": os.cpu_count(),
            "numpy": np.__version__, "cholmod": cholmod_available()}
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
             "| triangles | nodes | solve ms | tensor ms | remesh ms | arrays ms | write ms | step ms (spread) | paper s (row) | speed-up |",
             "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in results["simulation"]["rows"]:
        s = r["seconds"]
        paper = r.get("paper_seconds")
        speedup = f"{paper / s['total']:.0f}x" if paper is not None else "–"
        paper_cell = "–" if paper is None else (
            f"{paper} ({r['paper_triangles']} el., {r['paper_nodes']} nodes; same {r['matched_by']})")
        lines.append(f"| {r['triangles']} | {r['nodes']} | {1e3 * s['solve']:.2f} | {1e3 * s['tensor']:.2f} | "
                     f"{1e3 * s['remesh']:.2f} | {1e3 * s['arrays']:.2f} | {1e3 * s['write']:.2f} | {1e3 * s['total']:.2f} "
                     f"({1e3 * r['spread'][0]:.2f}–{1e3 * r['spread'][1]:.2f}) | "
                     f"{paper_cell} | "
                     f"{speedup} |")
    sim_res = results["simulation"]
    lines += ["", f"Growth exponent of step time against nodes: {sim_res['growth_exponent']:.2f}"
              + (f" (10k–250k nodes: {sim_res['growth_exponent_large']:.2f})" if "growth_exponent_large" in sim_res else "")]
    alone = sim_res.get("remesh_alone")
    if alone:
        lines += ["", "Remeshing alone, per break (10 successive breaks, warm caches): " + ", ".join(
            f"{r['nodes']} nodes {1e3 * r['median']:.2f} ms ({1e3 * r['min']:.2f}–{1e3 * r['max']:.2f})" for r in alone)]
    if results.get("shell"):
        from .shell import markdown_rows

        lines += markdown_rows(results["shell"] + results.get("shell_bdf2", []))
        if "shell_growth_exponent" in results:
            lines += ["", f"Growth exponent of frame time against triangles: {results['shell_growth_exponent']:.2f}"]
    if results.get("tearing"):
        from .shell import markdown_tear_rows

        lines += markdown_tear_rows(results["tearing"])
    tex = results.get("texture")
    if tex:
        lines += ["", "## Texture", "",
                  f"- 5-octave turbulence bake: {tex['turbulence_mtexel_per_s']:.1f} Mtexel/s "
                  f"({tex['turbulence']['min']:.1f}–{tex['turbulence']['max']:.1f})",
                  f"- texture step of the default scene (last step): {tex['step_s']:.3f} s "
                  f"({tex['step']['min']:.3f}–{tex['step']['max']:.3f})"]
    ren = results.get("render")
    if ren:
        lines += ["", "## Render", "",
                  f"- variant {ren['variant']}, {ren['width']}x{ren['height']}, {ren['spp']} spp"
                  + (" (preview settings)" if ren["preview"] else ""),
                  f"- inside mi.render: {ren['render_s']:.2f} s, {ren['samples_per_s'] / 1e6:.2f} Msamples/s",
                  f"- outside mi.render: {ren['outside_s']:.3f} s = {ren['overhead_percent']:.1f} % of the render time"]
        if "noise_percent" in ren:
            lines.append(f"- relative noise on paper pixels (two seeds): {ren['noise_percent']:.2f} %")
    e2e = results.get("end_to_end")
    if e2e:
        lines += ["", "## End to end", "", f"- `{e2e['command']}` on the default scene from a clean build: "
                  f"{e2e['seconds']:.1f} s for {e2e['frames']} frames"]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench", description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", default=os.environ.get("QUICK", "") not in ("", "0"),
                   help="reduced set (also QUICK=1)")
    p.add_argument("--out", type=Path, default=ROOT / BUILD_ROOT / "bench")
    args = p.parse_args(argv)
    from pipeline.sim.heap import keep_freed_blocks

    results_heap = keep_freed_blocks()  # as `python -m pipeline simulate` does
    quick = args.quick
    repeats, steps = (2, 5) if quick else (5, 10)
    rows = []
    for res, paper_idx in PAPER_SIZES:
        r = time_simulation(res, steps, repeats)
        if paper_idx is not None:
            r["paper_triangles"], r["paper_nodes"], r["paper_seconds"] = PAPER_TABLE[paper_idx]
            r["matched_by"] = "nodes" if r["nodes"] == r["paper_nodes"] else "triangles"
        rows.append(r)
        print(f"simulation: {r['triangles']} triangles, {r['nodes']} nodes: {1e3 * r['seconds']['total']:.2f} ms/step",
              flush=True)
    results = {"quick": quick, "machine": {**machine(), "keep_freed_blocks": results_heap},
               "simulation": {"rows": rows, "growth_exponent": growth_exponent(rows)}}
    if not quick:
        big = []
        for res in (142, 447, 707):  # ≈ 10k, 100k and 250k nodes
            r = time_simulation(res, 5, 1)
            big.append(r)
            print(f"simulation: {r['nodes']} nodes: {r['seconds']['total']:.3f} s/step "
                  f"(solve {r['seconds']['solve']:.3f}, remesh {1e3 * r['seconds']['remesh']:.2f} ms)", flush=True)
        rows += big
        results["simulation"]["growth_exponent_large"] = growth_exponent(big)
        results["simulation"]["remesh_alone"] = [time_remesh(res) for res in (45, 142, 447, 707)]
        results["simulation"]["growth_exponent"] = growth_exponent(rows)
    from .shell import bench_shell_frames

    # drape at ≈ 1k, 10k and 100k triangles (the 100k sheet one measured frame: minutes each)
    results["shell"] = []
    for res in (27,) if quick else (27, 84, 266):
        r = bench_shell_frames(res, frames=2 if quick else (1 if res > 200 else 3))
        results["shell"].append(r)
        print(f"shell: {r['triangles']} triangles: {r['total']:.3f} s/frame, {r['iterations']:.0f} Newton iterations",
              flush=True)
    if len(results["shell"]) > 1:
        results["shell_growth_exponent"] = frame_growth_exponent(results["shell"])
    # BDF2 at 2 substeps, about as close to the motion as implicit Euler at 4 (README "Known limits")
    results["shell_bdf2"] = []
    for res in (27,) if quick else (27, 84):
        r = bench_shell_frames(res, frames=2 if quick else 3, integrator="bdf2", substeps=2)
        results["shell_bdf2"].append(r)
        print(f"shell (bdf2, 2 substeps): {r['triangles']} triangles: {r['total']:.3f} s/frame, "
              f"{r['factorizations']:.0f} factorizations", flush=True)
    from .shell import bench_tear_frames

    # hand_tear at its own resolution (quick), and at ≈ 10k and 50k triangles, with and without contact;
    # at 10k frames 2-6 (frames 5 and 6, the loading before the tear, relax the finalists longest)
    cases = ((30, False), (30, True)) if quick else ((30, False), (30, True), (87, False), (87, True), (194, False))
    results["tearing"] = []
    for res, contact in cases:
        r = bench_tear_frames(res, contact, frames=3 if quick else (2 if res > 100 else 6))
        results["tearing"].append(r)
        print(f"tearing: {r['triangles']} triangles{' with contact' if contact else ''}: {r['total']:.2f} s/frame, "
              f"{r['trials']:.0f} trial breaks, {r['breaks']} breaks", flush=True)
    default_out = args.out / "default"
    results["texture"] = bench_texture(default_out, repeats=2 if quick else 5)
    print(f"texture: {results['texture']['turbulence_mtexel_per_s']:.1f} Mtexel/s, "
          f"{results['texture']['step_s']:.3f} s per step", flush=True)
    results["render"] = bench_render(default_out, quick)
    print(f"render: {results['render']['samples_per_s'] / 1e6:.2f} Msamples/s, overhead "
          f"{results['render']['overhead_percent']:.1f} %"
          + (f", noise {results['render']['noise_percent']:.2f} %" if "noise_percent" in results["render"] else ""),
          flush=True)
    if not quick:
        results["end_to_end"] = bench_end_to_end(args.out / "e2e")
        print(f"end to end: make -j2 frames {results['end_to_end']['seconds']:.1f} s", flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    from pipeline.io.atomic import write_bytes, write_json
    write_json(args.out / "results.json", results)
    md = markdown(results)
    write_bytes(args.out / "results.md", md.encode())
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
