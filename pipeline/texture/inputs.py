"""The texture stage's inputs: one step's mesh and crack records from OUT/sim/, validated against the
scene (every disagreement is a SceneError naming the file)."""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.io.layout import Layout
from pipeline.io.ply import PlyError, read_ply
from pipeline.scene import Scene, SceneError
from pipeline.texture import ribbon as rb
from pipeline.tolerances import TOL


@dataclass(frozen=True, eq=False)
class StepMesh:
    """A step mesh: rest (n, 2) float64 m (u·W, v·H); pos (n, 3) float64 m; tris (m, 3) int64."""

    rest: np.ndarray
    pos: np.ndarray
    tris: np.ndarray


@dataclass(frozen=True, eq=False)
class CrackLine:
    """One crack of a step: s (k,) float64 rest arc length (m, increasing); rest (k, 2) float64 m;
    sides (2, k) int64 vertex indices (0: left of increasing s, 1: right); edges (2, k−1, 2) int64,
    the exact mesh edge (vertex at s_i, vertex at s_{i+1}) of each crack edge on either side (the
    record's `side_edges`, or consecutive `sides` in records without it); tips (start, end)."""

    id: int
    s: np.ndarray
    rest: np.ndarray
    sides: np.ndarray
    edges: np.ndarray
    tips: tuple[bool, bool]


def read_step_mesh(path: Path) -> StepMesh:
    """The step PLY at `path` (SceneError naming the file if it is missing or unusable)."""
    if not path.is_file():
        raise SceneError(f"{path}: no such step file (run `python -m pipeline simulate` first)")
    try:
        fields, faces = read_ply(path)
    except (PlyError, OSError) as exc:
        raise SceneError(f"{path}: cannot read step mesh: {exc}") from None
    missing = [k for k in ("x", "y", "z", "u", "v") if k not in fields]
    if missing:
        raise SceneError(f"{path}: step mesh lacks vertex field(s) {', '.join(missing)}")
    n = len(fields["x"])
    if faces.size and (faces.min() < 0 or faces.max() >= n):
        raise SceneError(f"{path}: a face refers to a vertex outside 0..{n - 1}")
    pos = np.stack([fields[k].astype(np.float64) for k in ("x", "y", "z")], axis=1)
    uv = np.stack([fields["u"], fields["v"]], axis=1).astype(np.float64)
    for what, a in (("positions x y z", pos), ("rest coordinates u v", uv)):
        if not np.isfinite(a).all():
            bad = int(np.flatnonzero(~np.isfinite(a).all(axis=1))[0])
            raise SceneError(f"{path}: non-finite vertex {what} (first at vertex {bad}); the step is unusable")
    return StepMesh(rest=uv, pos=pos, tris=faces.astype(np.int64))


def _scaled(mesh: StepMesh, size: np.ndarray) -> StepMesh:
    return StepMesh(rest=mesh.rest * size, pos=mesh.pos, tris=mesh.tris)


def side_triangles(mesh: StepMesh, edges: np.ndarray, side: int) -> np.ndarray:
    """(k−1,) int64: the triangle on `side` of each crack edge (edges (2, k−1, 2) as in CrackLine),
    −1 where the mesh has none. Side 0's triangles hold the edge counter-clockwise in increasing s
    (left of the polyline), side 1's in decreasing s."""
    a, b = edges[side, :, 0], edges[side, :, 1]
    if side == 1:
        a, b = b, a
    return rb.half_edge_triangles(mesh.tris, a, b, len(mesh.rest))


def parse_crack_record(record: Any, where: str, scene: Scene, step: int, mesh: StepMesh) -> list[CrackLine]:
    """Validate a cracks JSON document against the scene and the step mesh (rest in m).

    Raises SceneError(f"{where}: ...") naming the first disagreement."""
    def bad(msg: str) -> SceneError:
        return SceneError(f"{where}: {msg}")

    if not isinstance(record, dict):
        raise bad("expected a JSON object")
    for key in ("step", "scene_digest", "sheet", "n_vertices", "cracks"):
        if key not in record:
            raise bad(f"missing key {key!r}")
    if record["step"] != step:
        raise bad(f"step = {record['step']!r}, expected {step}")
    if record["scene_digest"] != scene.stage_digest("simulate"):
        raise bad(f"simulated from another version of {scene.path} (scene_digest differs); rerun simulate")
    size = np.array([scene.sheet.width, scene.sheet.height])
    sheet = record["sheet"]
    if (not isinstance(sheet, list) or len(sheet) != 2
            or not np.allclose(np.asarray(sheet, dtype=float), size, rtol=1e-9, atol=0)):
        raise bad(f"sheet = {sheet!r}, expected [{size[0]:g}, {size[1]:g}] from the scene")
    n = len(mesh.rest)
    if record["n_vertices"] != n:
        raise bad(f"n_vertices = {record['n_vertices']!r}, but the step mesh has {n} vertices")
    if not isinstance(record["cracks"], list):
        raise bad("cracks must be a list")
    tol = TOL.rest_match * float(np.hypot(*size))
    lines: list[CrackLine] = []
    for c in record["cracks"]:
        try:
            cid = int(c["id"])
            s = np.asarray(c["s"], dtype=np.float64)
            rest = np.asarray(c["rest"], dtype=np.float64)
            sides_list = c["sides"]
            if (not isinstance(sides_list, list) or len(sides_list) != 2
                    or any(not isinstance(x, list) or len(x) != len(c["s"]) for x in sides_list)):
                lengths = [len(x) if isinstance(x, list) else "?" for x in sides_list] \
                    if isinstance(sides_list, list) else "?"
                raise bad(f"crack {c['id']}: sides must be two lists of {len(c['s'])} vertex indices "
                          f"(one per value of s), got lengths {lengths}")
            sides = np.asarray(sides_list)
            tips = tuple(bool(t) for t in c["tips"])
            edges = np.asarray(c["side_edges"]) if "side_edges" in c else None
        except SceneError:
            raise
        except (KeyError, TypeError, ValueError) as exc:
            raise bad(f"a crack record is malformed ({type(exc).__name__}: {exc})") from None
        name = f"crack {cid}"
        k = len(s)
        if s.ndim != 1 or k < 2 or not np.all(np.isfinite(s)) or np.any(np.diff(s) <= 0):
            raise bad(f"{name}: s must be ≥ 2 finite, strictly increasing arc lengths")
        if rest.shape != (k, 2):
            raise bad(f"{name}: {len(rest)} rest points for {k} values of s")
        if sides.shape != (2, k) or not np.issubdtype(sides.dtype, np.integer):
            raise bad(f"{name}: sides must be two lists of {k} integer vertex indices (one per value of s)")
        if len(tips) != 2:
            raise bad(f"{name}: tips must be two booleans")
        if edges is None:
            edges = np.stack([np.stack([sd[:-1], sd[1:]], axis=1) for sd in sides])
        if edges.shape != (2, k - 1, 2) or not np.issubdtype(edges.dtype, np.integer):
            raise bad(f"{name}: side_edges must be two lists of {k - 1} vertex pairs (one per crack edge)")
        for what, idx in (("sides", sides), ("side_edges", edges)):
            if idx.min() < 0 or idx.max() >= n:
                raise bad(f"{name}: {what} has vertex index {int(idx.max() if idx.max() >= n else idx.min())} "
                          f"outside the step mesh's 0..{n - 1}")
        off = max(np.linalg.norm(mesh.rest[sides] - rest[None], axis=2).max(),
                  np.linalg.norm(mesh.rest[edges[:, :, 0]] - rest[None, :-1], axis=2).max(),
                  np.linalg.norm(mesh.rest[edges[:, :, 1]] - rest[None, 1:], axis=2).max())
        if off > tol:
            raise bad(f"{name}: a side vertex lies {off:.3g} m from its crack point in rest space")
        ds = np.linalg.norm(np.diff(rest, axis=0), axis=1)
        if np.abs(np.diff(s) - ds).max() > tol:
            raise bad(f"{name}: arc lengths s disagree with the rest points by "
                      f"{np.abs(np.diff(s) - ds).max():.3g} m")
        edges = edges.astype(np.int64)
        for side in (0, 1):
            t = side_triangles(mesh, edges, side)
            if np.any(t < 0):
                i = int(np.flatnonzero(t < 0)[0])
                raise bad(f"{name}: edge {i} of side {side} is not an edge of a triangle on that side")
        if any(x.id == cid for x in lines):
            raise bad(f"{name}: listed twice")
        lines.append(CrackLine(id=cid, s=s, rest=rest, sides=sides.astype(np.int64), edges=edges, tips=tips))
    return lines


def read_step(scene: Scene, out_dir: str | Path, step: int) -> tuple[StepMesh, list[CrackLine]]:
    """Step `step`'s mesh (rest in m) and validated cracks from OUT/sim/ (SceneError on bad input)."""
    if not 0 <= step <= scene.simulation.steps:
        raise scene.error("[simulation].steps", f"step {step} is not one of the scene's steps 0..{scene.simulation.steps}")
    layout = Layout(out_dir)
    mesh_path, cracks_path = layout.step_mesh(step), layout.step_cracks(step)
    mesh = read_step_mesh(mesh_path)
    if not cracks_path.is_file():
        raise SceneError(f"{cracks_path}: no such step file (run `python -m pipeline simulate` first)")
    try:
        record = json.loads(cracks_path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise SceneError(f"{cracks_path}: not a readable JSON file ({exc})") from None
    mesh = _scaled(mesh, np.array([scene.sheet.width, scene.sheet.height]))
    return mesh, parse_crack_record(record, str(cracks_path), scene, step, mesh)
