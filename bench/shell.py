"""The shell mechanics in `make bench`: per frame (one step) of scenes/drape.toml (a sheet falling
from flat and swinging, implicit Euler) at a given mesh size, the Newton iterations,
factorizations and the seconds in assembly (energy, gradient, Hessian), linear solves and the line
search. The first frame (the sheet leaving rest) is excluded; the figures are the median frame."""
from __future__ import annotations

import statistics
import time
from pathlib import Path

from pipeline.scene import load_scene
from pipeline.sim.stage import simulate

ROOT = Path(__file__).resolve().parents[1]


def _frame_seconds(sec: dict) -> float:
    """A frame's seconds from its step's timings: Newton, the criterion and the breaks."""
    return sec["newton"] + sec["tensor"] + sec["remesh"]


def bench_shell_frames(resolution: int, frames: int = 3, integrator: str | None = None,
                       substeps: int | None = None) -> dict:
    """The drape at `resolution`, frames 2 to frames + 1; integrator, substeps: other than the
    scene's (implicit Euler, 4)."""
    sim = {"steps": frames + 1, **({"integrator": integrator} if integrator else {}),
           **({"substeps": substeps} if substeps else {})}
    scene = load_scene(ROOT / "scenes" / "drape.toml").replace(
        {"sheet": {"resolution": resolution}, "simulation": sim}, name=f"bench_shell_r{resolution}")
    rows, n, m = [], 0, 0
    for s in simulate(scene):
        n, m = s.state.mesh.n_nodes, s.state.mesh.n_tris
        if s.index < 2:
            continue
        sec = s.seconds
        rows.append({"iterations": sum(x["iterations"] for x in s.report.newton),
                     "factorizations": sec["factorizations"], "assembly": sec["newton_assembly"],
                     "solve": sec["newton_solve"], "line_search": sec["newton_line_search"],
                     "total": _frame_seconds(sec),
                     "converged": all(x["converged"] for x in s.report.newton)})
    med = {k: statistics.median(r[k] for r in rows) for k in ("iterations", "factorizations", "assembly",
                                                                "solve", "line_search", "total")}
    return {"resolution": resolution, "nodes": n, "triangles": m, "integrator": scene.simulation.integrator,
            "substeps": scene.simulation.substeps,
            "frames": len(rows), "all_converged": all(r["converged"] for r in rows), **med}


def bench_tear_frames(resolution: int, contact: bool, frames: int) -> dict:
    """Per frame of scenes/hand_tear.toml at `resolution` (its first `frames` frames, the first left
    out), with or without `[simulation] contact`: Newton iterations of the frame, trial and kept
    breaks, the trials' relaxation iterations and seconds (the whole `fracture_energy` loop:
    cutting, relaxing, the criterion), the seconds in contact (ipctk: the contact mesh, barriers and
    collision detection, inside Newton and the tear loop; the trial workers' seconds added up), the
    frame's wall-clock seconds (from the step before's end to its own; a frame's substeps solved
    ahead, pipeline.sim.shell.ahead, ran during the tear loop of the frame before, so the Newton
    and tearing seconds may overlap); medians over the frames, the slowest frame's seconds (`slowest`: the median
    hides the loading frames whose finalists relax longest), and the total of breaks; `workers`: the trial workers
    (pipeline.sim.shell.workers; TEARSHEET_SIM_WORKERS or the cores)."""
    from pipeline.cores import worker_count

    scene = load_scene(ROOT / "scenes" / "hand_tear.toml").replace(
        {"sheet": {"resolution": resolution}, "simulation": {"steps": frames, "contact": contact}},
        name=f"bench_tear_r{resolution}")
    rows, m = [], 0
    t0 = time.perf_counter()
    for s in simulate(scene):
        wall = time.perf_counter() - t0
        m = s.state.mesh.n_tris
        if s.index >= 2:
            sec, tear = s.seconds, s.report.tear
            rows.append({"iterations": sum(x["iterations"] for x in s.report.newton), "trials": len(tear),
                         "breaks": len(s.report.breaks),
                         "relax_iterations": sum(t.get("iterations", 0) for t in tear),
                         "tearing": sec["remesh"], "newton": sec["newton"], "contact_s": sec["contact"],
                         "total": wall})
        t0 = time.perf_counter()
    med = {k: statistics.median(r[k] for r in rows) for k in ("iterations", "trials", "relax_iterations",
                                                                "tearing", "newton", "contact_s", "total")}
    return {"resolution": resolution, "triangles": m, "contact": contact,
            "workers": worker_count(), "frames": len(rows), "slowest": max(r["total"] for r in rows),
            "breaks": sum(r["breaks"] for r in rows), **med}


def markdown_tear_rows(rows: list[dict]) -> list[str]:
    lines = ["", "## Tearing, per frame (scenes/hand_tear.toml; median frame)", "",
             "| triangles | contact | trial workers | Newton iterations | trial breaks | relaxation iterations | "
             "tearing s | Newton s | contact s | frame s | slowest frame s | breaks in all |",
             "|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['triangles']} | {'yes' if r['contact'] else 'no'} | {r['workers']} | "
                     f"{r['iterations']:.0f} | "
                     f"{r['trials']:.0f} | {r['relax_iterations']:.0f} | {r['tearing']:.2f} | {r['newton']:.2f} | "
                     f"{r['contact_s']:.2f} | {r['total']:.2f} | {r['slowest']:.2f} | {r['breaks']} |")
    return lines


def markdown_rows(rows: list[dict]) -> list[str]:
    lines = ["", "## Shell mechanics, per frame (scenes/drape.toml; median frame)", "",
             "| triangles | integrator | substeps | Newton iterations | factorizations | assembly s | solve s | "
             "line search s | frame s |",
             "|---:|---|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['triangles']} | {r['integrator']} | {r['substeps']} | {r['iterations']:.0f} | "
                     f"{r['factorizations']:.0f} | "
                     f"{r['assembly']:.3f} | {r['solve']:.3f} | {r['line_search']:.3f} | {r['total']:.3f}"
                     + ("" if r["all_converged"] else " (not all substeps converged)") + " |")
    return lines
