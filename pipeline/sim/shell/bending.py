"""Kirchhoff–Love bending of the shell: libshell's midedge-director "tan" formulation (the BAC model,
Chen et al., "Better Bending", 2026; libshell `MidedgeAngleTanFormulation`, github evouga/libshell),
ported to numpy and vectorized over edges and faces, with exact gradients and Hessians derived by
hand below (checked against finite differences in tests/sim/shell/test_derivatives.py).

Kinematics. Every edge carries a director: the normal of the face on its side 0 rotated about that
face's counter-clockwise edge direction by α = ψ_e + φ_e, and equally the normal of the face on side 1
rotated about its own counter-clockwise edge direction by ψ_e − φ_e, where
    ψ_e = θ_e / 2              interior edge, θ_e the signed dihedral angle from the side-0 face's
                               normal to the side-1 face's normal about the edge a → b;
    ψ_e = 0                    free boundary edge (sheet boundary, crack side): the director turns
                               freely with φ_e, so the edge carries no moment;
    ψ_e = Θ(n_f, d_e, t_f)     clamped boundary edge: the signed angle from the face normal to the
                               world-fixed director d_e about the face's edge direction t_f; φ_e
                               does not enter (fix that dof in the solver). A clamped interior
                               edge (a box clamp's border) gives each of its faces its own such
                               angle (`clamped_interior_angles`).
φ_e (rad) is the shell's extra dof per edge. Per face, with altitudes h_i (current) and α_i the
angle of edge i's director seen from this face,
    II_i = −2 h_i tan α_i,   K = Σ_i II_i g_i g_iᵀ    (rest frame, 2 × 2, 1/m)
where g_i are the rest shape gradients. In the barycentric basis K is libshell's
[[II0+II1, II0], [II0, II0+II2]] pulled back by Dm⁻¹ (Ā⁻¹ II Ā⁻¹ in rest coordinates); the sign
makes K = +∇∇w for a flat sheet displaced by w along its counter-clockwise normal (+z).
κ = [K11, K22, 2 K12] and the energy per face is A ½ κᵀ D_b κ with D_b = t³/12 · D, so that in the
linear limit it is the plate energy D[(Δw)² − 2(1−ν) det ∇∇w]/2 of the Morley element: the
formulation linearizes to Morley (vertex deflections plus a normal slope per midedge), whose plates
are measured exact to 0.2–0.7 % on our meshes (notes/SHELL.md).

Signed angle. Θ(v, w, a) = atan2((v × w)·a, (v·w)|a|), differentiated exactly as a function of all
nine arguments; the dihedral angle composes it with the two face normals, which are bilinear in
the positions (their Hessians are constant cross-product matrices).
"""
from __future__ import annotations

import functools

import numpy as np

from pipeline.sim.shell import kernels
from pipeline.sim.shell.topology import ShellTopology

# Local layout of a face's bending stencil (21 dofs): its corners v0, v1, v2 (dofs 0–8), the
# vertices across its edges 0, 1, 2 (9–17; a boundary edge's slot is a dummy with zero
# derivatives) and its three edge dofs (18–20).
N_LOCAL = 21


def cross_matrix(v: np.ndarray) -> np.ndarray:
    """(..., 3, 3) [v]× with [v]× w = v × w, for (..., 3) v."""
    out = np.zeros(v.shape + (3,))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.einsum("...i,...i->...", a, b)


def _outer(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., :, None] * b[..., None, :]


def signed_angle(v: np.ndarray, w: np.ndarray, a: np.ndarray, order: int):
    """Θ = atan2((v × w)·a, (v·w)|a|) for (k, 3) v, w, a: the signed angle from v to w about a when
    both are normal to a. Returns Θ (k,), its gradient (k, 9) over (v, w, a) and Hessian (k, 9, 9)
    (None above `order`)."""
    vxw = np.cross(v, w)
    S = _dot(vxw, a)
    la = np.linalg.norm(a, axis=-1)
    vw = _dot(v, w)
    C = vw * la
    theta = np.arctan2(S, C)
    if order < 1:
        return theta, None, None
    ah = a / la[:, None]
    dS = np.concatenate([np.cross(w, a), np.cross(a, v), vxw], axis=1)
    dC = np.concatenate([w * la[:, None], v * la[:, None], vw[:, None] * ah], axis=1)
    r2 = S * S + C * C
    g = (C[:, None] * dS - S[:, None] * dC) / r2[:, None]
    if order < 2:
        return theta, g, None
    # H = (C ∇²S − S ∇²C)/r² + (S² − C²)/r⁴ (∇S∇Cᵀ + ∇C∇Sᵀ) − 2SC/r⁴ (∇S∇Sᵀ − ∇C∇Cᵀ), with the
    # block-sparse ∇²S (cross-product matrices) and ∇²C written straight into their blocks.
    r4 = r2 * r2
    p, c = (S * S - C * C) / r4, 2.0 * S * C / r4
    SC = _outer(dS, dC)
    H = SC + np.transpose(SC, (0, 2, 1))
    H *= p[:, None, None]
    SS = _outer(dS, dS)
    SS -= _outer(dC, dC)
    SS *= c[:, None, None]
    H -= SS  # the products and sums of the expression above, in its order, without temporaries
    cs, sc = C / r2, S / r2
    A = cross_matrix(a * cs[:, None])
    W = cross_matrix(w * cs[:, None])
    V = cross_matrix(v * cs[:, None])
    eye = np.eye(3)
    vw_block = -A - (sc * la)[:, None, None] * eye
    va_block = W - _outer(w * sc[:, None], ah)
    wa_block = -V - _outer(v * sc[:, None], ah)
    H[:, 0:3, 3:6] += vw_block
    H[:, 3:6, 0:3] += np.transpose(vw_block, (0, 2, 1))
    H[:, 0:3, 6:9] += va_block
    H[:, 6:9, 0:3] += np.transpose(va_block, (0, 2, 1))
    H[:, 3:6, 6:9] += wa_block
    H[:, 6:9, 3:6] += np.transpose(wa_block, (0, 2, 1))
    H[:, 6:9, 6:9] -= (sc * vw / la)[:, None, None] * (eye - _outer(ah, ah))
    return theta, g, H


# [e_c]× for the unit vectors e_c: [g]× = Σ_c g_c _LEVI[c].
_LEVI = cross_matrix(np.eye(3))


@functools.lru_cache(maxsize=None)
def _cross_maps(pc: tuple, qc: tuple) -> tuple[np.ndarray, np.ndarray]:
    """The constant linear maps of `_cross_jacobian` and `_cross_second`: (6, 9 nb) T_J with
    J = [q, p] T_J, and (3, 9 nb²) T_H with Σ_c g_c ∇²u_c = g T_H (flattened)."""
    nb = len(pc)
    a, b = np.asarray(pc, dtype=np.float64), np.asarray(qc, dtype=np.float64)
    # J[:, r, 3j + s] = pc[j] (−[q]×)[r, s] + qc[j] ([p]×)[r, s]
    TJ = np.concatenate([-np.einsum("j,crs->crjs", a, _LEVI), np.einsum("j,crs->crjs", b, _LEVI)])
    # block (j, l) = (pc[l] qc[j] − pc[j] qc[l]) [g]×
    C = np.outer(b, a) - np.outer(a, b)
    TH = np.einsum("jl,crs->cjrls", C, _LEVI)
    return TJ.reshape(6, 9 * nb), TH.reshape(3, 9 * nb * nb)


def _cross_jacobian(p: np.ndarray, q: np.ndarray, pc: tuple, qc: tuple) -> np.ndarray:
    """(k, 3, 3·nb) Jacobian of u = p × q over nb position blocks x_j, where p = Σ pc[j] x_j and
    q = Σ qc[j] x_j (coefficients in {0, ±1}): du = −[q]× dp + [p]× dq, block j
    pc[j] (−[q]×) + qc[j] [p]×, as one product with a constant map (`_cross_maps`). Each entry sums at
    most one exact ±p_c and one exact ±q_c' with zeros, so it is the sum a loop over the blocks
    forms, bit for bit; + 0.0 turns a −0 into +0."""
    J = np.concatenate([q, p], axis=1) @ _cross_maps(tuple(pc), tuple(qc))[0]
    J += 0.0
    return J.reshape(len(p), 3, 3 * len(pc))


def _cross_second(g: np.ndarray, pc: tuple, qc: tuple) -> np.ndarray:
    """(k, 3nb, 3nb) Σ_c g_c ∇²u_c for u = p × q as in `_cross_jacobian` (constant in x):
    g·(p × q) has ∂²/∂p∂q = −[g]×, ∂²/∂q∂p = [g]×, so block (j, l) is (pc[l] qc[j] − pc[j] qc[l]) [g]×,
    as one product with a constant map (`_cross_maps`). Each entry is one g_c times an integer of at
    most 2 in size (exact), so it equals the sum of ±[g]× blocks a loop over the block pairs forms,
    bit for bit; + 0.0 turns a −0 into +0."""
    H = g @ _cross_maps(tuple(pc), tuple(qc))[1]
    H += 0.0
    nb = len(pc)
    return H.reshape(len(g), 3 * nb, 3 * nb)


# Dihedral stencil (x0, x1, x2, x3) = (a, b, across on side 0, across on side 1):
# v = (x0 − x2) × (x1 − x2) normal of the side-0 face, w = (x1 − x3) × (x0 − x3) of the side-1 face.
_V_P, _V_Q = (1, 0, -1, 0), (0, 1, -1, 0)
_W_P, _W_Q = (0, 1, 0, -1), (1, 0, 0, -1)
# Clamp stencil (x0, x1, x2) = (edge start, end in the face's own order, face's third vertex).
_C_P, _C_Q = (1, 0, -1), (0, 1, -1)


def _composed_angle(X: list, directors: np.ndarray | None, order: int):
    """Θ(v, w, x1 − x0) with its gradient and Hessian over the stencil positions X (list of (k, 3)):
    four points and w the second face's normal (dihedral), or three points and w = `directors`
    (k, 3) constant (clamp)."""
    nb = len(X)
    v = np.cross(X[0] - X[2], X[1] - X[2])
    if directors is None:
        w = np.cross(X[1] - X[3], X[0] - X[3])
        vp, vq = _V_P, _V_Q
    else:
        w = directors
        vp, vq = _C_P, _C_Q
    a = X[1] - X[0]
    theta, g9, H9 = signed_angle(v, w, a, order)
    if order < 1:
        return theta, None, None
    k = len(v)
    J = np.zeros((k, 9, 3 * nb))
    J[:, 0:3] = _cross_jacobian(X[0] - X[2], X[1] - X[2], vp, vq)
    if directors is None:
        J[:, 3:6] = _cross_jacobian(X[1] - X[3], X[0] - X[3], _W_P, _W_Q)
    J[:, 6:9, 0:3] = -np.eye(3)
    J[:, 6:9, 3:6] = np.eye(3)
    grad = np.einsum("kc,kcj->kj", g9, J)
    if order < 2:
        return theta, grad, None
    H = np.transpose(J, (0, 2, 1)) @ H9 @ J
    H += _cross_second(g9[:, 0:3], vp, vq)
    if directors is None:
        H += _cross_second(g9[:, 3:6], _W_P, _W_Q)
    return theta, grad, H


def edge_angles(x: np.ndarray, topology: ShellTopology, clamped: np.ndarray, directors: np.ndarray,
                order: int):
    """ψ_e (e,) rad with its gradient (e, 12) and Hessian (e, 12, 12) over the edge stencil
    (a, b, across side 0, across side 1) (see the module docstring; zero on free boundary edges).
    x: (n, 3) m; clamped: (e,) bool; directors: (e, 3) world-fixed clamp directors."""
    n_e = topology.n_edges
    psi = np.zeros(n_e)
    grad = np.zeros((n_e, 12)) if order >= 1 else None
    hess = np.zeros((n_e, 12, 12)) if order >= 2 else None
    ab, opp = topology.edges, topology.edge_opposite
    inner = np.flatnonzero(~topology.boundary)
    if len(inner) and kernels.AVAILABLE:
        kernels.dihedral_half_angles(np.ascontiguousarray(x, dtype=np.float64), inner, ab[inner, 0], ab[inner, 1],
                                     opp[inner, 0], opp[inner, 1], order, psi,
                                     np.zeros((1, 12)) if grad is None else grad,
                                     np.zeros((1, 12, 12)) if hess is None else hess)
    elif len(inner):
        X = [x[ab[inner, 0]], x[ab[inner, 1]], x[opp[inner, 0]], x[opp[inner, 1]]]
        t, g, H = _composed_angle(X, None, order)
        psi[inner] = 0.5 * t
        if order >= 1:
            grad[inner] = 0.5 * g
        if order >= 2:
            hess[inner] = 0.5 * H
    for s in (0, 1):  # clamped edges whose one face is on side s
        sel = np.flatnonzero(clamped & topology.boundary & (topology.edge_faces[:, s] >= 0))
        if not len(sel):
            continue
        start, end = (ab[sel, 0], ab[sel, 1]) if s == 0 else (ab[sel, 1], ab[sel, 0])
        X = [x[start], x[end], x[opp[sel, s]]]
        t, g, H = _composed_angle(X, directors[sel], order)
        psi[sel] = t
        # stencil slots of (start, end, third): side 0 → (a, b, across0), side 1 → (b, a, across1)
        slots = np.array([0, 1, 2] if s == 0 else [1, 0, 3])
        idx = (3 * slots[:, None] + np.arange(3)).ravel()
        if order >= 1:
            grad[np.ix_(sel, idx)] = g
        if order >= 2:
            hess[np.ix_(sel, idx, idx)] = H
    return psi, grad, hess


def clamped_interior_angles(x: np.ndarray, topology: ShellTopology, clamped: np.ndarray, directors: np.ndarray,
                            order: int):
    """The interior edges that are clamped (both their faces held by a clamp's director: a box or
    radius clamp's border and inside) and, per side s, the angle of that side's face normal to the
    world-fixed director about the face's own edge direction, Θ(n_s, d_e, t_s), with its gradient
    (k, 2, 12) and Hessian (k, 2, 12, 12) over the edge stencil (a, b, across 0, across 1): (k,)
    edge indices, (k, 2) angles, gradients, Hessians (None above `order`). Each side's face sees
    its own angle (not ±ψ_e), so the face outside a clamp bends against the clamp's director."""
    sel = np.flatnonzero(clamped & ~topology.boundary)
    k = len(sel)
    psi = np.zeros((k, 2))
    grad = np.zeros((k, 2, 12)) if order >= 1 else None
    hess = np.zeros((k, 2, 12, 12)) if order >= 2 else None
    if not k:
        return sel, psi, grad, hess
    ab, opp = topology.edges[sel], topology.edge_opposite[sel]
    for s in (0, 1):
        start, end = (ab[:, 0], ab[:, 1]) if s == 0 else (ab[:, 1], ab[:, 0])
        t, g, H = _composed_angle([x[start], x[end], x[opp[:, s]]], directors[sel], order)
        psi[:, s] = t
        slots = np.array([0, 1, 2] if s == 0 else [1, 0, 3])
        idx = (3 * slots[:, None] + np.arange(3)).ravel()
        if order >= 1:
            grad[:, s][:, idx] = g
        if order >= 2:
            hess[:, s][:, idx[:, None], idx[None, :]] = H
    return sel, psi, grad, hess


def director_shift(x: np.ndarray, topology: ShellTopology) -> np.ndarray:
    """(e, 2) rad: the change of edge dof that keeps the director of the face on side s when an
    interior edge loses its other face (+ψ_e for side 0, −ψ_e for side 1); for carry_edge_dofs."""
    psi, _, _ = edge_angles(x, topology, np.zeros(topology.n_edges, bool), np.zeros((topology.n_edges, 3)), 0)
    return np.column_stack([psi, -psi])


def _face_slot_index() -> list:
    """Per edge slot i of a face: the 12 local dofs of its stencil (v[i+1], v[i+2], v[i], across i)."""
    out = []
    for i in range(3):
        blocks = [(i + 1) % 3, (i + 2) % 3, i, 3 + i]
        out.append(np.array([3 * b + c for b in blocks for c in range(3)]))
    return out


_SLOT_INDEX = _face_slot_index()
_SLOT_INDEX_ARRAY = np.array(_SLOT_INDEX)  # (3, 12), for the compiled kernels
_SIDE_PERM = np.array([3, 4, 5, 0, 1, 2, 9, 10, 11, 6, 7, 8])  # (a, b, o0, o1) → (b, a, o1, o0)


def _altitudes(P: list, order: int):
    """Current altitudes h_i = |n| / L_i (m, 3) of the faces with corners P = [x0, x1, x2] ((m, 3)
    each; n = (x1 − x0) × (x2 − x0), L_i the length of edge i), their gradients (m, 3, 9) over the
    corners, and a function c ↦ Σ_i c_i ∇²h_i ((m, 3) → (m, 9, 9))."""
    m = len(P[0])
    n = np.cross(P[1] - P[0], P[2] - P[0])
    N = np.linalg.norm(n, axis=1)
    E = [P[(i + 2) % 3] - P[(i + 1) % 3] for i in range(3)]
    L = np.stack([np.linalg.norm(e, axis=1) for e in E], axis=1)
    h = N[:, None] / L
    if order < 1:
        return h, None, None
    nh = n / N[:, None]
    pc, qc = (-1, 1, 0), (-1, 0, 1)
    Jn = _cross_jacobian(P[1] - P[0], P[2] - P[0], pc, qc)
    dN = np.einsum("mc,mcj->mj", nh, Jn)
    dL = np.zeros((m, 3, 9))
    units = [E[i] / L[:, i, None] for i in range(3)]
    for i in range(3):
        j, k = 3 * ((i + 1) % 3), 3 * ((i + 2) % 3)
        dL[:, i, j:j + 3], dL[:, i, k:k + 3] = -units[i], units[i]
    dh = dN[:, None, :] / L[:, :, None] - (N[:, None] / L**2)[:, :, None] * dL
    if order < 2:
        return h, dh, None

    def contract(c: np.ndarray) -> np.ndarray:
        # ∇²h_i = ∇²N/L − (∇N∇Lᵀ + ∇L∇Nᵀ)/L² + 2N ∇L∇Lᵀ/L³ − N ∇²L/L², ∇²N = Jnᵀ(I − n̂n̂ᵀ)Jn/N + Σ n̂_c ∇²n_c
        cL = c / L
        proj = (np.eye(3) - _outer(nh, nh)) * (cL.sum(axis=1) / N)[:, None, None]
        H = np.transpose(Jn, (0, 2, 1)) @ proj @ Jn + _cross_second(nh * cL.sum(axis=1)[:, None], pc, qc)
        # rank part over U = [∇N, ∇L_0, ∇L_1, ∇L_2]
        U = np.concatenate([dN[:, None, :], dL], axis=1)  # (m, 4, 9)
        K = np.zeros((m, 4, 4))
        K[:, 0, 1:] = K[:, 1:, 0] = -c / L**2
        K[:, [1, 2, 3], [1, 2, 3]] = 2.0 * N[:, None] * c / L**3
        H += np.transpose(U, (0, 2, 1)) @ K @ U
        for i in range(3):
            j, k = 3 * ((i + 1) % 3), 3 * ((i + 2) % 3)
            Pe = (np.eye(3) - _outer(units[i], units[i])) * (N * c[:, i] / L[:, i] ** 3)[:, None, None]
            H[:, j:j + 3, j:j + 3] -= Pe
            H[:, k:k + 3, k:k + 3] -= Pe
            H[:, j:j + 3, k:k + 3] += Pe
            H[:, k:k + 3, j:j + 3] += Pe
        return H

    return h, dh, contract


def face_altitudes(x: np.ndarray, tris: np.ndarray, order: int):
    """`_altitudes` of the faces `tris` of positions x (n, 3): with numba the altitudes and their
    gradients come from one compiled pass (`kernels.altitudes`, numpy's bits; at 10k triangles
    0.22 against 1.54 ms alone, 1.09 against 4.00 ms with the gradients), and the Hessian's
    contraction, which the compiled element pass does not use (`kernels.altitude_hessian`), is
    numpy's, formed on its first call."""
    if not kernels.AVAILABLE:
        return _altitudes([x[tris[:, c]] for c in range(3)], order)
    h = np.empty((len(tris), 3))
    dh = np.empty((len(tris), 3, 9)) if order >= 1 else np.empty((1, 3, 9))
    kernels.altitudes(np.ascontiguousarray(x, dtype=np.float64), tris, order, h, dh)
    contract = None
    if order >= 2:
        P = [x[tris[:, k]] for k in range(3)]  # the corners now (x may be a view of an iterate)

        def contract(c: np.ndarray) -> np.ndarray:
            return _altitudes(P, 2)[2](c)
    return h, dh if order >= 1 else None, contract


def curvature_matrix(grad: np.ndarray) -> np.ndarray:
    """(m, 3, 3) M with κ = M II: column i is the Voigt form [gx², gy², 2 gx gy] of g_i g_iᵀ, for
    (m, 3, 2) rest shape gradients g_i (1/m)."""
    gx, gy = grad[:, :, 0], grad[:, :, 1]
    return np.stack([gx * gx, gy * gy, 2.0 * gx * gy], axis=1)


# The 3-dof blocks of every slot's stencil (v[i+1], v[i+2], v[i], across i) among the face's 7
# blocks (6 vertices, then the 3 edge dofs).
_SLOT_BLOCKS = [((i + 1) % 3, (i + 2) % 3, i, 3 + i) for i in range(3)]


class FaceSFF:
    """The discrete second fundamental form of every face and its derivatives over the face's 21
    local dofs (`local_dofs`), factored for a cheap Hessian:
        II (m, 3), m;   ∇II = L U with U (m, 6, 21) = [∇h_0, ∇h_1, ∇h_2, ∇α_0, ∇α_1, ∇α_2] and
        L (m, 3, 6): L[i, i] = −2 tan α_i, L[i, 3+i] = −2 h_i sec² α_i;
    Σ_i c_i ∇²II_i = Uᵀ `rank_coefficients(c)` U + `altitude_part(c)` (corners) + Σ_i b_i ∇²ψ_i
    with b = `angle_weights(c)` and ∇²ψ the edges' `psi_hessian`."""

    def __init__(self, x, phi, tris, topology: ShellTopology, clamped, directors, order: int):
        m = len(tris)
        h, dh, self._h_contract = face_altitudes(x, tris, order)
        psi, gpsi, hpsi = edge_angles(x, topology, clamped, directors, order)
        self.psi_hessian = hpsi  # (e, 12, 12) over the edge stencil (a, b, across 0, across 1)
        # Clamped interior edges: each side's own angle to the clamp director (override ψ_e).
        ic, psi_ic, gpsi_ic, hpsi_ic = clamped_interior_angles(x, topology, clamped, directors, order)
        self.clamped_interior, self.clamped_interior_hessian = ic, hpsi_ic  # (k,), (k, 2, 12, 12)
        fe, side = topology.face_edges, topology.face_side
        pos = np.full(topology.n_edges, -1)
        pos[ic] = np.arange(len(ic))
        slot_ic = pos[fe]  # (m, 3) row of psi_ic per face slot, −1: not a clamped interior edge
        self._slot_ic = slot_ic
        sign = np.where(side == 0, 1.0, -1.0)
        uses_phi = ~clamped[fe]
        alpha = psi[fe] + np.where(uses_phi, sign * phi[fe], 0.0)
        if len(ic):
            alpha = np.where(slot_ic >= 0, psi_ic[np.maximum(slot_ic, 0), side], alpha)
        tan = np.tan(alpha)
        self.h, self.tan, self.alpha = h, tan, alpha
        self._x, self._tris = np.ascontiguousarray(x, dtype=np.float64), tris
        self.II = -2.0 * h * tan
        self._fe, self._side = fe, side
        if order < 1:
            return
        sec2 = 1.0 + tan * tan
        self.sec2 = sec2
        U = np.zeros((m, 6, N_LOCAL))
        if kernels.AVAILABLE:  # the same copies in one pass (this method's own work at 10k: 1.3 against 3.7 ms)
            kernels.reduced_coordinates(dh, gpsi, fe, side, slot_ic, gpsi_ic if len(ic) else np.zeros((1, 2, 12)),
                                        uses_phi, sign, _SLOT_INDEX_ARRAY, _SIDE_PERM, U)
            self._set_l(U, h, tan, sec2)
            return
        U[:, :3, :9] = dh
        for i in range(3):
            g = gpsi[fe[:, i]]
            if len(ic):
                g = np.where((slot_ic[:, i] >= 0)[:, None], gpsi_ic[np.maximum(slot_ic[:, i], 0), side[:, i]], g)
            g = np.where((side[:, i] == 1)[:, None], g[:, _SIDE_PERM], g)
            U[:, 3 + i, _SLOT_INDEX[i]] = g
            U[:, 3 + i, 18 + i] = np.where(uses_phi[:, i], sign[:, i], 0.0)
        self._set_l(U, h, tan, sec2)

    def _set_l(self, U: np.ndarray, h: np.ndarray, tan: np.ndarray, sec2: np.ndarray) -> None:
        L = np.zeros((len(U), 3, 6))
        L[:, [0, 1, 2], [0, 1, 2]] = -2.0 * tan
        L[:, [0, 1, 2], [3, 4, 5]] = -2.0 * h * sec2
        self.U, self.L = U, L

    def gradient(self) -> np.ndarray:
        """(m, 3, 21) ∇II_i."""
        return self.L @ self.U

    def rank_coefficients(self, c: np.ndarray) -> np.ndarray:
        """(m, 6, 6) C with Uᵀ C U the part of Σ_i c_i ∇²II_i in products of first derivatives:
        −2 c_i sec²α_i (∇h_i∇α_iᵀ + ∇α_i∇h_iᵀ) − 4 c_i h_i sec²α_i tan α_i ∇α_i∇α_iᵀ."""
        C = np.zeros((len(c), 6, 6))
        C[:, [0, 1, 2], [3, 4, 5]] = C[:, [3, 4, 5], [0, 1, 2]] = -2.0 * c * self.sec2
        C[:, [3, 4, 5], [3, 4, 5]] = -4.0 * c * self.h * self.sec2 * self.tan
        return C

    def altitude_part(self, c: np.ndarray) -> np.ndarray:
        """(m, 9, 9) −2 Σ_i c_i tan α_i ∇²h_i over the face's corners (part of Σ_i c_i ∇²II_i)."""
        return self._h_contract(-2.0 * c * self.tan)

    def plus_altitude_part(self, base: np.ndarray, c: np.ndarray) -> np.ndarray:
        """(m, 9, 9) base + `altitude_part(c)` (a new array; one compiled pass where numba is)."""
        if kernels.AVAILABLE:
            out = np.empty_like(base)
            kernels.altitude_hessian(self._x, self._tris, -2.0 * c * self.tan, base, out)
            return out
        return base + self.altitude_part(c)

    def angle_weights(self, c: np.ndarray) -> np.ndarray:
        """(m, 3) b_i = −2 c_i h_i sec²α_i: the part of Σ_i c_i ∇²II_i left is Σ_i b_i ∇²ψ_i."""
        return -2.0 * c * self.h * self.sec2

    def angle_part_embedded(self, b: np.ndarray) -> np.ndarray:
        """(m, 21, 21) Σ_i b_i ∇²ψ_i in each face's local dofs (for per-face projection; the exact
        Hessian instead adds Σ_faces b ∇²ψ_e once per edge, `edge_stencil`)."""
        m = len(b)
        hpsi = self.psi_hessian
        sided = np.stack([hpsi, hpsi[:, _SIDE_PERM][:, :, _SIDE_PERM]], axis=1)  # (e, 2, 12, 12)
        ic, hic = self.clamped_interior, self.clamped_interior_hessian
        if len(ic):
            sided[ic, 0] = hic[:, 0]
            sided[ic, 1] = hic[:, 1][:, _SIDE_PERM][:, :, _SIDE_PERM]
        H = np.zeros((m, N_LOCAL, N_LOCAL))
        blocks = H.reshape(m, 7, 3, 7, 3)
        for i in range(3):
            # ψ Hessians of this slot's edges in face order (v[i+1], v[i+2], v[i], across i)
            hs = sided[self._fe[:, i], self._side[:, i]].reshape(m, 4, 3, 4, 3)
            hs *= b[:, i, None, None, None, None]
            for j, bj in enumerate(_SLOT_BLOCKS[i]):
                for k, bk in enumerate(_SLOT_BLOCKS[i]):
                    blocks[:, bj, :, bk, :] += hs[:, j, :, k, :]
        return H


def edge_stencil(topology: ShellTopology) -> np.ndarray:
    """(e, 4) vertices (a, b, across 0, across 1) of every edge's dihedral stencil; a missing vertex
    across is replaced by a (its derivatives there are zero)."""
    opp = topology.edge_opposite
    return np.column_stack([topology.edges, np.where(opp >= 0, opp, topology.edges[:, :1])])


def local_dofs(tris: np.ndarray, topology: ShellTopology) -> np.ndarray:
    """(m, 21) global dof index of every local bending dof (q = [x.ravel(), φ]); a missing vertex
    across a boundary edge points at the face's own corner i (its derivatives there are zero)."""
    n = topology.n_vertices
    across = np.where(topology.opposite >= 0, topology.opposite, tris)
    verts = np.concatenate([tris, across], axis=1)  # (m, 6)
    xdofs = (3 * verts[:, :, None] + np.arange(3)).reshape(len(tris), 18)
    return np.concatenate([xdofs, 3 * n + topology.face_edges], axis=1)
