"""The fracture criterion of the paper (§3.2, after O'Brien & Hodgins 1999), in 2D.

Stress split into tension and compression (eq. 3–5), the nodal tensile and compressive forces of
every element (eq. 6–7), the separation tensor of every node (eq. 8) and the choice of the node
that breaks (§3.2.4). Pure functions over arrays, vectorized over elements and nodes.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def _outer_components(x: np.ndarray, y: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """The three distinct entries (xx, xy, yy) of m(a) = a aᵀ / |a| for vectors a = (x, y) given by
    their (k,) components: (3, k), into `out` if given."""
    xx, yy = x * x, y * y
    r2 = xx + yy
    # sqrt of the squares: np.hypot's overflow care costs 3x here, and forces are far from overflow
    inv = np.divide(1.0, np.sqrt(r2), out=np.zeros_like(r2), where=r2 > 0.0)
    out = np.empty((3,) + np.shape(x)) if out is None else out
    out[0], out[1], out[2] = xx * inv, x * y * inv, yy * inv
    return out


def _symmetric(xx: np.ndarray, xy: np.ndarray, yy: np.ndarray) -> np.ndarray:
    """(k, 2, 2) symmetric tensors from their (k,) entries."""
    t = np.empty(xx.shape + (2, 2))
    t[..., 0, 0], t[..., 0, 1], t[..., 1, 0], t[..., 1, 1] = xx, xy, xy, yy
    return t


def outer_over_norm(a: np.ndarray) -> np.ndarray:
    """m(a) = a aᵀ / |a| for (..., 2) vectors, 0 where a = 0 (paper eq. 5). Returns (..., 2, 2)."""
    return _symmetric(*_outer_components(a[..., 0], a[..., 1]))


def _eigen_components(a: np.ndarray, b: np.ndarray, c: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Eigenvalues λ₁ ≤ λ₂ of symmetric [[a, b], [b, c]] and the entries (xx, xy, yy) of the
    projector P₂ = n₂n₂ᵀ onto λ₂'s eigenvector (I/2 where λ₁ = λ₂), all (k,)."""
    mean = 0.5 * (a + c)
    h = 0.5 * (a - c)
    radius = np.sqrt(h * h + b * b)
    lam1 = mean - radius
    round_ = radius > 0.0
    inv = np.divide(0.5, radius, out=np.zeros_like(radius), where=round_)
    pxx = np.where(round_, (a - lam1) * inv, 0.5)
    pxy = b * inv
    pyy = np.where(round_, (c - lam1) * inv, 0.5)
    return lam1, mean + radius, pxx, pxy, pyy


def symmetric_eigen(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closed-form eigen-decomposition of symmetric (k, 2, 2) tensors: eigenvalues λ₁ ≤ λ₂ (k,)
    and the projector P₂ = n₂n₂ᵀ (k, 2, 2) onto the eigenvector of λ₂ (P₁ = I − P₂). Where λ₁ = λ₂
    the projector is I/2, which gives the same tensor splits as any eigenbasis."""
    lam1, lam2, pxx, pxy, pyy = _eigen_components(t[:, 0, 0], t[:, 0, 1], t[:, 1, 1])
    return lam1, lam2, _symmetric(pxx, pxy, pyy)


def split_stress(sigma: np.ndarray, eigen: tuple | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Tensile and compressive parts of (m, 2, 2) stresses (paper eq. 3–4):
    σ⁺ = Σ max(0, vᵢ) nᵢnᵢᵀ, σ⁻ = Σ min(0, vᵢ) nᵢnᵢᵀ over the eigenpairs (vᵢ, nᵢ) of σ.
    eigen: `symmetric_eigen(sigma)` when the caller has it already."""
    lam1, lam2, p2 = symmetric_eigen(sigma) if eigen is None else eigen
    pxx, pxy, pyy = p2[:, 0, 0], p2[:, 0, 1], p2[:, 1, 1]
    out = []
    for clip in (np.maximum, np.minimum):  # σ⁺, then σ⁻
        v1, v2 = clip(lam1, 0.0), clip(lam2, 0.0)
        d = v2 - v1  # v₁ P₁ + v₂ P₂ = v₁ I + (v₂ − v₁) P₂
        out.append(_symmetric(v1 + d * pxx, d * pxy, v1 + d * pyy))
    return out[0], out[1]


def barycentric_matrices(points: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """β = [[x₁ x₂ x₃], [y₁ y₂ y₃], [1 1 1]]⁻¹ per triangle, (m, 3, 3): row i holds the
    coefficients of corner i's linear shape function (paper eq. 6)."""
    p = points[tris]  # (m, 3, 2)
    M = np.concatenate([np.transpose(p, (0, 2, 1)), np.ones((len(tris), 1, 3))], axis=1)
    return np.linalg.inv(M)


def nodal_forces(ref_points: np.ndarray, cur_points: np.ndarray, tris: np.ndarray, sigma: np.ndarray,
                 volume: np.ndarray, grad: np.ndarray | None = None) -> np.ndarray:
    """Forces (N) that the element stress exerts on each corner (paper eq. 6–7):
    fᵢ = −(s/2) Σⱼ pⱼ Σₖ Σₗ βⱼₗ βᵢₖ σₖₗ, with β from the reference positions of the step's solve,
    p the deformed positions and s the element volume (m³).

    ref_points, cur_points: (n, 2) m; tris: (m, 3); sigma: (..., m, 2, 2) Pa; volume: (m,) m³;
    grad: the shape gradients of the reference triangles, (m, 3, 2), if the caller has them.
    Returns (..., m, 3, 2).
    """
    from pipeline.sim.fem import shape_gradients

    # β's spatial columns βᵢₖ = ∂Nᵢ/∂xₖ; Σⱼ pⱼ βⱼₗ is the deformation gradient Fg (2, 2), and with σ
    # symmetric fᵢ = −(s/2) Fg σ βᵢ. Written out per component: no 2×2 matrix products per element.
    beta = shape_gradients(ref_points, tris)[0] if grad is None else grad
    gx, gy = beta[..., 0], beta[..., 1]  # (m, 3)
    px, py = cur_points[tris, 0], cur_points[tris, 1]
    F00, F01 = np.einsum("mj,mj->m", px, gx), np.einsum("mj,mj->m", px, gy)
    F10, F11 = np.einsum("mj,mj->m", py, gx), np.einsum("mj,mj->m", py, gy)
    sxx, sxy, syy = sigma[..., 0, 0], sigma[..., 0, 1], sigma[..., 1, 1]  # (..., m)
    h = -0.5 * volume
    G00, G01 = h * (F00 * sxx + F01 * sxy), h * (F00 * sxy + F01 * syy)
    G10, G11 = h * (F10 * sxx + F11 * sxy), h * (F10 * sxy + F11 * syy)
    out = np.empty(sxx.shape + (3, 2))
    out[..., 0] = G00[..., None] * gx + G01[..., None] * gy
    out[..., 1] = G10[..., None] * gx + G11[..., None] * gy
    return out


def separation_tensor(tris: np.ndarray, f_plus: np.ndarray, f_minus: np.ndarray, n_nodes: int
                      ) -> np.ndarray:
    """(n, 2, 2) separation tensor per node (paper eq. 8), in N:
    ζ = ½ (−m(F⁺) + Σₑ m(f⁺ₑ) + m(F⁻) − Σₑ m(f⁻ₑ)), F± = Σₑ f±ₑ over the elements at the node."""
    # One scatter of everything per corner: f⁺ (2), f⁻ (2) and m(f⁺) − m(f⁻) (3 distinct entries);
    # the sums of m(f±) enter ζ only through their difference.
    k = tris.size
    fp, fm = f_plus.reshape(k, 2), f_minus.reshape(k, 2)
    per_corner = np.empty((7, k))
    per_corner[0], per_corner[1], per_corner[2], per_corner[3] = fp[:, 0], fp[:, 1], fm[:, 0], fm[:, 1]
    _outer_components(fp[:, 0], fp[:, 1], out=per_corner[4:7])
    per_corner[4:7] -= _outer_components(fm[:, 0], fm[:, 1])
    idx = tris.ravel()
    sums = [np.bincount(idx, weights=row, minlength=n_nodes) for row in per_corner]  # 7 scatters
    zeta = _outer_components(sums[2], sums[3]) - _outer_components(sums[0], sums[1])
    zeta += np.array(sums[4:7])
    zeta *= 0.5
    return _symmetric(zeta[0], zeta[1], zeta[2])


def principal_max(tensors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Largest eigenvalue (k,) and its unit eigenvector (k, 2) of symmetric (k, 2, 2) tensors."""
    _, lam2, pxx, pxy, pyy = _eigen_components(tensors[:, 0, 0], tensors[:, 0, 1], tensors[:, 1, 1])
    # The eigenvector is the larger column of its projector, normalized (sign: first nonzero ≥ 0).
    first = np.abs(pxx) >= np.abs(pyy)
    cx, cy = np.where(first, pxx, pxy), np.where(first, pxy, pyy)
    norm = np.sqrt(cx * cx + cy * cy)
    return lam2, np.stack([cx / norm, cy / norm], axis=-1)


@dataclass(frozen=True)
class Break:
    """The node that breaks this step: its index, the eigenvalue (N) and the crack direction
    (unit (2,), perpendicular to the eigenvector, in current coordinates)."""

    node: int
    eigenvalue: float
    direction: np.ndarray


def select_break(zeta: np.ndarray, toughness: float, eligible: np.ndarray | None = None,
                 principal: tuple[np.ndarray, np.ndarray] | None = None) -> Break | None:
    """The node whose largest separation eigenvalue exceeds τ and is the largest of all such nodes
    (paper §3.2.4), or None. Ties go to the lowest index. zeta: (n, 2, 2); eligible: (n,) bool;
    principal: `principal_max(zeta)` when the caller has it already."""
    lam, vec = principal_max(zeta) if principal is None else principal
    if eligible is not None:
        lam = np.where(eligible, lam, -np.inf)
    node = int(np.argmax(lam))
    if not lam[node] > toughness:
        return None
    e = vec[node]
    return Break(node=node, eigenvalue=float(lam[node]), direction=np.array([-e[1], e[0]]))


# --- beyond the paper: direction-dependent, per-node toughness and several breaks per step -------

def toughness_principal(zeta: np.ndarray, tau_along: np.ndarray, tau_across: np.ndarray, fibre: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray]:
    """Load ratio and opening normal of each node under the toughness law of pipeline.sim.material:
    μ = max over unit n of nᵀζn / τ(n), τ(n) = τ_across (n·f)² + τ_along (n·f⊥)², and the maximizing
    n. With τ_along = τ_across = τ this is λ_max(ζ)/τ and n its eigenvector (paper §3.2.4).

    zeta: (n, 2, 2) N; tau_along, tau_across: (n,) N; fibre: (2,) unit f. Returns μ (n,) and n (n, 2).
    In the fibre frame τ(n) = nᵀ diag(τ_across, τ_along) n, so μ is the largest eigenvalue of
    S ζ' S with S = diag(τ_across, τ_along)^(−1/2), and n = S y / |S y| for its eigenvector y.
    """
    f = np.asarray(fibre, dtype=np.float64)
    Q = np.array([[f[0], -f[1]], [f[1], f[0]]])  # columns f, f⊥
    zf = Q.T @ zeta @ Q
    S = np.stack([1.0 / np.sqrt(tau_across), 1.0 / np.sqrt(tau_along)], axis=-1)  # (n, 2)
    M = zf * S[:, :, None] * S[:, None, :]
    mu, y = principal_max(M)
    n_f = S * y
    normal = n_f @ Q.T
    return mu, normal / np.linalg.norm(normal, axis=1, keepdims=True)


def select_breaks(zeta: np.ndarray, tau_along: np.ndarray, tau_across: np.ndarray, fibre: np.ndarray,
                  rest: np.ndarray, spacing: np.ndarray, max_breaks: int,
                  eligible: np.ndarray | None = None) -> tuple[Break, ...]:
    """Up to `max_breaks` nodes whose load ratio μ (toughness_principal) exceeds 1, largest μ first
    (ties: lowest index), each farther than the larger of their `spacing` from every node already
    chosen, so that no two breaks share a star and they can be remeshed one after the other.

    zeta: (n, 2, 2) N; tau_along, tau_across: (n,) N; fibre: (2,); rest: (n, 2) m rest positions;
    spacing: (n,) m, least distance to another break; eligible: (n,) bool. Break.eigenvalue is the
    opening separation nᵀζn (N); Break.direction is the crack direction ⊥ n.
    """
    from pipeline.tolerances import TOL

    mu, normal = toughness_principal(zeta, tau_along, tau_across, fibre)
    if eligible is not None:
        mu = np.where(eligible, mu, -np.inf)
    above = np.flatnonzero(mu > 1.0 + TOL.break_margin)
    order = above[np.argsort(-mu[above], kind="stable")]
    chosen: list[int] = []
    for i in order:  # loops over candidates above τ only, and stops after max_breaks
        if len(chosen) == max_breaks:
            break
        if chosen:
            d = np.linalg.norm(rest[chosen] - rest[i], axis=1)
            if (d <= np.maximum(spacing[chosen], spacing[i])).any():
                continue
        chosen.append(int(i))
    out = []
    for i in chosen:
        n = normal[i]
        out.append(Break(node=i, eigenvalue=float(n @ zeta[i] @ n), direction=np.array([-n[1], n[0]])))
    return tuple(out)
