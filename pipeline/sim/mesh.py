"""The sheet's triangle mesh: an immutable bundle of arrays, its generators and topology queries.

Rest positions are sheet coordinates in metres (origin at the lower-left corner); current positions
move with the permanent displacement of every step. Duplicated nodes (crack sides) share the rest
position and the `origin` group of the node they were copied from. Operations return new meshes.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import Delaunay

from pipeline.sheetgrid import grid_shape
from pipeline.sim.rows import Rows, frozen  # noqa: F401 (frozen: hand a fresh array to a Mesh read-only)
from pipeline.tolerances import TOL


class Mesh:
    """A 2D triangle mesh (immutable: operations return new meshes).

    rest:   (n, 2) float64, rest positions (m).
    pos:    (n, 2) float64, current positions (m).
    tris:   (m, 3) int64, counter-clockwise vertex indices.
    origin: (n,) int64, rest-point group: copies of a duplicated node share the group of the original.

    The arrays are kept as persistent `Rows` (pipeline.sim.rows): a local edit (`edited`) copies what it
    changes, not the sheet, and the attributes above assemble read-only arrays once per mesh. The
    vertex → triangle incidence and the size of every origin group, which a break needs locally,
    are built once (vectorized) and then carried through the edits.
    """

    __slots__ = ("_rest", "_pos", "_tris", "_origin", "_topology")

    def __init__(self, rest, pos, tris, origin, topology: "Topology | None" = None):
        for name, value in (("_rest", rest), ("_pos", pos), ("_tris", tris), ("_origin", origin)):
            object.__setattr__(self, name, Rows.of(value))
        object.__setattr__(self, "_topology", topology)

    def __setattr__(self, name, value):
        raise AttributeError(f"Mesh is immutable (cannot set {name!r}); use with_() or edited()")

    rest = property(lambda self: self._rest.array(), doc="(n, 2) rest positions (m)")
    pos = property(lambda self: self._pos.array(), doc="(n, 2) current positions (m)")
    tris = property(lambda self: self._tris.array(), doc="(m, 3) counter-clockwise vertex indices")
    origin = property(lambda self: self._origin.array(), doc="(n,) rest-point group of every vertex")

    @property
    def n_nodes(self) -> int:
        return len(self._rest)

    @property
    def n_tris(self) -> int:
        return len(self._tris)

    def with_(self, **changes) -> "Mesh":
        """A copy with some arrays replaced (rest, pos, tris, origin); the topology is kept when
        neither tris nor origin change."""
        unknown = set(changes) - {"rest", "pos", "tris", "origin"}
        if unknown:
            raise TypeError(f"Mesh.with_: unknown array(s) {sorted(unknown)}")
        keep = self._topology if not ({"tris", "origin"} & set(changes)) else None
        parts = {"rest": self._rest, "pos": self._pos, "tris": self._tris, "origin": self._origin, **changes}
        return Mesh(parts["rest"], parts["pos"], parts["tris"], parts["origin"], keep)

    def assembled(self) -> "Mesh":
        """This mesh with its arrays assembled (the cost paid here, not at first use) and made the
        base of later edits."""
        return Mesh(self.rest, self.pos, self.tris, self.origin, self._topology)

    # local access, for remeshing ------------------------------------------------------------------
    def rest_of(self, v: int) -> np.ndarray:
        return self._rest.row(v)

    def pos_of(self, v: int) -> np.ndarray:
        return self._pos.row(v)

    def origin_of(self, v: int) -> int:
        return int(self._origin.row(v))

    def triangle(self, t: int) -> np.ndarray:
        return self._tris.row(t)

    def topology(self) -> "Topology":
        """Vertex → triangle incidence and origin group sizes (built on first use)."""
        if self._topology is None:
            object.__setattr__(self, "_topology", Topology.build(self.tris, self.origin, self.n_nodes))
        return self._topology

    def triangles_at(self, v: int) -> list[int]:
        """The triangles holding vertex v, in increasing order."""
        return self.topology().triangles_at(v)

    def group_size(self, g: int) -> int:
        """How many vertices have origin group g."""
        return int(self.topology().group_size.row(g))

    def edited(self, tri_rows: np.ndarray, new_tris: np.ndarray, added_tris: np.ndarray, added_rest: np.ndarray,
               added_pos: np.ndarray, added_origin: np.ndarray) -> "Mesh":
        """The mesh with triangles `tri_rows` (k,) replaced by (k, 3) `new_tris`, (a, 3) `added_tris`
        appended, and vertices appended with their rest and current positions and origin groups;
        costs what it changes (plus the topology update)."""
        tris = self._tris.with_rows(tri_rows, new_tris).appended(added_tris)
        topology = None
        if self._topology is not None:
            old = self._tris.take(tri_rows)
            topology = self._topology.edited(tri_rows, old, np.asarray(new_tris).reshape(-1, 3),
                                             np.arange(self.n_tris, len(tris)), np.asarray(added_tris).reshape(-1, 3),
                                             self.n_nodes, np.asarray(added_origin, dtype=np.int64))
        return Mesh(self._rest.appended(added_rest), self._pos.appended(added_pos), tris,
                    self._origin.appended(np.asarray(added_origin, dtype=np.int64)), topology)


class Topology:
    """Incidence of a mesh: `incident` (n, K) triangle indices per vertex (−1 padded, any order) and
    `group_size` (n,) vertices per origin group, both persistent `Rows`."""

    __slots__ = ("incident", "group_size", "width")

    def __init__(self, incident: Rows, group_size: Rows, width: int):
        self.incident, self.group_size, self.width = incident, group_size, width

    @classmethod
    def build(cls, tris: np.ndarray, origin: np.ndarray, n_nodes: int, width: int = 0) -> "Topology":
        flat = tris.ravel()
        count = np.bincount(flat, minlength=n_nodes)
        K = max(width, 12, int(count.max(initial=0)) + 4)  # spare slots for the valence a break adds
        order = np.argsort(flat, kind="stable")
        start = np.concatenate([[0], np.cumsum(count)[:-1]])
        slot = np.arange(len(flat)) - start[flat[order]]
        table = np.full((n_nodes, K), -1, dtype=np.int64)
        table[flat[order], slot] = order // 3
        return cls(Rows.of(table), Rows.of(np.bincount(origin, minlength=n_nodes).astype(np.int64)), K)

    def triangles_at(self, v: int) -> list[int]:
        row = self.incident.row(v)
        return sorted(int(t) for t in row[row >= 0])

    def edited(self, rows: np.ndarray, old: np.ndarray, new: np.ndarray, added_rows: np.ndarray,
               added: np.ndarray, n_old: int, added_origin: np.ndarray) -> "Topology | None":
        """The topology after `Mesh.edited`: triangles `rows` changed from `old` to `new` corners,
        `added_rows` appended with corners `added`, vertices n_old… appended with `added_origin`;
        None when a vertex outgrew its K slots (the mesh then rebuilds its topology when asked)."""
        lists: dict[int, list[int]] = {}
        n_new = n_old + len(added_origin)

        def entry(v: int) -> list[int]:
            if v not in lists:
                lists[v] = [int(t) for t in self.incident.row(v) if t >= 0] if v < n_old else []
            return lists[v]

        for t, before, after in zip(rows.tolist(), old.tolist(), new.tolist()):  # the edit's few triangles
            for v in set(before) - set(after):
                entry(v).remove(t)
            for v in set(after) - set(before):
                entry(v).append(t)
        for t, corners in zip(added_rows.tolist(), added.tolist()):
            for v in corners:
                entry(v).append(t)
        K = self.width
        if max((len(x) for x in lists.values()), default=0) > K:
            return None
        old_v = sorted(v for v in lists if v < n_old)
        table = np.full((len(old_v), K), -1, dtype=np.int64)
        for i, v in enumerate(old_v):
            table[i, :len(lists[v])] = lists[v]
        new_rows = np.full((n_new - n_old, K), -1, dtype=np.int64)
        for v in range(n_old, n_new):
            ts = lists.get(v, [])
            new_rows[v - n_old, :len(ts)] = ts
        incident = self.incident.with_rows(old_v, table).appended(new_rows)
        # group sizes: a copy joins its original's group, any other new vertex starts its own
        size = self.group_size.appended(np.zeros(n_new - n_old, dtype=np.int64))
        groups, counts = np.unique(added_origin, return_counts=True)
        size = size.with_rows(groups, size.take(groups) + counts)
        return Topology(incident, size, K)


def make_mesh(points: np.ndarray, tris: np.ndarray) -> Mesh:
    """An unloaded mesh (current = rest) from (n, 2) points and (m, 3) triangles, oriented CCW."""
    points = np.asarray(points, dtype=np.float64)
    tris = np.asarray(tris, dtype=np.int64)
    area = signed_areas(points, tris)
    tris = np.where((area < 0)[:, None], tris[:, [0, 2, 1]], tris)
    return Mesh(rest=points.copy(), pos=points.copy(), tris=tris, origin=np.arange(len(points), dtype=np.int64))


def _grid_points(width: float, height: float, nx: int, ny: int) -> np.ndarray:
    xs = np.linspace(0.0, width, nx + 1)
    ys = np.linspace(0.0, height, ny + 1)
    X, Y = np.meshgrid(xs, ys, indexing="xy")
    return np.column_stack([X.ravel(), Y.ravel()])


def grid_mesh(width: float, height: float, resolution: int) -> Mesh:
    """Square cells with alternating diagonals (a union-jack pattern, no preferred direction)."""
    nx, ny = grid_shape(width, height, resolution)
    points = _grid_points(width, height, nx, ny)
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="xy")
    i, j = i.ravel(), j.ravel()
    v00 = j * (nx + 1) + i
    v10, v01, v11 = v00 + 1, v00 + nx + 1, v00 + nx + 2
    flip = (i + j) % 2 == 1
    t1 = np.where(flip[:, None], np.column_stack([v00, v10, v01]), np.column_stack([v00, v10, v11]))
    t2 = np.where(flip[:, None], np.column_stack([v10, v11, v01]), np.column_stack([v00, v11, v01]))
    return make_mesh(points, np.concatenate([t1, t2]))


def jittered_mesh(width: float, height: float, resolution: int, jitter: float,
                  rng: np.random.Generator) -> Mesh:
    """Delaunay triangulation of grid points moved by up to `jitter` cells (boundary points slide
    along their edge only, corners stay), so cracks do not follow grid lines."""
    nx, ny = grid_shape(width, height, resolution)
    points = _grid_points(width, height, nx, ny)
    h = np.array([width / nx, height / ny])
    offset = rng.uniform(-jitter, jitter, size=points.shape) * h
    on_x = np.isclose(points[:, 0], 0.0) | np.isclose(points[:, 0], width)
    on_y = np.isclose(points[:, 1], 0.0) | np.isclose(points[:, 1], height)
    offset[on_x, 0] = 0.0
    offset[on_y, 1] = 0.0
    points = points + offset
    tri = Delaunay(points, qhull_options="Qbb Qc Qz Q12")
    tris = tri.simplices.astype(np.int64)
    area = np.abs(signed_areas(points, tris))
    tris = tris[area > TOL.min_area_fraction * area.mean()]
    return make_mesh(points, tris)


def signed_areas(points: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """(m,) signed triangle areas (positive for counter-clockwise) of (n, 2) points."""
    p0, p1, p2 = points[tris[:, 0]], points[tris[:, 1]], points[tris[:, 2]]
    e1, e2 = p1 - p0, p2 - p0
    return 0.5 * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])


def half_edges(tris: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(3m, 2) directed edges (a, b) in triangle order, and (3m,) owning triangle index."""
    he = np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]])
    owner = np.tile(np.arange(len(tris)), 3)
    return he, owner


def boundary_half_edges(tris: np.ndarray) -> np.ndarray:
    """(k, 2) directed half-edges with no opposite half-edge: the mesh boundary, cracks included."""
    he, _ = half_edges(tris)
    n = int(tris.max()) + 1 if len(tris) else 0
    key = he[:, 0] * n + he[:, 1]
    rev = he[:, 1] * n + he[:, 0]
    return he[~np.isin(key, rev)]


def components(n_nodes: int, tris: np.ndarray) -> tuple[int, np.ndarray]:
    """Connected components through shared triangles: (count, (n,) label per node)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    a = np.concatenate([tris[:, 0], tris[:, 1], tris[:, 2]])
    b = np.concatenate([tris[:, 1], tris[:, 2], tris[:, 0]])
    g = coo_matrix((np.ones(len(a)), (a, b)), shape=(n_nodes, n_nodes))
    return connected_components(g, directed=False)


def nearest_node(points: np.ndarray, at: tuple[float, float]) -> tuple[int, float]:
    """Index of the node of (n, 2) `points` nearest `at` and its distance (ties: lowest index)."""
    d = np.hypot(points[:, 0] - at[0], points[:, 1] - at[1])
    i = int(np.argmin(d))
    return i, float(d[i])


def mesh_problems(mesh: Mesh, min_area: float | None = None) -> list[str]:
    """What is wrong with `mesh` (empty if valid): triangles not positively oriented or below
    `min_area` (m², default TOL.min_area_fraction × mean rest area) in rest or current
    configuration, edges in more than two triangles, unused vertices, bad indices, non-finite
    positions, copies of one rest point with different rest coordinates."""
    problems = []
    n, t = mesh.n_nodes, mesh.tris
    if t.size and (t.min() < 0 or t.max() >= n):
        return [f"triangle indices outside [0, {n})"]
    if not (np.isfinite(mesh.rest).all() and np.isfinite(mesh.pos).all()):
        problems.append("non-finite vertex positions")
    rest_area = signed_areas(mesh.rest, t)
    if min_area is None:
        min_area = TOL.min_area_fraction * float(np.abs(rest_area).mean())
    for name, pts in (("rest", mesh.rest), ("current", mesh.pos)):
        bad = np.flatnonzero(signed_areas(pts, t) <= min_area)
        if len(bad):
            problems.append(f"{len(bad)} triangle(s) inverted or degenerate in {name} configuration, e.g. {bad[:5].tolist()}")
    edges = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    if (counts > 2).any():
        problems.append(f"{int((counts > 2).sum())} edge(s) in more than two triangles")
    he, _ = half_edges(t)
    _, hcounts = np.unique(he, axis=0, return_counts=True)
    if (hcounts > 1).any():
        problems.append(f"{int((hcounts > 1).sum())} directed edge(s) used twice (inconsistent orientation)")
    used = np.zeros(n, dtype=bool)
    used[t.ravel()] = True
    if not used.all():
        problems.append(f"{int((~used).sum())} unused vertex/vertices, e.g. {np.flatnonzero(~used)[:5].tolist()}")
    if not np.array_equal(mesh.rest[mesh.origin], mesh.rest):
        problems.append("vertex copies whose rest position differs from their origin's")
    return problems
