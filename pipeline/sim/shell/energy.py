"""Elastic energy of the shell (membrane + bending) for one sheet topology: its value, exact gradient
and sparse Hessian, optionally made positive semi-definite for Newton, assembled deterministically.

Dofs. q = [x.ravel(), φ] of length 3n + e: the current positions x (n, 3) m in the order
x0, y0, z0, x1, … and one edge dof φ_e (rad) per edge of `ShellTopology.edges` (the rotation of the
edge's director away from the mean of its faces' normals; pipeline.sim.shell.bending). The edge dof
of a clamped edge does not enter the energy (its row and column are zero): the solver fixes it,
with the clamped vertices (`ShellEnergy.clamped_edge_dofs`).

Element. Every face owns one 21-dof element (its corners, the vertices across its edges, its three
edge dofs; `bending.local_dofs`): the membrane (`membrane.membrane_terms`, on the corners) plus the
bending (A ½ κᵀ D_b κ, D_b = t³/12 · D). The Hessian is the sum of the element Hessians, scattered
into CSR by a pattern computed once per topology (`ScatterPattern`): each call then sums in one
fixed order (`np.bincount`'s, which the compiled scatters repeat, the face and edge parts formed as
they are added: `kernels.scatter_reduced`), so the same q gives the same bytes.

PSD projection (project=True, for Newton): Gauss–Newton for the bending term, ∇IIᵀ Q ∇II (PSD by
construction: Q = A Mᵀ D_b M is PSD), plus the membrane's 9 × 9 element Hessian with its negative
eigenvalues clamped to zero (batched `np.linalg.eigh`). The alternative, per-face eigenvalue
clamping of the whole 21 × 21 element Hessian, is project="eigen". Measured on this project's
2-core machine (`python -m tests.sim.shell.bench_shell`), evaluate(order=2):
    10k triangles: exact 0.23 s, Gauss–Newton 0.24 s, eigen 0.61 s;
    100k triangles: exact 6.8 s, Gauss–Newton 9.0 s, eigen 15.5 s;
and a line-searched static Newton solve of the clamped cantilever (16 cells, 2 % of gravity) took
77 iterations with Gauss–Newton against 76 with eigen clamping (57 exact). Same iterations at 40 %
of the cost: Gauss–Newton is the default. Both are exact at a stress-free flat state.
Gauss–Newton drops the bending curvature term Σ_i (Q II)_i ∇²II_i, which matters at large moments
(folds): use "eigen" there if Newton stalls.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import Callable

import numpy as np
import scipy.sparse as sp

from pipeline.sim.fem import shape_gradients
from pipeline.sim.solver import diagonal_positions
from pipeline.sim.shell import bending, kernels
from pipeline.sim.shell.membrane import membrane_terms, second_piola, strain
from pipeline.geometry import vertex_normals
from pipeline.sim.shell.topology import ShellTopology, carry_edge_dofs, shell_topology

__all__ = ["Evaluation", "ShellEnergy", "ScatterPattern", "assemble", "vertex_normals", "carry_edge_dofs",
           "project_psd"]

PROJECTIONS = ("eigen", "gauss-newton")
TERMS = ("membrane", "bending")


@dataclass(frozen=True, eq=False)
class Evaluation:
    """value: J, total elastic energy; parts: {"membrane": J, "bending": J}; grad: (3n + e,) J per
    dof (J/m for positions, J/rad for edge dofs) or None; hess: (3n + e, 3n + e) CSR, symmetric,
    PSD-projected when asked, or None."""

    value: float
    parts: dict
    grad: np.ndarray | None
    hess: sp.csr_matrix | None
    # with evaluate(..., fallback=True) and the exact Hessian: a function giving the Gauss–Newton
    # projected Hessian (project=True) of the same q from this evaluation's element pass
    projected: Callable[[], sp.csr_matrix] | None = None


@dataclass(frozen=True, eq=False)
class FacePart:
    """The face part of a Hessian, not formed: Uᵀ (K U) per face over its 21 local dofs, plus `base`
    (m, 9, 9) on the corners' block (`reduced_hessian`; U (m, 6, 21), K (m, 6, 6)). The compiled
    scatter forms each face's matrix as it adds it in (`kernels.scatter_reduced`)."""

    U: np.ndarray
    K: np.ndarray
    base: np.ndarray

    def array(self) -> np.ndarray:
        """(m, 21, 21)."""
        return reduced_hessian(self.U, self.K, self.base)


@dataclass(frozen=True, eq=False)
class EdgePart:
    """The edge part of a Hessian, not formed: weights[e] × ∇²ψ_e (`psi_hessian` (e, 12, 12) over the
    edge stencils), the clamped interior edges `ic` (k,) taking `ic_hessian` (k, 12, 12) instead."""

    weights: np.ndarray
    psi_hessian: np.ndarray
    ic: np.ndarray
    ic_hessian: np.ndarray

    def array(self) -> np.ndarray:
        """(e, 12, 12)."""
        He = self.weights[:, None, None] * self.psi_hessian
        if len(self.ic):
            He[self.ic] = self.ic_hessian
        return He


class ScatterPattern:
    """The CSR structure of the sum of (m, d, d) element matrices at (m, d) global dofs, and the
    position of every element entry in its data array, computed once (a sort of vertex/edge node
    pairs, d²/9 smaller than sorting the dof pairs). `assemble(Ke)` is one bincount.

    Nodes: a vertex v (3 dofs 3v…3v+2) or an edge e (1 dof 3n + e); `local_nodes` (d,) and
    `local_comps` (d,) say which node slot and component every local dof is."""

    def __init__(self, node_ids: np.ndarray, local_nodes: np.ndarray, local_comps: np.ndarray, n_vertices: int,
                 n_dofs: int):
        m, k = node_ids.shape
        n_nodes = n_dofs - 2 * n_vertices
        keys = (node_ids[:, :, None] * n_nodes + node_ids[:, None, :]).ravel()
        ukeys, inv = np.unique(keys, return_inverse=True)
        inv = inv.reshape(m, k, k)
        R, C = ukeys // n_nodes, ukeys % n_nodes
        size = np.where(np.arange(n_nodes) < n_vertices, 3, 1)
        first = np.where(np.arange(n_nodes) < n_vertices, 3 * np.arange(n_nodes), n_vertices * 2 + np.arange(n_nodes))
        sC, sR = size[C], size[R]
        G = np.cumsum(sC) - sC  # exclusive prefix of column dofs over all pairs
        row_start = np.searchsorted(R, np.arange(n_nodes))  # first pair of every node row
        row_end = np.searchsorted(R, np.arange(n_nodes), side="right")
        has = row_end > row_start
        row_len = np.zeros(n_nodes, dtype=np.int64)
        last = np.maximum(row_end - 1, 0)
        row_len[has] = (G[last] + sC[last] - G[np.minimum(row_start, len(G) - 1)])[has]
        colprefix = G - G[np.minimum(row_start, len(G) - 1)][R]
        node_of_dof = np.concatenate([np.repeat(np.arange(n_vertices), 3), np.arange(n_vertices, n_nodes)])
        indptr = np.concatenate([[0], np.cumsum(row_len[node_of_dof])]).astype(np.int64)
        nnz = int(indptr[-1])
        indices = np.empty(nnz, dtype=np.int64)
        for a in range(3):
            for b in range(3):
                ok = (sR > a) & (sC > b)
                pos = indptr[first[R[ok]] + a] + colprefix[ok] + b
                indices[pos] = first[C[ok]] + b
        gdofs = first[node_ids[:, local_nodes]] + local_comps  # (m, d)
        pair = inv[:, local_nodes[:, None], local_nodes[None, :]]  # (m, d, d)
        itype = np.int32 if nnz < 2**31 - 1 else np.int64
        # C order: astype keeps the sum's strides, and a strided array is copied by every ravel
        self.positions = np.ascontiguousarray(
            (indptr[gdofs][:, :, None] + colprefix[pair] + local_comps[None, None, :]).astype(itype))
        self.indptr, self.indices, self.nnz, self.n_dofs = indptr, indices, nnz, n_dofs
        self.dofs = gdofs
        self._diagonal = None

    @property
    def diagonal(self) -> np.ndarray:
        """(n_dofs,) the data positions of the diagonal entries (every dof is in an element, so each
        is stored; found on first use)."""
        if self._diagonal is None:
            self._diagonal = diagonal_positions(self.indptr, self.indices)
            if self._diagonal is None:
                raise ValueError("ScatterPattern: a dof's diagonal entry is not stored")
        return self._diagonal

    def assemble(self, Ke: np.ndarray, extra: tuple | None = None) -> sp.csr_matrix:
        """CSR sum of (m, d, d) element matrices, plus `extra` = (matrices, their data positions) when
        given (summed in a fixed order: deterministic)."""
        if kernels.AVAILABLE:
            empty_i, empty_f = np.zeros(0, self.positions.dtype), np.zeros(0)
            data = kernels.scatter(self.nnz, self.positions.ravel(), np.ravel(Ke),
                                   empty_i if extra is None else extra[1].ravel(),
                                   empty_f if extra is None else np.ravel(extra[0]), extra is not None)
        else:
            data = np.bincount(self.positions.ravel(), weights=Ke.ravel(), minlength=self.nnz)
            if extra is not None:
                data += np.bincount(extra[1].ravel(), weights=extra[0].ravel(), minlength=self.nnz)
        return self.matrix(data)

    def matrix(self, data: np.ndarray) -> sp.csr_matrix:
        """The CSR matrix of this pattern with `data` (nnz,) (its index arrays copied)."""
        return sp.csr_matrix((data, self.indices.copy(), self.indptr.copy()), shape=(self.n_dofs, self.n_dofs))


def assemble(n_dofs: int, Ke: np.ndarray, dofs: np.ndarray) -> sp.csr_matrix:
    """Sum element matrices (k, d, d) at dof indices (k, d) into an (n_dofs, n_dofs) CSR matrix
    (COO → CSR, duplicates summed in scipy's fixed order; pipeline.sim.fem.assemble)."""
    d = dofs.shape[1]
    rows = np.repeat(dofs, d, axis=1).ravel()
    cols = np.tile(dofs, (1, d)).ravel()
    return sp.coo_matrix((Ke.ravel(), (rows, cols)), shape=(n_dofs, n_dofs)).tocsr()


def project_psd(H: np.ndarray) -> np.ndarray:
    """(k, d, d) symmetric matrices with their negative eigenvalues set to zero (batched eigh)."""
    w, V = np.linalg.eigh(0.5 * (H + np.transpose(H, (0, 2, 1))))
    if np.all(w >= 0.0):
        return H
    return (V * np.maximum(w, 0.0)[:, None, :]) @ np.transpose(V, (0, 2, 1))


class ShellEnergy:
    """Elastic energy of one sheet topology. Dofs q = [x.ravel() (3n: x0,y0,z0,x1,...), edge dofs (e,)].

    rest: (n, 2) m rest positions; tris: (m, 3) int64 counter-clockwise in rest space; D: (m, 3, 3)
    (or (3, 3)) Pa plane-stress law mapping [E11, E22, 2E12] to [S11, S22, S12] in the sheet frame
    (orthotropy and formation factor included); thickness: m, scalar or (m,);
    clamped_edges: (e,) bool edges whose director is held at `clamp_directors` (e, 3) (world-fixed;
    default +z, the rest normal of the flat sheet lifted to z = 0), or None: boundary edges (a
    clamped sheet edge) or interior ones (the border and inside of a box or radius clamp).
    """

    def __init__(self, rest, tris, D, thickness, clamped_edges=None, clamp_directors=None):
        rest = np.asarray(rest, dtype=np.float64)
        tris = np.asarray(tris, dtype=np.int64)
        m, n = len(tris), len(rest)
        D = np.broadcast_to(np.asarray(D, dtype=np.float64), (m, 3, 3))
        t = np.broadcast_to(np.asarray(thickness, dtype=np.float64), (m,))
        self.rest, self.tris, self.D, self.thickness = rest, tris, D, t
        self.topology: ShellTopology = shell_topology(tris, n)
        e = self.topology.n_edges
        self.n_vertices, self.n_edges = n, e
        self.n_dofs = 3 * n + e
        self.grad, area = shape_gradients(rest, tris)
        if np.any(area <= 0.0):
            raise ValueError(f"ShellEnergy: {int(np.sum(area <= 0))} triangle(s) with non-positive rest area "
                             "(expected counter-clockwise triangles)")
        self.area = area
        if clamped_edges is None:
            clamped = np.zeros(e, dtype=bool)
        else:
            clamped = np.asarray(clamped_edges, dtype=bool)
            if clamped.shape != (e,):
                raise ValueError(f"ShellEnergy: clamped_edges has shape {clamped.shape}, expected ({e},)")
        self.clamped = clamped
        if clamp_directors is None:
            directors = np.zeros((e, 3))
            directors[:, 2] = 1.0
        else:
            directors = np.broadcast_to(np.asarray(clamp_directors, dtype=np.float64), (e, 3))
        self.directors = directors
        self.M = bending.curvature_matrix(self.grad)  # κ = M II
        self.Db = (t**3 / 12.0)[:, None, None] * D
        self.Q = area[:, None, None] * np.transpose(self.M, (0, 2, 1)) @ self.Db @ self.M
        self.dofs = bending.local_dofs(tris, self.topology)
        self._pattern: ScatterPattern | None = None
        self._edge_pos: np.ndarray | None = None

    # -- dofs ----------------------------------------------------------------------------------------
    @property
    def clamped_edge_dofs(self) -> np.ndarray:
        """(k,) int64 dof indices of the clamped edges' φ (not in the energy: fix them)."""
        return 3 * self.n_vertices + np.flatnonzero(self.clamped)

    def split(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(x (n, 3), φ (e,)) views of q."""
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (self.n_dofs,):
            raise ValueError(f"ShellEnergy: q has shape {q.shape}, expected ({self.n_dofs},)")
        return q[:3 * self.n_vertices].reshape(self.n_vertices, 3), q[3 * self.n_vertices:]

    def initial_dofs(self, x: np.ndarray, relax: bool = True) -> np.ndarray:
        """q for (n, 3) positions x: edge dofs 0 (exact for a flat sheet), then, with `relax`, the
        edge dofs that minimize the bending energy at fixed x (Newton on φ)."""
        x = np.asarray(x, dtype=np.float64)
        q = np.concatenate([x.ravel(), np.zeros(self.n_edges)])
        return self.relax_edge_dofs(q) if relax else q

    def relax_edge_dofs(self, q: np.ndarray, iterations: int = 20, rtol: float = 1e-10) -> np.ndarray:
        """q with its free edge dofs at the minimum of the energy at fixed positions (Newton steps
        on the edge block with the Gauss–Newton Hessian, halving while the energy rises)."""
        q = np.array(q, dtype=np.float64)
        k = 3 * self.n_vertices
        free = np.ones(self.n_edges, dtype=bool)
        free[self.clamped] = False
        idx = k + np.flatnonzero(free)
        if not len(idx):
            return q
        ev = self.evaluate(q, order=2, project="gauss-newton", terms=("bending",))
        g0 = np.linalg.norm(ev.grad[idx])
        for _ in range(iterations):
            g = ev.grad[idx]
            if not np.linalg.norm(g) > rtol * max(g0, 1e-300):
                break
            H = ev.hess[idx][:, idx].tocsc()
            H = H + sp.identity(len(idx), format="csc") * (1e-12 * abs(H.diagonal()).max() + 1e-300)
            step = sp.linalg.spsolve(H, -g)
            tau = 1.0
            while tau > 1e-6:
                trial = q.copy()
                trial[idx] += tau * step
                et = self.evaluate(trial, order=0, terms=("bending",))
                if et.value <= ev.value:
                    break
                tau *= 0.5
            q = trial
            ev = self.evaluate(q, order=2, project="gauss-newton", terms=("bending",))
        return q

    # -- energy --------------------------------------------------------------------------------------
    def pattern(self) -> ScatterPattern:
        """The cached scatter pattern of the element Hessians (built on first use)."""
        if self._pattern is None:
            top = self.topology
            across = np.where(top.opposite >= 0, top.opposite, self.tris)
            nodes = np.concatenate([self.tris, across, self.n_vertices + top.face_edges], axis=1)  # (m, 9)
            local_nodes = np.concatenate([np.repeat(np.arange(6), 3), np.arange(6, 9)])
            local_comps = np.concatenate([np.tile(np.arange(3), 6), np.zeros(3, np.int64)])
            self._pattern = ScatterPattern(nodes, local_nodes, local_comps, self.n_vertices, self.n_dofs)
        return self._pattern

    def prepare(self) -> "ShellEnergy":
        """Builds what the Hessian's assembly builds on first use (the scatter pattern, its diagonal,
        the edge stencils' positions: 0.4 s at 10k triangles), so that forked workers
        (pipeline.sim.shell.workers) inherit them instead of each building its own; returns self."""
        self.pattern().diagonal
        self._edge_positions()
        return self

    def _edge_positions(self) -> np.ndarray:
        """(e, 12, 12) data positions of the edge stencils' ψ Hessians (cached with the pattern): each
        edge's four vertices (bending.edge_stencil) are among the six of a face beside it (its corners
        and the vertices across its edges), so they are gathered from that face's positions."""
        if self._edge_pos is None:
            top = self.topology
            face = np.where(top.edge_faces[:, 0] >= 0, top.edge_faces[:, 0], top.edge_faces[:, 1])
            across = np.where(top.opposite >= 0, top.opposite, self.tris)
            six = np.concatenate([self.tris, across], axis=1)[face]  # (e, 6): the face's vertex slots
            hit = six[:, None, :] == bending.edge_stencil(top)[:, :, None]  # (e, 4, 6)
            if not hit.any(axis=2).all():
                raise ValueError("ShellEnergy: an edge stencil's vertex is not in its face's stencil")
            local = (3 * hit.argmax(axis=2)[:, :, None] + np.arange(3)).reshape(len(face), 12)
            self._edge_pos = self.pattern().positions[face[:, None, None], local[:, :, None], local[:, None, :]]
        return self._edge_pos

    def element_terms(self, q: np.ndarray, order: int = 2, project: bool | str = True,
                      terms: tuple = TERMS, fallback: bool = False, stress: np.ndarray | None = None):
        """Per face: membrane energy (m,), bending energy (m,), gradient (m, 21) over `self.dofs`
        and the Hessian as (face part over `self.dofs`, edge part over the edge stencils
        `bending.edge_stencil` or None) (None above `order`), each a `FacePart` and an `EdgePart`
        (project="eigen": a formed (m, 21, 21) array and None); see `evaluate` for
        `project`, `terms`. With `fallback` (order 2, project=False) a fifth item: a function
        giving the Gauss–Newton Hessian (project=True) as the same pair, from this pass's
        intermediates (the same operations on the same numbers: bit for bit). stress: (m, 3) Pa, the
        membrane stress of the Hessian's geometric stiffness (`membrane.membrane_terms`; None: the
        stress at q)."""
        x, phi = self.split(q)
        unknown = set(terms) - set(TERMS)
        if unknown:
            raise ValueError(f"ShellEnergy: unknown term(s) {sorted(unknown)}, expected some of {TERMS}")
        Em, gm, Hm = membrane_terms(x, self.tris, self.grad, self.area, self.thickness, self.D, order, stress)
        if "membrane" not in terms:
            Em, gm, Hm = 0.0 * Em, None if gm is None else 0.0 * gm, None if Hm is None else 0.0 * Hm
        sff = bending.FaceSFF(x, phi, self.tris, self.topology, self.clamped, self.directors, order)
        Q = self.Q if "bending" in terms else 0.0 * self.Q
        II = sff.II
        w = np.einsum("mij,mj->mi", Q, II)  # ∂E_b/∂II
        Eb = 0.5 * np.einsum("mi,mi->m", II, w)
        if order < 1:
            return Em, Eb, None, None
        g = np.einsum("mi,mij->mj", w, sff.gradient())
        g[:, :9] += gm
        if order < 2:
            return Em, Eb, g, None
        mode = _projection(project)
        if fallback and mode != "none":
            raise ValueError("ShellEnergy: fallback=True goes with the exact Hessian (project=False)")
        K = np.transpose(sff.L, (0, 2, 1)) @ Q @ sff.L  # (m, 6, 6): ∇IIᵀ Q ∇II = Uᵀ K U (Gauss–Newton, PSD)
        gauss_newton = partial(_gauss_newton_pair, K.copy(), Hm, sff.U) if fallback else None
        if mode != "gauss-newton":
            K += sff.rank_coefficients(w)
        He = None
        if mode == "gauss-newton":
            Hm = project_psd(Hm)
        else:
            Hm = sff.plus_altitude_part(Hm, w)
            b = sff.angle_weights(w)
            if mode == "eigen":
                H = np.transpose(sff.U, (0, 2, 1)) @ (K @ sff.U)
                H += sff.angle_part_embedded(b)
                H[:, :9, :9] += Hm
                return Em, Eb, g, (project_psd(H), None)
            # once per edge: Σ over its faces of b, times the edge's ψ Hessian
            be = np.bincount(self.topology.face_edges.ravel(), weights=b.ravel(), minlength=self.n_edges)
            ic = sff.clamped_interior
            Hic = np.zeros((0, 12, 12))
            if len(ic):  # each side's face has its own clamp angle: Σ_s b_s ∇²ψ_s
                fe, side, bf = self.topology.face_edges.ravel(), self.topology.face_side.ravel(), b.ravel()
                b0, b1 = (np.bincount(fe[side == s], weights=bf[side == s], minlength=self.n_edges)[ic]
                          for s in (0, 1))
                Hic = sff.clamped_interior_hessian
                Hic = b0[:, None, None] * Hic[:, 0] + b1[:, None, None] * Hic[:, 1]
            He = EdgePart(be, sff.psi_hessian, ic, Hic)
        H = FacePart(sff.U, K, Hm)
        if fallback:
            return Em, Eb, g, (H, He), gauss_newton
        return Em, Eb, g, (H, He)

    def evaluate(self, q, order: int = 2, project: bool | str = True, terms: tuple = TERMS,
                 fallback: bool = False, stress: np.ndarray | None = None) -> Evaluation:
        """Energy (J) at q, with its gradient (order ≥ 1) and sparse Hessian (order 2). project:
        False (exact Hessian), True or "gauss-newton" (Gauss–Newton bending, clamped membrane),
        "eigen" (per-face eigenvalue clamping of the whole element);
        terms: the energies included, a subset of ("membrane", "bending") (an excluded one counts 0);
        fallback (order 2, project=False): also keep `Evaluation.projected`, the Gauss–Newton Hessian
        from the same element pass (Newton's fallback where the exact one is indefinite: it saves
        the kinematics, the membrane and the second fundamental form of a second pass); stress: (m, 3)
        Pa, the membrane stress of the Hessian's geometric stiffness (None: the stress at q, the
        exact Hessian; Newton's mixed first iteration gives the substep's start stress)."""
        out = self.element_terms(q, order, project, terms, fallback=fallback and order >= 2, stress=stress)
        Em, Eb, g, H = out[:4]
        parts = {"membrane": float(np.sum(Em)), "bending": float(np.sum(Eb))}
        grad = None
        if g is not None:
            grad = np.bincount(self.dofs.ravel(), weights=g.ravel(), minlength=self.n_dofs)
        hess = projected = None
        if H is not None:
            hess = self._assemble(H)
        if len(out) > 4:
            projected = lambda: self._assemble(out[4]())  # noqa: E731
        return Evaluation(value=parts["membrane"] + parts["bending"], parts=parts, grad=grad, hess=hess,
                          projected=projected)

    def _assemble(self, H: tuple) -> sp.csr_matrix:
        """The CSR Hessian of element_terms' (face part, edge part or None): where the compiled
        product gives numpy's bytes (`reduced_hessian`), the parts are formed as they are scattered
        (`kernels.scatter_reduced`), else formed, then scattered."""
        face, edge = H
        pattern = self.pattern()
        if kernels.AVAILABLE and kernels.FMA and isinstance(face, FacePart):
            m, d = len(face.U), bending.N_LOCAL
            ic_row = np.full(self.n_edges, -1, dtype=np.int64)
            if edge is None:  # an empty edge part
                edge = EdgePart(np.zeros(0), np.zeros((0, 12, 12)), ic_row[:0], np.zeros((0, 12, 12)))
                positions = np.zeros((0, 12, 12), pattern.positions.dtype)
            else:
                ic_row[edge.ic] = np.arange(len(edge.ic))
                positions = self._edge_positions()
            data = kernels.scatter_reduced(
                pattern.nnz, pattern.positions.reshape(m, d, d), *(np.ascontiguousarray(a) for a in (
                    face.U, face.K, face.base, positions, edge.weights, edge.psi_hessian)),
                ic_row, np.ascontiguousarray(edge.ic_hessian), len(positions) > 0)
            return pattern.matrix(data)
        face = face.array() if isinstance(face, FacePart) else face
        edge = edge.array() if isinstance(edge, EdgePart) else edge
        return pattern.assemble(face, None if edge is None else (edge, self._edge_positions()))

    # -- stress and moment ---------------------------------------------------------------------------
    def membrane_stress(self, x: np.ndarray) -> np.ndarray:
        """(m, 3) second Piola–Kirchhoff stress [S11, S22, S12], Pa, in the rest (sheet) frame."""
        x = np.asarray(x, dtype=np.float64).reshape(self.n_vertices, 3)
        return second_piola(strain(x, self.tris, self.grad), self.D)

    def linearized_stress(self, x: np.ndarray, dx: np.ndarray) -> np.ndarray:
        """(m, 3) Pa, D times the Green strain at x + dx to first order in dx (`membrane.strain`, the
        bits of `membrane.linearized_strain`; positions and displacements (n, 3) or flat, m): the
        stress Newton's mixed iterations predict for a step dx."""
        x = np.asarray(x, dtype=np.float64).reshape(self.n_vertices, 3)
        dx = np.asarray(dx, dtype=np.float64).reshape(self.n_vertices, 3)
        return second_piola(strain(x, self.tris, self.grad, dx), self.D)

    def curvature(self, q: np.ndarray) -> np.ndarray:
        """(m, 3) κ = [K11, K22, 2 K12], 1/m, the rest-frame curvature (K = +∇∇w for a deflection w
        along the counter-clockwise normal of a flat sheet)."""
        x, phi = self.split(q)
        sff = bending.FaceSFF(x, phi, self.tris, self.topology, self.clamped, self.directors, 0)
        return np.einsum("mij,mj->mi", self.M, sff.II)

    def bending_moment(self, q: np.ndarray) -> np.ndarray:
        """(m, 3) moment per unit length D_b κ, N·m/m, Voigt [M11, M22, M12]."""
        return np.einsum("mij,mj->mi", self.Db, self.curvature(q))

    def carry_edge_dofs(self, old_topology: ShellTopology, old_theta: np.ndarray,
                        shift: np.ndarray | None = None) -> np.ndarray:
        """Edge dofs for this topology from another's (`topology.carry_edge_dofs`)."""
        return carry_edge_dofs(old_topology, old_theta, self.topology, shift)


def _gauss_newton_pair(K: np.ndarray, Hm: np.ndarray, U: np.ndarray) -> tuple:
    """element_terms' Hessian pair for project="gauss-newton" from its parts: K (m, 6, 6) = ∇IIᵀ Q ∇II
    in the reduced coordinates U (m, 6, 21), Hm (m, 9, 9) the exact membrane Hessian."""
    return FacePart(U, K, project_psd(Hm)), None


def reduced_hessian(U: np.ndarray, K: np.ndarray, base: np.ndarray) -> np.ndarray:
    """(m, 21, 21) Uᵀ (K U) per face with base (m, 9, 9) added on the corners' block: the face part
    of the Hessian from the bending's reduced coordinates U (m, 6, 21) (`bending.FaceSFF`), K (m, 6,
    6) and base the membrane's (and the altitudes') Hessian. numpy's two batched products, or where
    numba runs on a CPU with FMA the compiled loop that sums as BLAS does (`kernels.reduced_hessian`:
    the same bytes on this project's machines, a third of the time)."""
    if kernels.AVAILABLE and kernels.FMA:
        out = np.empty((len(U), U.shape[2], U.shape[2]))
        kernels.reduced_hessian(np.ascontiguousarray(U), np.ascontiguousarray(K), np.ascontiguousarray(base), out)
        return out
    H = np.transpose(U, (0, 2, 1)) @ (K @ U)
    H[:, :9, :9] += base
    return H


def _projection(project) -> str:
    if project is False or project is None:
        return "none"
    if project is True:
        return "gauss-newton"
    if project in PROJECTIONS:
        return project
    raise ValueError(f"ShellEnergy.evaluate: project={project!r}, expected True, False or one of {PROJECTIONS}")
