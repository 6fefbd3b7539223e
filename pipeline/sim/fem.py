"""Linear static FEM of the sheet: element stiffness, sparse assembly, stress (the solve of
F = K u is pipeline.sim.solver).

Two models (paper §3.1): "cst", constant-strain triangles in plane stress, and "truss", the paper's
model where every triangle edge is a bar of stiffness k = E A / l. Both report element stress from
the displacement gradient with the plane-stress law. Everything is vectorized over elements.

Why the truss runs away more often than the CST (issue 12; the model's nature, kept as the paper
has it): a bar carries force only along itself, and K is assembled on the current geometry. A
triangle resists the motion of a corner towards the opposite edge only through the two bars that
meet there, with a stiffness that falls like the cube of the triangle's height as it flattens:
each bar's share goes with the squared sine of its angle to that edge, and A = thickness × area /
length with the current area falls with it. At zero area the triangle adds nothing to K (a
mechanism), where the CST's stiffness against the same motion grows like 1 / area. So under the
paper's constant load a flattening truss triangle flattens faster at every step (current/rest area
0.47, 0.40, 0.33, 0.21, then inverted in one random scene whose CST twin stays at 0.80), and the
step that inverts it, or throws the node it no longer holds, is stopped (pipeline.sim.sanity) with
a one-line error. Measured: taking A from the rest area instead (a bar's cross-section as a material
constant) left the runaway rate as it was (35 against 33 of 300 random truss scenes), so the
paper's definition stays; the geometric softening is the model, not a defect of this code.

Beyond the paper, an orthotropic law (pipeline.sim.material.Orthotropic: the CST takes its rotated D, a
truss bar its directional modulus E(φ)) and a per-element stiffness factor (the sheet's formation)
may be passed; without them every operation is the isotropic one, bit for bit.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from pipeline.sim.material import Orthotropic
from pipeline.sim.mesh import signed_areas


def plane_stress_matrix(E: float, nu: float) -> np.ndarray:
    """(3, 3) plane-stress elasticity D mapping (εxx, εyy, γxy) to (σxx, σyy, σxy), in Pa."""
    c = E / (1.0 - nu * nu)
    return c * np.array([[1.0, nu, 0.0], [nu, 1.0, 0.0], [0.0, 0.0, 0.5 * (1.0 - nu)]])


def shape_gradients(points: np.ndarray, tris: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gradients of the linear shape functions, (m, 3, 2) in 1/m, and (m,) signed areas in m²."""
    x, y = points[tris, 0], points[tris, 1]  # (m, 3)
    # ∇N_i = (y_j − y_k, x_k − x_j) / (2A) for (i, j, k) cyclic.
    dy = np.roll(y, -1, axis=1) - np.roll(y, -2, axis=1)
    dx = np.roll(x, -2, axis=1) - np.roll(x, -1, axis=1)
    area = 0.5 * ((x[:, 1] - x[:, 0]) * (y[:, 2] - y[:, 0]) - (x[:, 2] - x[:, 0]) * (y[:, 1] - y[:, 0]))
    inv = (0.5 / area)[:, None]
    grad = np.empty(x.shape + (2,))
    grad[..., 0], grad[..., 1] = dy * inv, dx * inv
    return grad, area


def strain_displacement(grad: np.ndarray) -> np.ndarray:
    """(m, 3, 6) B matrices mapping element dofs (u0x, u0y, u1x, ...) to (εxx, εyy, γxy)."""
    m = grad.shape[0]
    B = np.zeros((m, 3, 6))
    B[:, 0, 0::2] = grad[:, :, 0]
    B[:, 1, 1::2] = grad[:, :, 1]
    B[:, 2, 0::2] = grad[:, :, 1]
    B[:, 2, 1::2] = grad[:, :, 0]
    return B


def elasticity_matrix(E: float, nu: float, law: Orthotropic | None = None) -> np.ndarray:
    """(3, 3) D in Pa: the orthotropic law's rotated matrix, or the isotropic plane-stress one."""
    return plane_stress_matrix(E, nu) if law is None else law.matrix()


def cst_stiffness(points: np.ndarray, tris: np.ndarray, E: float, nu: float, thickness: float,
                  law: Orthotropic | None = None, scale: np.ndarray | None = None,
                  geometry: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """CST element stiffness Kₑ = Bᵀ D B t A: (m, 6, 6) in N/m and the (m, 6) global dof indices.
    law: orthotropic constants (None: isotropic E, ν); scale: (m,) stiffness factor per element;
    geometry: `shape_gradients(points, tris)` when the caller has it already."""
    grad, area = shape_gradients(points, tris) if geometry is None else geometry
    B = strain_displacement(grad)
    D = elasticity_matrix(E, nu, law)
    # Batched small matmuls measured faster here than writing the 36 entries out (0.25 against
    # 0.54 ms for 2k triangles, 63 against 130 ms for 200k).
    w = thickness * area if scale is None else thickness * area * scale
    Ke = np.transpose(B, (0, 2, 1)) @ (D @ B) * w[:, None, None]
    dofs = np.stack([2 * tris, 2 * tris + 1], axis=-1).reshape(len(tris), 6)
    return Ke, dofs


def bar_stiffness(a: np.ndarray, b: np.ndarray, EA: np.ndarray) -> np.ndarray:
    """(k, 4, 4) stiffness of bars from (k, 2) ends a to b with axial rigidity EA (N): k = EA / l
    along the bar's direction, for dofs (ax, ay, bx, by)."""
    d = b - a
    length = np.hypot(d[:, 0], d[:, 1])
    n = d / length[:, None]
    nn = np.einsum("ki,kj->kij", n, n) * (EA / length)[:, None, None]
    return np.block([[nn, -nn], [-nn, nn]])


def truss_stiffness(points: np.ndarray, tris: np.ndarray, E: float, thickness: float,
                    law: Orthotropic | None = None, scale: np.ndarray | None = None
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Truss model: each triangle contributes a bar along each of its edges with cross-section
    A = thickness × area / length (so an equilateral lattice has in-plane modulus E, ν = 1/3).
    law: orthotropic constants, each bar then has the directional modulus E(φ) of its direction
    (an approximation: a lattice's Poisson ratios are set by its geometry); scale: (m,) factor per
    triangle, for its three bars. Returns (3m, 4, 4) bar stiffness and (3m, 4) global dof indices."""
    area = np.abs(signed_areas(points, tris))
    ends = np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]])
    a, b = points[ends[:, 0]], points[ends[:, 1]]
    length = np.hypot(*(b - a).T)
    if law is not None:
        E = law.directional_modulus(b - a)
    if scale is not None:
        E = E * np.tile(scale, 3)
    EA = E * thickness * np.tile(area, 3) / length
    Ke = bar_stiffness(a, b, EA)
    dofs = np.stack([2 * ends, 2 * ends + 1], axis=-1).reshape(len(ends), 4)
    return Ke, dofs


def assemble(n_dofs: int, Ke: np.ndarray, dofs: np.ndarray) -> sp.csr_matrix:
    """Sum element matrices (k, d, d) at dof indices (k, d) into an (n_dofs, n_dofs) CSR matrix."""
    d = dofs.shape[1]
    rows = np.repeat(dofs, d, axis=1).ravel()
    cols = np.tile(dofs, (1, d)).ravel()
    return sp.coo_matrix((Ke.ravel(), (rows, cols)), shape=(n_dofs, n_dofs)).tocsr()


def element_matrices(points: np.ndarray, tris: np.ndarray, model: str, E: float, nu: float,
                     thickness: float, law: Orthotropic | None = None, scale: np.ndarray | None = None,
                     geometry: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Element stiffness matrices and their dof indices for `model` "cst" or "truss" (see
    `cst_stiffness`, `truss_stiffness`)."""
    if model == "cst":
        return cst_stiffness(points, tris, E, nu, thickness, law, scale, geometry)
    if model == "truss":
        return truss_stiffness(points, tris, E, thickness, law, scale)
    raise ValueError(f"unknown model {model!r}")


def stiffness_matrix(points: np.ndarray, tris: np.ndarray, model: str, E: float, nu: float,
                     thickness: float, law: Orthotropic | None = None, scale: np.ndarray | None = None
                     ) -> sp.csr_matrix:
    """Global (2n, 2n) stiffness K (N/m) of the mesh at `points` for `model` "cst" or "truss";
    law: orthotropic constants or None (isotropic); scale: (m,) stiffness factor per element."""
    Ke, dofs = element_matrices(points, tris, model, E, nu, thickness, law, scale)
    return assemble(2 * len(points), Ke, dofs)


def prescribed_load(n_dofs: int, Ke: np.ndarray, dofs: np.ndarray, free: np.ndarray, f: np.ndarray,
                    values: np.ndarray | None = None) -> np.ndarray:
    """(n_dofs,) f − K_·p u_p: the loads with the prescribed displacements moved to the right-hand
    side (only its free entries are used). Ke: (k, d, d); dofs: (k, d); free: (n_dofs,) bool;
    f: (n_dofs,) N; values: (n_dofs,) prescribed displacements (m) or None for zero."""
    g = f.copy()
    if values is not None and np.any(values[~free] != 0.0):
        ue = np.where(free[dofs], 0.0, values[dofs])  # each element's prescribed displacements
        r = np.einsum("kij,kj->ki", Ke, ue)
        g -= np.bincount(dofs.ravel(), weights=r.ravel(), minlength=n_dofs)
    return g


def free_system(n_dofs: int, Ke: np.ndarray, dofs: np.ndarray, free: np.ndarray, f: np.ndarray,
                values: np.ndarray | None = None, lower: bool = False) -> tuple[sp.csc_matrix, np.ndarray]:
    """The free block K_ff (CSC, free dofs in increasing order) and right-hand side f_f − K_fp u_p,
    assembled straight from the element matrices (one sparse conversion, no slicing of the full K).

    Ke: (k, d, d); dofs: (k, d); free: (n_dofs,) bool; f: (n_dofs,) N; values: (n_dofs,) prescribed
    displacements (m) or None for zero; lower: keep only the lower triangle (half the entries, all
    a Cholesky factorization reads; pipeline.sim.assembly builds it faster in a node order)."""
    index = np.where(free, np.cumsum(free) - 1, -1)
    d = dofs.shape[1]
    local = index[dofs]  # (k, d) reduced index of each element dof, −1 where prescribed
    k = int(free.sum())
    if lower:
        # Each unordered pair of an element's dofs once (Kₑ is symmetric), at (larger, smaller) index.
        a, b = np.triu_indices(d)
        ia, ib = local[:, a], local[:, b]
        rows, cols = np.maximum(ia, ib), np.minimum(ia, ib)
        keep = cols >= 0
        data = Ke[:, a, b][keep]
    else:
        rows = np.repeat(local, d, axis=1)
        cols = np.tile(local, (1, d))
        keep = (rows >= 0) & (cols >= 0)
        data = Ke.reshape(len(Ke), d * d)[keep]
    Kff = sp.csc_matrix((data, (rows[keep], cols[keep])), shape=(k, k))
    return Kff, prescribed_load(n_dofs, Ke, dofs, free, f, values)[free]


def element_stress(points: np.ndarray, tris: np.ndarray, u: np.ndarray, E: float, nu: float,
                   law: Orthotropic | None = None, scale: np.ndarray | None = None,
                   geometry: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """(m, 2, 2) Cauchy stress (Pa) of each triangle from the displacement gradient of (n, 2) u,
    σ = D ε (small strain), D of the plane-stress law (orthotropic if `law`), times (m,) `scale`;
    geometry: `shape_gradients(points, tris)` when the caller has it already."""
    grad, _ = shape_gradients(points, tris) if geometry is None else geometry
    gx, gy = grad[..., 0], grad[..., 1]
    ux, uy = u[tris, 0], u[tris, 1]  # (m, 3)
    exx, eyy = np.einsum("mj,mj->m", ux, gx), np.einsum("mj,mj->m", uy, gy)
    gxy = np.einsum("mj,mj->m", ux, gy) + np.einsum("mj,mj->m", uy, gx)  # (εxx, εyy, γxy) = B uₑ
    D = elasticity_matrix(E, nu, law)
    s = [D[r, 0] * exx + D[r, 1] * eyy + D[r, 2] * gxy for r in range(3)]  # σxx, σyy, σxy
    if scale is not None:
        s = [c * scale for c in s]
    return voigt_tensor(np.stack(s, axis=1))


def voigt_tensor(v: np.ndarray) -> np.ndarray:
    """(m, 2, 2) symmetric tensors from (m, 3) Voigt rows [xx, yy, xy] (stress, moment)."""
    t = np.empty((len(v), 2, 2))
    t[:, 0, 0], t[:, 1, 1] = v[:, 0], v[:, 1]
    t[:, 0, 1] = t[:, 1, 0] = v[:, 2]
    return t
