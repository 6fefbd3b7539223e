"""Where a scene's loads act, for both mechanics: the nodes of every fixed point, grip and force
(snapped to the nearest node, every node within a radius, or every node in a box), and the
scene's pre-cut slits cut into the rest mesh before step 0.

Both mechanics call `cut_sheet` and then `resolve_loads` on the step-0 mesh, so a load means the
same nodes whatever the mechanics; each mechanics then adds its own checks (the paper's needs two
anchors, the shell none)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from pipeline.scene import Scene
from pipeline.sim import cracks as crk
from pipeline.sim.mesh import Mesh, nearest_node, signed_areas
from pipeline.sim.remesh import Breaking
from pipeline.tolerances import TOL


def lumped_areas(mesh: Mesh) -> np.ndarray:
    """(n,) a third of the rest areas of each node's triangles (m²)."""
    area = np.abs(signed_areas(mesh.rest, mesh.tris))
    return np.bincount(mesh.tris.ravel(), weights=np.repeat(area / 3.0, 3), minlength=mesh.n_nodes)


def load_nodes(mesh: Mesh, load) -> tuple[np.ndarray, np.ndarray, float]:
    """Nodes a load (FixedPoint, ForcePoint or GripPoint) acts on and their (k,) weights summing to
    1, and the distance (m) to the nearest node for the log (0 for a box).

    `at` with radius 0: the nearest node. A radius: every node within it (rest space) weighted by
    its lumped area, so a spread force is a mesh-independent traction (the nearest node if none is
    inside). A box: every node used by a triangle inside the rectangle or on its border, weighted
    by lumped area; empty: ValueError (the caller names the key)."""
    if load.box is not None:
        (x0, y0), (x1, y1) = load.box
        eps = TOL.same_point * float(np.hypot(*np.ptp(mesh.rest, axis=0)))
        r = mesh.rest
        inside = (r[:, 0] >= x0 - eps) & (r[:, 0] <= x1 + eps) & (r[:, 1] >= y0 - eps) & (r[:, 1] <= y1 + eps)
        used = np.zeros(mesh.n_nodes, dtype=bool)
        used[mesh.tris.ravel()] = True
        nodes = np.flatnonzero(inside & used)
        if len(nodes) == 0:
            raise ValueError(f"the box [[{x0:g}, {y0:g}], [{x1:g}, {y1:g}]] holds no node of the mesh; "
                             "expected a box around at least one node (enlarge it or refine the mesh)")
        w = lumped_areas(mesh)[nodes]
        return nodes.astype(np.int64), w / w.sum(), 0.0
    at, radius = load.at, load.radius
    i, dist = nearest_node(mesh.rest, at)
    if radius == 0.0:
        return np.array([i], dtype=np.int64), np.ones(1), dist
    d = np.hypot(mesh.rest[:, 0] - at[0], mesh.rest[:, 1] - at[1])
    nodes = np.flatnonzero(d <= radius)
    if len(nodes) == 0:
        return np.array([i], dtype=np.int64), np.ones(1), dist
    w = lumped_areas(mesh)[nodes]
    return nodes.astype(np.int64), w / w.sum(), dist


def snap_log(load, mesh: Mesh, nodes: np.ndarray, dist: float) -> str:
    """The log line saying where a load acts."""
    if load.box is not None:
        return f"{load.key}.box holds {len(nodes)} node(s)"
    if load.radius == 0.0:
        i = int(nodes[0])
        x, y = mesh.rest[i]
        return f"{load.key}.at snapped to node {i} at ({x:.6g}, {y:.6g}) m ({dist * 1e3:.3g} mm away)"
    return f"{load.key}.at acts on {len(nodes)} node(s) within {load.radius * 1e3:.3g} mm"


@dataclass(frozen=True, eq=False)
class LoadNodes:
    """The step-0 nodes of a scene's loads. fixed: (n,) bool; fixed_load: (n,) int64 the
    [[loads.fixed]] entry holding each node (−1: none); grip: (n,) int64 the [[loads.grip]] entry
    (−1: none; None without grips); force_nodes (k,) int64, forces (k, 3) N, force_load (k,) int64
    the [[loads.force]] entry of each force entry (a spread force is several)."""

    fixed: np.ndarray
    fixed_load: np.ndarray
    grip: np.ndarray | None
    force_nodes: np.ndarray
    forces: np.ndarray
    force_load: np.ndarray

    @property
    def anchored(self) -> np.ndarray:
        return self.fixed if self.grip is None else self.fixed | (self.grip >= 0)


def load_reactions(scene: Scene, support: np.ndarray, held: np.ndarray, fixed: np.ndarray, fixed_load: np.ndarray,
                   grip: np.ndarray | None, forces: np.ndarray, force_owner: np.ndarray) -> tuple[dict, ...]:
    """The step record's loads, for either mechanics: per [[loads.fixed]] and [[loads.grip]] entry
    the sum over its nodes (held pieces excluded) of `support` (n, 2 or 3), the force (N) the
    support exerts on the sheet; per [[loads.force]] entry the sum of the force entries (k, 2 or 3)
    it owns (`force_owner`), as applied this step. Reactions are 3-vectors (z = 0 for 2D input)."""
    out = []
    for i in range(len(scene.loads.fixed)):
        out.append(("fixed", i, support[(fixed_load == i) & fixed & ~held].sum(axis=0)))
    for i in range(len(scene.loads.grip)):
        out.append(("grip", i, support[(grip == i) & ~held].sum(axis=0)))
    for i in range(len(scene.loads.force)):
        out.append(("force", i, forces[force_owner == i].sum(axis=0)))
    return tuple({"kind": kind, "index": i, "reaction": [float(c) for c in r] + [0.0] * (3 - len(r))}
                 for kind, i, r in out)


def _nodes(scene: Scene, mesh: Mesh, load, log: Callable[[str], None]) -> tuple[np.ndarray, np.ndarray]:
    try:
        idx, w, dist = load_nodes(mesh, load)
    except ValueError as exc:
        raise scene.error(f"{load.key}.box", str(exc)) from None
    log(snap_log(load, mesh, idx, dist))
    return idx, w


def resolve_loads(scene: Scene, mesh: Mesh, log: Callable[[str], None], min_anchors: int) -> LoadNodes:
    """The nodes of every load of `scene` on the step-0 `mesh`; SceneError for loads that cannot be
    applied (a grip on a fixed node, a force on an anchor, fewer than `min_anchors` anchored nodes)."""
    n = mesh.n_nodes
    fixed = np.zeros(n, dtype=bool)
    fixed_load = np.full(n, -1, dtype=np.int64)
    for i, fp in enumerate(scene.loads.fixed):
        idx, _ = _nodes(scene, mesh, fp, log)
        fixed[idx] = True
        fixed_load[idx] = i
    if min_anchors and fixed.sum() < min_anchors and not scene.loads.grip:
        raise scene.error("[[loads.fixed]]", "all fixed points snap to the same node; expected at least 2 "
                          "distinct nodes to remove the sheet's rigid motion (move them apart or refine the mesh)")
    grip = None
    if scene.loads.grip:
        grip = np.full(n, -1, dtype=np.int64)
        for g, gp in enumerate(scene.loads.grip):
            idx, _ = _nodes(scene, mesh, gp, log)
            if (fixed[idx] | (grip[idx] >= 0)).any():
                where = f"{gp.key}.box" if gp.box is not None else f"{gp.key}.at"
                raise scene.error(where, f"acts on node {int(idx[0])}, which is already fixed or gripped; "
                                  "expected free nodes")
            grip[idx] = g
        if min_anchors and (fixed | (grip >= 0)).sum() < min_anchors:
            raise scene.error("[[loads.grip]]", "fixed points and grips snap to fewer than 2 distinct nodes; "
                              "expected at least 2 to remove the sheet's rigid motion")
    anchored = fixed if grip is None else fixed | (grip >= 0)
    nodes, forces, owner = [], [], []
    for j, fp in enumerate(scene.loads.force):
        idx, w = _nodes(scene, mesh, fp, log)
        if anchored[idx].any():
            what = "fixed" if fixed[idx].any() else "gripped"
            where = f"{fp.key}.box" if fp.box is not None else f"{fp.key}.at"
            raise scene.error(where, f"snaps to node {int(idx[anchored[idx]][0])}, which is {what}; "
                              f"expected a free node (a force on a {what} node does nothing)")
        nodes.extend(idx.tolist())
        spread = fp.radius != 0.0 or fp.box is not None
        forces.extend((w[:, None] * np.array(fp.force)).tolist() if spread else [fp.force])
        owner.extend([j] * len(idx))
    return LoadNodes(fixed=fixed, fixed_load=fixed_load, grip=grip,
                     force_nodes=np.array(nodes, dtype=np.int64),
                     forces=np.array(forces, dtype=np.float64).reshape(-1, 3),
                     force_load=np.array(owner, dtype=np.int64))


def cut_sheet(scene: Scene, mesh: Mesh) -> tuple[Mesh, tuple[crk.Crack, ...]]:
    """The step-0 mesh with the scene's [[sheet.cuts]] cut in (rest space, before any load is
    snapped) and their cracks (birth step 0). Each cut starts at the node nearest its first point
    and is advanced break by break, from its tip towards the next polyline point, until the tip
    passes the cut's last point (a tip within half an element of it, or beyond it along the last
    segment, counts)."""
    if not scene.sheet.cuts:
        return mesh, ()
    if not np.array_equal(mesh.pos, mesh.rest):
        raise ValueError("cut_sheet cuts the unloaded sheet (pos = rest)")
    bounds = ((0.0, 0.0), (scene.sheet.width, scene.sheet.height))
    breaking = Breaking(mesh, {})
    cracks: tuple[crk.Crack, ...] = ()
    area = np.abs(signed_areas(mesh.rest, mesh.tris))
    h = float(np.sqrt(2.0 * area.mean()))
    for cut in scene.sheet.cuts:
        pts = np.array(cut.points)
        node, _ = nearest_node(breaking.mesh.rest, tuple(pts[0]))
        target = 1
        for _ in range(100000):  # bounded: every pass cuts at least one element or stops
            m = breaking.mesh
            p = m.rest[node]
            # Aim at the next polyline point not yet passed: within half an element of it, or beyond it
            # along its segment (a tip on a jittered mesh can land past the point, and aiming back
            # would cut backwards).
            while target < len(pts) and (np.linalg.norm(pts[target] - p) < 0.5 * h
                                         or float((pts[target] - p) @ (pts[target] - pts[target - 1])) <= 0.0):
                target += 1
            if target >= len(pts):
                break
            d = pts[target] - p
            result = breaking.break_node(node, d / np.linalg.norm(d), bounds)
            if result is None:
                raise scene.error(cut.key, f"the cut cannot advance from node {node} at ({p[0]:.4g}, {p[1]:.4g}) m "
                                  "(a degenerate star or the sheet's edge); move or refine the cut")
            cracks, _ = crk.grow(cracks, breaking.mesh, result.cuts, 0)
            # The cut's far end towards the target is the new tip.
            ends = [c.end for c in result.cuts]
            node = max(ends, key=lambda e: float((breaking.mesh.rest[e] - p) @ d))
            if float((breaking.mesh.rest[node] - p) @ d) <= 0.0:
                raise scene.error(cut.key, "the cut does not advance along its polyline; refine the mesh")
    final, _ = breaking.finish()
    return final, cracks
