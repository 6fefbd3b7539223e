"""`python -m pipeline plot SCENE`: the step records (OUT/sim/step_NNNN.json) drawn as a lab test
would be — the reaction force of every anchor against its grip's displacement (or against the step
without grips), with Γ t / 2 drawn when the scene has a `fracture_energy` Γ, and the energies against
time — into OUT/plots/{forces,energy}.png, with the numbers beside them in OUT/plots/loads.csv.
Needs matplotlib (`make setup` installs it, extra `plot`)."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Callable

import numpy as np

from pipeline.errors import StageError
from pipeline.io.atomic import write_bytes
from pipeline.io.layout import Layout
from pipeline.scene import Scene
from pipeline.sim.loads import grip_offsets


def read_records(scene: Scene, out: str | Path) -> list[dict]:
    """The step records of `scene` under OUT, in step order (StageError when there are none or they
    were made from other simulation sections)."""
    layout = Layout(out)
    records = []
    for k in range(scene.simulation.steps + 1):
        path = layout.step_record(k)
        if not path.is_file():
            break
        rec = json.loads(path.read_text(encoding="utf-8"))
        if rec.get("scene_digest") != scene.stage_digest("simulate"):
            raise StageError(f"{path}: made from other scene sections; rerun the simulation (make sim)")
        records.append(rec)
    if not records:
        raise StageError(f"{layout.sim_dir}: no step records (step_NNNN.json); run the simulation first (make sim)")
    return records


def load_table(scene: Scene, records: list[dict]) -> tuple[list[str], np.ndarray]:
    """Columns and rows (one per step) of the loads: step, time (s, shell) and per load its reaction
    (N, x y z and magnitude); per grip also its offset (m, x y z)."""
    names = ["step", "time"]
    for entry in records[0]["loads"]:
        label = f"{entry['kind']}{entry['index'] + 1}"
        names += [f"{label}_{c}" for c in ("fx", "fy", "fz", "f")]
    for g in range(len(scene.loads.grip)):
        names += [f"grip{g + 1}_{c}" for c in ("dx", "dy", "dz")]
    rows = []
    for rec in records:
        row = [rec["step"], rec.get("time") if rec.get("time") is not None else np.nan]
        for entry in rec["loads"]:
            r = np.array(entry["reaction"], dtype=np.float64)
            row += list(r) + [float(np.linalg.norm(r))]
        row += list(grip_offsets(scene.loads.grip, rec["step"]).ravel())
        rows.append(row)
    return names, np.array(rows, dtype=np.float64)


def plot(scene: Scene, out: str | Path, log: Callable[[str], None] = print) -> list[Path]:
    """Draw the figures and write the table; returns the paths written."""
    try:
        import matplotlib
    except ImportError:
        raise StageError("plotting needs matplotlib: pip install 'tearsheet[plot]' (make setup installs it)") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    records = read_records(scene, out)
    names, table = load_table(scene, records)
    plots = Layout(out).plots_dir
    plots.mkdir(parents=True, exist_ok=True)
    col = {n: i for i, n in enumerate(names)}
    written = []

    csv = ",".join(names) + "\n" + "\n".join(",".join(f"{v:.9g}" for v in row) for row in table) + "\n"
    write_bytes(plots / "loads.csv", csv.encode())
    written.append(plots / "loads.csv")

    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=100)
    grips = len(scene.loads.grip)
    for entry in records[0]["loads"]:
        label = f"{entry['kind']}{entry['index'] + 1}"
        force = table[:, col[f"{label}_f"]]
        if entry["kind"] == "grip":
            g = entry["index"] + 1
            disp = np.linalg.norm(table[:, [col[f"grip{g}_{c}"] for c in ("dx", "dy", "dz")]], axis=1)
            ax.plot(disp * 1e3, force, label=f"[[loads.grip]][{g}] against its displacement")
        elif grips == 0:
            name = "ground" if entry["kind"] == "ground" else f"[[loads.{entry['kind']}]][{entry['index'] + 1}]"
            ax.plot(table[:, 0], force, label=name)
    gamma = scene.material.fracture_energy if scene.simulation.mechanics == "shell" else None
    if gamma is not None:  # the trouser test's steady tear force (README "Tearing energy")
        ax.axhline(gamma * scene.material.thickness / 2.0, color="k", linestyle="--", linewidth=1.0,
                   label=f"Γ t / 2 = {gamma * scene.material.thickness / 2.0:.3g} N (trouser test)")
    ax.set_xlabel("grip displacement (mm)" if grips else "step")
    ax.set_ylabel("reaction force |R| (N)")
    ax.set_title(f"{scene.name}: reaction forces")
    ax.grid(True, alpha=0.3)
    if ax.lines:
        ax.legend(fontsize=8)
    _save(fig, plots / "forces.png")
    written.append(plots / "forces.png")

    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=100)
    timed = not np.isnan(table[:, 1]).all()
    x = table[:, 1] if timed else table[:, 0]
    keys = ("membrane", "bending", "kinetic", "gravity")
    keys += tuple(k for k in ("contact", "springs") if any(k in rec["energy"] for rec in records))
    for key in keys:
        ax.plot(x, [rec["energy"].get(key, 0.0) for rec in records], label=key)
    ax.plot(x, [sum(rec["energy"].values()) for rec in records], "k--", label="total")
    ax.set_xlabel("time (s)" if timed else "step")
    ax.set_ylabel("energy (J)")
    ax.set_title(f"{scene.name}: energies")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    _save(fig, plots / "energy.png")
    written.append(plots / "energy.png")
    plt.close("all")
    for p in written:
        log(f"plot: {p}")
    return written


def _save(fig, path: Path) -> None:
    """Save a figure atomically (PNG without a timestamp: the same records give the same bytes)."""
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", metadata={"Software": None})
    write_bytes(path, buf.getvalue())
