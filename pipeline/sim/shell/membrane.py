"""St. Venant–Kirchhoff constant-strain-triangle membrane of the shell: energy, exact gradient and
Hessian per face, and the second Piola–Kirchhoff stress, vectorized over faces.

Per face (rest shape gradients g_i of pipeline.sim.fem.shape_gradients, Σ g_i = 0):
    F = Σ_i x_i g_iᵀ = [x1 − x0, x2 − x0] Dm⁻¹          (3, 2) deformation gradient
    E = ½ (FᵀF − I),  ε = [E11, E22, 2 E12]            Green strain, Voigt (engineering shear)
    S = D ε = [S11, S22, S12]                           second Piola–Kirchhoff stress, Pa
    W = A t ½ εᵀ D ε                                    J
    ∂W/∂x_i = A t F S g_i
    ∂²W/∂x_i∂x_j = A t ([Bᵀ D B]_ij + (g_iᵀ S g_j) I₃)  (material + geometric stiffness)
with B (3, 9) = ∂ε/∂x. At F = [I; 0] the in-plane block of the Hessian is the linear CST stiffness
BᵀDB t A (pipeline.sim.fem.cst_stiffness) exactly; W is invariant under rigid motions of x.
The geometric stiffness may take a stress given from elsewhere instead of S (`stress`: Newton's
mixed first iteration, pipeline.sim.shell.newton); energy and gradient always take S.
"""
from __future__ import annotations

import numpy as np

from pipeline.sim.shell import kernels


def deformation_gradient(x: np.ndarray, tris: np.ndarray, grad: np.ndarray) -> np.ndarray:
    """(m, 3, 2) F of (n, 3) positions, (m, 3) triangles and (m, 3, 2) rest shape gradients (1/m)."""
    return np.einsum("mic,mia->mca", x[tris], grad)


def green_strain(F: np.ndarray) -> np.ndarray:
    """(m, 3) Voigt Green strain [E11, E22, 2 E12] of (m, 3, 2) deformation gradients."""
    C = np.einsum("mca,mcb->mab", F, F)
    return np.stack([0.5 * (C[:, 0, 0] - 1.0), 0.5 * (C[:, 1, 1] - 1.0), C[:, 0, 1]], axis=1)


def linearized_strain(x: np.ndarray, dx: np.ndarray, tris: np.ndarray, grad: np.ndarray) -> np.ndarray:
    """(m, 3) Voigt Green strain at x + dx to first order in dx: ε(x) + [δE11, δE22, 2 δE12] with
    δE = sym(Fᵀ δF), F = F(x), δF = F(dx) ((n, 3) positions and displacements, m)."""
    F = deformation_gradient(x, tris, grad)
    C = np.einsum("mca,mcb->mab", F, deformation_gradient(dx, tris, grad))
    return green_strain(F) + np.stack([C[:, 0, 0], C[:, 1, 1], C[:, 0, 1] + C[:, 1, 0]], axis=1)


def strain(x: np.ndarray, tris: np.ndarray, grad: np.ndarray, dx: np.ndarray | None = None) -> np.ndarray:
    """(m, 3) Voigt Green strain at (n, 3) positions x, `green_strain(deformation_gradient(x))`, or
    with displacements dx (n, 3) its first-order value at x + dx, `linearized_strain`; where numba
    runs, the compiled loop that gives their bits (`kernels.green_strains`: 7.5 → 0.3 ms for the
    linearized strain at 10k triangles)."""
    if not kernels.AVAILABLE:
        if dx is None:
            return green_strain(deformation_gradient(x, tris, grad))
        return linearized_strain(x, dx, tris, grad)
    out = np.empty((len(tris), 3))
    x = np.ascontiguousarray(x, dtype=np.float64)
    kernels.green_strains(x, x if dx is None else np.ascontiguousarray(dx, dtype=np.float64), tris,
                          np.ascontiguousarray(grad, dtype=np.float64), dx is not None, out)
    return out


def second_piola(strain: np.ndarray, D: np.ndarray) -> np.ndarray:
    """(m, 3) S = D ε, Pa, Voigt [S11, S22, S12], for (m, 3) strains and (m, 3, 3) D (Pa)."""
    return np.einsum("mij,mj->mi", D, strain)


def membrane_terms(x: np.ndarray, tris: np.ndarray, grad: np.ndarray, area: np.ndarray, thickness: np.ndarray,
                   D: np.ndarray, order: int, stress: np.ndarray | None = None
                   ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Membrane energy per face (m,) J, its gradient (m, 9) J/m over the face's corner positions
    (x0, y0, z0, x1, ...), and its Hessian (m, 9, 9) J/m² (None above `order`).

    x: (n, 3) m; tris: (m, 3); grad: (m, 3, 2) rest shape gradients 1/m; area: (m,) rest areas m²;
    thickness: (m,) m; D: (m, 3, 3) Pa plane-stress law in the sheet frame; stress: (m, 3) Pa
    Voigt, the stress of the Hessian's geometric stiffness g_iᵀ S g_j (None: S at x, the exact
    Hessian)."""
    if kernels.AVAILABLE:
        m = len(tris)
        energy = np.empty(m)
        g = np.empty((m, 9)) if order >= 1 else np.empty((1, 9))
        H = np.empty((m, 9, 9)) if order >= 2 else np.empty((1, 9, 9))
        S_geo = np.zeros((1, 3)) if stress is None else np.ascontiguousarray(stress, dtype=np.float64)
        kernels.membrane(np.ascontiguousarray(x, dtype=np.float64), tris, grad, area, thickness,
                         np.ascontiguousarray(D), order, S_geo, stress is not None, energy, g, H)
        return energy, g if order >= 1 else None, H if order >= 2 else None
    F = deformation_gradient(x, tris, grad)
    eps = green_strain(F)
    S = second_piola(eps, D)
    w = area * thickness
    energy = 0.5 * w * np.einsum("mi,mi->m", eps, S)
    if order < 1:
        return energy, None, None
    Smat = _tensor(S)
    # ∂W/∂x_i = A t F S g_i
    FS = np.einsum("mca,mab->mcb", F, Smat)
    g = np.einsum("mcb,mib->mic", FS, grad).reshape(len(tris), 9) * w[:, None]
    if order < 2:
        return energy, g, None
    f0, f1 = F[:, :, 0], F[:, :, 1]  # (m, 3)
    g0, g1 = grad[:, :, 0], grad[:, :, 1]  # (m, 3)
    B = np.empty((len(tris), 3, 3, 3))  # strain, corner, component
    B[:, 0] = g0[:, :, None] * f0[:, None, :]
    B[:, 1] = g1[:, :, None] * f1[:, None, :]
    B[:, 2] = g1[:, :, None] * f0[:, None, :] + g0[:, :, None] * f1[:, None, :]
    B = B.reshape(len(tris), 3, 9)
    H = np.transpose(B, (0, 2, 1)) @ (D @ B)
    if stress is not None:
        Smat = _tensor(np.asarray(stress, dtype=np.float64))
    geo = np.einsum("mia,mab,mjb->mij", grad, Smat, grad)  # (m, 3, 3) g_iᵀ S g_j
    H = H.reshape(len(tris), 3, 3, 3, 3)
    H += geo[:, :, None, :, None] * np.eye(3)[None, None, :, None, :]
    return energy, g, H.reshape(len(tris), 9, 9) * w[:, None, None]


def _tensor(S: np.ndarray) -> np.ndarray:
    """(m, 2, 2) symmetric tensors of (m, 3) Voigt [S11, S22, S12]."""
    Smat = np.empty((len(S), 2, 2))
    Smat[:, 0, 0], Smat[:, 1, 1], Smat[:, 0, 1], Smat[:, 1, 0] = S[:, 0], S[:, 1], S[:, 2], S[:, 2]
    return Smat
