"""Compiled kernels of the shell's element pass (numba, the optional `fast` extra): the interior
edges' dihedral angles ψ_e = θ_e / 2 with their gradients and Hessians over the edge stencils, the
membrane's energy, gradient and Hessian per face, the altitudes with their gradients and their
part of the bending Hessian, the second fundamental form's reduced coordinates, the face Hessian's
product Uᵀ (K U), the scatter of element matrices into the Hessian's CSR data (or of the face
Hessian as it is formed), and the membrane strains; and, for the sheet's contact, a broad phase that
tells where ipctk's would find no candidate (`any_candidate`, contact.SheetContact._quiet).

Why: the numpy formulation (pipeline.sim.shell.bending, .membrane) builds every derivative as a
stack of (m, 9, 12), (m, 12, 12) temporaries and is bound by memory traffic; one loop per edge or
face keeps its small matrices in cache. Measured at 10k triangles on this project's 2-core machine,
numpy then numba: the edges' angles with their Hessians 204 → 23 ms, the membrane 23 → 3 ms, the
altitude part 30 → 4 ms, the scatter 32 → 15 ms; an evaluation with the exact Hessian 161 → 77 ms
(README "Performance"). Later, with the bits kept: the angles' Hessians summed over the Jacobian's
nonzero rows alone, as vector updates, 27.2 → 14.4 ms; the altitudes with their gradients 4.0 →
1.1 ms (1.5 → 0.2 ms without); the second fundamental form's reduced coordinates 3.7 → 1.3 ms; the
face Hessian's Uᵀ (K U) 26.8 → 8.6 ms; the membrane strains (linearized) 7.5 → 0.3 ms; the face and
edge Hessians scattered as they are formed, the product included, 20.5 → 14.0 ms.

The kernels compute the same formulas as the numpy code (`bending.signed_angle` composed with the
face normals in `bending._composed_angle`, `bending._altitudes`' contraction, `membrane.
membrane_terms`), term by term, but sum in other orders (a loop where numpy's matmul calls BLAS), so
their numbers agree with numpy's to round-off, not bit for bit (the altitudes, the reduced
coordinates and the strains excepted: they repeat numpy's operations in its order, and give its
bits); the tests compare the two (tests/sim/shell/test_kernels.py), and the finite-difference checks
run on both. The dihedral kernel's bits did not change when its sums came to skip the Jacobian's
exact zeros (a sum from +0.0 is the same without them; checked on 600 random, flat and grid
stencils, and the shipped shell scenes kept their bytes). The scatter sums each data entry's
contributions in the order `np.bincount` does (element by element, face part then edge part added),
so it gives numpy's bytes exactly; `reduced_hessian` sums as BLAS's dgemm kernel does, and gives
numpy's bytes where that kernel accumulates by fused multiply-adds (probed by the tests), and so
does `scatter_reduced`, which scatters its products as it forms them.

Without numba (`AVAILABLE` False) the numpy code runs; the bytes of a simulation then differ at
round-off from a run with it, as they do between CHOLMOD and SuperLU.
"""
from __future__ import annotations

import numpy as np

try:
    import numba
except ImportError:  # the optional `fast` extra is not installed: the numpy formulation runs
    numba = None

AVAILABLE = numba is not None


def _host_has_fma() -> bool:
    if not AVAILABLE or numba.config.DISABLE_JIT:  # an intrinsic runs compiled only
        return False
    import llvmlite.binding as llvm

    return bool(llvm.get_host_cpu_features().get("fma", False))


# The fused multiply-add that BLAS's dgemm kernels accumulate with: where the CPU has one (every x86
# CPU since 2013), `reduced_hessian` sums in numpy's order with it and gives numpy's bits.
FMA = _host_has_fma()


def _njit(f):
    return numba.njit(cache=True, nogil=True)(f) if AVAILABLE else f


if AVAILABLE:
    from llvmlite import ir as _ir
    from numba.core import cgutils as _cgutils
    from numba.extending import intrinsic as _intrinsic

    @_intrinsic
    def _fma(typingctx, a, b, c):
        """a × b + c rounded once (LLVM's llvm.fma.f64: one instruction where the CPU has FMA)."""
        sig = numba.types.float64(numba.types.float64, numba.types.float64, numba.types.float64)

        def codegen(context, builder, signature, args):
            d = _ir.DoubleType()
            fn = _cgutils.get_or_insert_function(builder.module, _ir.FunctionType(d, [d, d, d]), "llvm.fma.f64")
            return builder.call(fn, args)

        return sig, codegen
else:
    def _fma(a, b, c):
        raise NotImplementedError("the fused multiply-add kernel needs numba")


def _inline(f):
    """A helper of the kernels, inlined into them by numba (a call per 3 × 3 block costs more than
    its arithmetic)."""
    return numba.njit(inline="always")(f) if AVAILABLE else f


@_inline
def _cross_into(out, o, p, q):
    """out[o:o+3] = p × q."""
    out[o] = p[1] * q[2] - p[2] * q[1]
    out[o + 1] = p[2] * q[0] - p[0] * q[2]
    out[o + 2] = p[0] * q[1] - p[1] * q[0]


@_inline
def _cross_add(H, j, l, coef, g):  # noqa: E741
    """H[3j:3j+3, 3l:3l+3] += coef [g]× (the cross-product matrix of g)."""
    if coef == 0.0:
        return
    r, c = 3 * j, 3 * l
    H[r + 0, c + 1] -= coef * g[2]
    H[r + 0, c + 2] += coef * g[1]
    H[r + 1, c + 0] += coef * g[2]
    H[r + 1, c + 2] -= coef * g[0]
    H[r + 2, c + 0] -= coef * g[1]
    H[r + 2, c + 1] += coef * g[0]


@_inline
def _cross_rows(J, row, p, q, pc, qc):
    """J[row:row+3, 3j:3j+3] = pc[j] (−[q]×) + qc[j] [p]× for the blocks j of pc: the Jacobian of
    p × q with p = Σ pc[j] x_j, q = Σ qc[j] x_j."""
    for j in range(pc.shape[0]):
        a, b = pc[j], qc[j]
        c = 3 * j
        # −a [q]× + b [p]×
        J[row + 0, c + 0] = 0.0
        J[row + 0, c + 1] = a * q[2] - b * p[2]
        J[row + 0, c + 2] = -a * q[1] + b * p[1]
        J[row + 1, c + 0] = -a * q[2] + b * p[2]
        J[row + 1, c + 1] = 0.0
        J[row + 1, c + 2] = a * q[0] - b * p[0]
        J[row + 2, c + 0] = a * q[1] - b * p[1]
        J[row + 2, c + 1] = -a * q[0] + b * p[0]
        J[row + 2, c + 2] = 0.0


@_inline
def _jacobian_nonzeros():
    """The rows of the angle's (9, 12) Jacobian J = ∂(v, w, a)/∂(x_a, x_b, x_o0, x_o1) that can be
    nonzero, per column (nz (12, 5), their count n_nz (12,)): a column of x_a or x_b has the two
    off-diagonal rows of each cross product's block and a's row of its component; x_o0 moves v alone
    and x_o1 w alone (two rows each). Every other entry of J is an exact zero, whose product adds
    nothing to a sum that starts at 0.0 (it cannot change a sum's bits, not even a zero's sign), so
    the kernel's sums over these rows give the bits of the sums over all rows."""
    nz = np.zeros((12, 5), dtype=np.int64)
    n_nz = np.zeros(12, dtype=np.int64)
    for j in range(12):
        block, c = j // 3, j % 3
        count = 0
        for base in (0, 3):  # v's rows, then w's
            if (block == 3 and base == 0) or (block == 2 and base == 3):
                continue
            for r in range(3):
                if r != c:
                    nz[j, count] = base + r
                    count += 1
        if block < 2:
            nz[j, count] = 6 + c
            count += 1
        n_nz[j] = count
    return nz, n_nz


@_njit
def dihedral_half_angles(x, rows, a_idx, b_idx, o0_idx, o1_idx, order, psi, grad, hess):
    """For the k interior edges (a, b, across side 0, across side 1) of positions x (n, 3): ψ = θ/2
    into psi[rows[i]], and for order ≥ 1 its gradient into grad[rows[i]] (12) and for order 2 its
    Hessian into hess[rows[i]] (12, 12) over the stencil (a, b, o0, o1); θ = Θ(v, w, x_b − x_a) with
    v = (x_a − x_o0) × (x_b − x_o0), w = (x_b − x_o1) × (x_a − x_o1) (bending's module docstring)."""
    k = a_idx.shape[0]
    vp = np.array([1.0, 0.0, -1.0, 0.0])
    vq = np.array([0.0, 1.0, -1.0, 0.0])
    wp = np.array([0.0, 1.0, 0.0, -1.0])
    wq = np.array([1.0, 0.0, 0.0, -1.0])
    nz, n_nz = _jacobian_nonzeros()
    p1 = np.empty(3)
    q1 = np.empty(3)
    p2 = np.empty(3)
    q2 = np.empty(3)
    v = np.empty(3)
    w = np.empty(3)
    a = np.empty(3)
    vxw = np.empty(3)
    dS = np.empty(9)
    dC = np.empty(9)
    g9 = np.empty(9)
    H9 = np.empty((9, 9))
    J = np.zeros((9, 12))
    for r in range(3):  # ∂a/∂x: −I on x_a, I on x_b, the same for every edge
        J[6 + r, r] = -1.0
        J[6 + r, 3 + r] = 1.0
    T = np.empty((9, 12))
    Hl = np.empty((12, 12))
    gv = np.empty(3)
    gw = np.empty(3)
    for i_e in range(k):
        e = rows[i_e]
        ia, ib, i0, i1 = a_idx[i_e], b_idx[i_e], o0_idx[i_e], o1_idx[i_e]
        for c in range(3):
            p1[c] = x[ia, c] - x[i0, c]
            q1[c] = x[ib, c] - x[i0, c]
            p2[c] = x[ib, c] - x[i1, c]
            q2[c] = x[ia, c] - x[i1, c]
            a[c] = x[ib, c] - x[ia, c]
        _cross_into(v, 0, p1, q1)
        _cross_into(w, 0, p2, q2)
        _cross_into(vxw, 0, v, w)
        S = vxw[0] * a[0] + vxw[1] * a[1] + vxw[2] * a[2]
        la = np.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
        vw = v[0] * w[0] + v[1] * w[1] + v[2] * w[2]
        C = vw * la
        psi[e] = 0.5 * np.arctan2(S, C)
        if order < 1:
            continue
        # ∇S = [w × a, a × v, v × w], ∇C = [w |a|, v |a|, (v·w) â] over (v, w, a)
        _cross_into(dS, 0, w, a)
        _cross_into(dS, 3, a, v)
        for c in range(3):
            dS[6 + c] = vxw[c]
            dC[c] = w[c] * la
            dC[3 + c] = v[c] * la
            dC[6 + c] = vw * (a[c] / la)
        r2 = S * S + C * C
        for i in range(9):
            g9[i] = (C * dS[i] - S * dC[i]) / r2
        _cross_rows(J, 0, p1, q1, vp, vq)
        _cross_rows(J, 3, p2, q2, wp, wq)
        for j in range(12):
            s = 0.0
            for t in range(n_nz[j]):
                s += g9[nz[j, t]] * J[nz[j, t], j]
            grad[e, j] = 0.5 * s
        if order < 2:
            continue
        # H9 = p (∇S∇Cᵀ + ∇C∇Sᵀ) − c (∇S∇Sᵀ − ∇C∇Cᵀ) + the block-sparse (C ∇²S − S ∇²C)/r²
        r4 = r2 * r2
        pp, cc = (S * S - C * C) / r4, 2.0 * S * C / r4
        for i in range(9):
            for j in range(9):
                H9[i, j] = pp * (dS[i] * dC[j] + dC[i] * dS[j]) - cc * (dS[i] * dS[j] - dC[i] * dC[j])
        cs, sc = C / r2, S / r2
        ah0, ah1, ah2 = a[0] / la, a[1] / la, a[2] / la
        ah = (ah0, ah1, ah2)
        # (v, w) block: −[a cs]× − sc |a| I, and its transpose in (w, v)
        for c in range(3):
            gv[c] = a[c] * cs
        _cross_add(H9, 0, 1, -1.0, gv)
        _cross_add(H9, 1, 0, 1.0, gv)
        for c in range(3):
            H9[c, 3 + c] -= sc * la
            H9[3 + c, c] -= sc * la
        # (v, a) block: [w cs]× − (w sc) âᵀ; (w, a) block: −[v cs]× − (v sc) âᵀ; their transposes
        for c in range(3):
            gv[c] = w[c] * cs
            gw[c] = v[c] * cs
        _cross_add(H9, 0, 2, 1.0, gv)
        _cross_add(H9, 2, 0, -1.0, gv)
        _cross_add(H9, 1, 2, -1.0, gw)
        _cross_add(H9, 2, 1, 1.0, gw)
        for r in range(3):
            for c in range(3):
                t_v = w[r] * sc * ah[c]
                t_w = v[r] * sc * ah[c]
                H9[r, 6 + c] -= t_v
                H9[6 + c, r] -= t_v
                H9[3 + r, 6 + c] -= t_w
                H9[6 + c, 3 + r] -= t_w
        f = sc * vw / la
        for r in range(3):
            for c in range(3):
                H9[6 + r, 6 + c] -= f * ((1.0 if r == c else 0.0) - ah[r] * ah[c])
        # Jᵀ H9 J, then the normals' second derivatives Σ_c g_c ∇²v_c and Σ_c g_c ∇²w_c. Each sum
        # runs from +0.0 over J's nonzero rows of its column alone (nz), in ascending order, as
        # vector updates across the other index (H9 is symmetric to the bit: its entries are formed
        # in mirrored pairs, so its rows are its columns)
        for j in range(12):
            for i in range(9):
                T[i, j] = 0.0
            for t in range(n_nz[j]):
                l = nz[j, t]  # noqa: E741
                c = J[l, j]
                for i in range(9):
                    T[i, j] += H9[l, i] * c
        for i in range(12):
            for j in range(i, 12):
                Hl[i, j] = 0.0
            for t in range(n_nz[i]):
                l = nz[i, t]  # noqa: E741
                c = J[l, i]
                for j in range(i, 12):
                    Hl[i, j] += c * T[l, j]
            for j in range(i + 1, 12):
                Hl[j, i] = Hl[i, j]
        for c in range(3):
            gv[c] = g9[c]
            gw[c] = g9[3 + c]
        for j in range(4):
            for l in range(4):  # noqa: E741
                _cross_add(Hl, j, l, vp[l] * vq[j] - vp[j] * vq[l], gv)
                _cross_add(Hl, j, l, wp[l] * wq[j] - wp[j] * wq[l], gw)
        for i in range(12):
            for j in range(12):
                hess[e, i, j] = 0.5 * Hl[i, j]


@_inline
def _face_reduced(U, K, base, f, KU, out):
    """Face f's Uᵀ (K U) + base into out (21, 21) (KU: (6, 21) scratch); see `reduced_hessian`."""
    for r in range(6):
        for j in range(21):
            s = 0.0
            for k in range(6):
                s = _fma(K[f, r, k], U[f, k, j], s)
            KU[r, j] = s
    for a in range(21):
        for b in range(21):
            s = 0.0
            for k in range(6):
                s = _fma(U[f, k, a], KU[k, b], s)
            out[a, b] = s
    for a in range(9):
        for b in range(9):
            out[a, b] += base[f, a, b]


@_njit
def reduced_hessian(U, K, base, out):
    """out (m, 21, 21) = Uᵀ (K U) per face, plus base (m, 9, 9) on the corners' block: the face part
    of the bending Hessian from its reduced coordinates U (m, 6, 21) (`bending.FaceSFF`), K (m, 6, 6),
    base the membrane's and the altitudes' Hessian. numpy forms the two products in BLAS (one dgemm
    call per face, most of the cost: 27 against 9 ms for this loop at 10k triangles), whose kernels
    sum each entry from +0.0 over k in order by fused multiply-adds; so does this loop, every zero
    of U included, and where the CPU has FMA (`FMA`) and BLAS uses it, its bytes are numpy's
    (tests/sim/shell/test_kernels.py)."""
    KU = np.empty((6, 21))
    for f in range(U.shape[0]):
        _face_reduced(U, K, base, f, KU, out[f])


@_njit
def _scatter_into(data, positions, values):
    for i in range(positions.shape[0]):
        data[positions[i]] += values[i]


@_njit
def scatter(nnz, positions, values, extra_positions, extra_values, with_extra):
    """CSR data (nnz,) of the element matrices `values` at their data `positions` (flat, the same
    length), plus (`with_extra`) the second set summed apart and added: np.bincount's sums."""
    data = np.zeros(nnz)
    _scatter_into(data, positions, values)
    if with_extra:
        extra = np.zeros(nnz)
        _scatter_into(extra, extra_positions, extra_values)
        for i in range(nnz):
            data[i] += extra[i]
    return data


@_njit
def scatter_reduced(nnz, positions, U, K, base, edge_positions, weights, psi_hessian, ic_row, ic_hessian,
                    with_edges):
    """`scatter` of the face part formed face by face as `reduced_hessian` forms it (Uᵀ (K U) + base,
    at `positions` (m, 21, 21)) and of the edge part weights[e] ∇²ψ_e (`psi_hessian` (e, 12, 12) at
    `edge_positions` (e, 12, 12); where ic_row[e] ≥ 0, ic_hessian[ic_row[e]] instead: the clamped
    interior edges'): the same products and the same sums in the same order, so the bytes of the
    two kernels and numpy's product, without the (m, 21, 21) and (e, 12, 12) arrays between them
    (at 10k triangles 20.5 → 14.0 ms, and 46 → 15 ms where those arrays' pages are fresh: a script
    that does not keep freed blocks, README "Performance")."""
    data = np.zeros(nnz)
    KU = np.empty((6, 21))
    H = np.empty((21, 21))
    for f in range(U.shape[0]):
        _face_reduced(U, K, base, f, KU, H)
        for a in range(21):
            for b in range(21):
                data[positions[f, a, b]] += H[a, b]
    if with_edges:
        extra = np.zeros(nnz)
        for e in range(psi_hessian.shape[0]):
            r = ic_row[e]
            if r >= 0:
                for a in range(12):
                    for b in range(12):
                        extra[edge_positions[e, a, b]] += ic_hessian[r, a, b]
            else:
                c = weights[e]
                for a in range(12):
                    for b in range(12):
                        extra[edge_positions[e, a, b]] += c * psi_hessian[e, a, b]
        for i in range(nnz):
            data[i] += extra[i]
    return data


@_njit
def membrane(x, tris, grad, area, thickness, D, order, stress, has_stress, energy, g, H):
    """`membrane.membrane_terms` per face into energy (m,), g (m, 9) (order ≥ 1) and H (m, 9, 9)
    (order 2; the geometric stiffness from `stress` (m, 3) where has_stress, else from S)."""
    m = tris.shape[0]
    F = np.empty((3, 2))
    B = np.empty((3, 9))
    DB = np.empty((3, 9))
    for f in range(m):
        for c in range(3):
            for a in range(2):
                F[c, a] = (x[tris[f, 0], c] * grad[f, 0, a] + x[tris[f, 1], c] * grad[f, 1, a]
                           + x[tris[f, 2], c] * grad[f, 2, a])
        c00 = F[0, 0] * F[0, 0] + F[1, 0] * F[1, 0] + F[2, 0] * F[2, 0]
        c11 = F[0, 1] * F[0, 1] + F[1, 1] * F[1, 1] + F[2, 1] * F[2, 1]
        c01 = F[0, 0] * F[0, 1] + F[1, 0] * F[1, 1] + F[2, 0] * F[2, 1]
        e0, e1, e2 = 0.5 * (c00 - 1.0), 0.5 * (c11 - 1.0), c01
        s0 = D[f, 0, 0] * e0 + D[f, 0, 1] * e1 + D[f, 0, 2] * e2
        s1 = D[f, 1, 0] * e0 + D[f, 1, 1] * e1 + D[f, 1, 2] * e2
        s2 = D[f, 2, 0] * e0 + D[f, 2, 1] * e1 + D[f, 2, 2] * e2
        w = area[f] * thickness[f]
        energy[f] = 0.5 * w * (e0 * s0 + e1 * s1 + e2 * s2)
        if order < 1:
            continue
        for c in range(3):  # ∂W/∂x_i = A t F S g_i
            fs0 = F[c, 0] * s0 + F[c, 1] * s2
            fs1 = F[c, 0] * s2 + F[c, 1] * s1
            for i in range(3):
                g[f, 3 * i + c] = (fs0 * grad[f, i, 0] + fs1 * grad[f, i, 1]) * w
        if order < 2:
            continue
        for i in range(3):  # B = ∂ε/∂x (strain, 3 i + c)
            g0, g1 = grad[f, i, 0], grad[f, i, 1]
            for c in range(3):
                B[0, 3 * i + c] = g0 * F[c, 0]
                B[1, 3 * i + c] = g1 * F[c, 1]
                B[2, 3 * i + c] = g1 * F[c, 0] + g0 * F[c, 1]
        for r in range(3):
            for j in range(9):
                DB[r, j] = D[f, r, 0] * B[0, j] + D[f, r, 1] * B[1, j] + D[f, r, 2] * B[2, j]
        if has_stress:
            t0, t1, t2 = stress[f, 0], stress[f, 1], stress[f, 2]
        else:
            t0, t1, t2 = s0, s1, s2
        for i in range(9):
            for j in range(9):
                H[f, i, j] = (B[0, i] * DB[0, j] + B[1, i] * DB[1, j] + B[2, i] * DB[2, j]) * w
        for i in range(3):  # + (g_iᵀ S g_j) I₃
            for j in range(3):
                geo = (grad[f, i, 0] * (t0 * grad[f, j, 0] + t2 * grad[f, j, 1])
                       + grad[f, i, 1] * (t2 * grad[f, j, 0] + t1 * grad[f, j, 1])) * w
                for c in range(3):
                    H[f, 3 * i + c, 3 * j + c] += geo


@_inline
def _column_dot(A, a, B, b):
    """Σ_c A[c, a] B[c, b] over the 3 rows, from +0.0 (einsum's sum)."""
    s = 0.0
    for c in range(3):
        s += A[c, a] * B[c, b]
    return s


@_njit
def green_strains(x, dx, tris, grad, linearized, out):
    """`membrane.green_strain(membrane.deformation_gradient(x))` into out (m, 3), or with
    `linearized` `membrane.linearized_strain(x, dx)`: numpy's operations in numpy's order (each of
    F's, δF's, FᵀF's and Fᵀ δF's sums from +0.0 over its corners or components, as einsum's), so the
    bits are numpy's (tests/sim/shell/test_kernels.py compares the bytes)."""
    F = np.empty((3, 2))
    dF = np.empty((3, 2))
    for f in range(tris.shape[0]):
        for c in range(3):
            for a in range(2):
                s = 0.0
                t = 0.0
                for i in range(3):
                    s += x[tris[f, i], c] * grad[f, i, a]
                    if linearized:
                        t += dx[tris[f, i], c] * grad[f, i, a]
                F[c, a] = s
                dF[c, a] = t
        out[f, 0] = 0.5 * (_column_dot(F, 0, F, 0) - 1.0)
        out[f, 1] = 0.5 * (_column_dot(F, 1, F, 1) - 1.0)
        out[f, 2] = _column_dot(F, 0, F, 1)
        if linearized:
            out[f, 0] += _column_dot(F, 0, dF, 0)
            out[f, 1] += _column_dot(F, 1, dF, 1)
            out[f, 2] += _column_dot(F, 0, dF, 1) + _column_dot(F, 1, dF, 0)


@_inline
def _corners(x, tris, f, P, p, q, n, u, L):
    """Face f's corners into P (3, 3), p = P₁ − P₀, q = P₂ − P₀, n = p × q, the lengths L (3,) of
    its edges i (from corner i + 1 to corner i + 2) and their directions u (3, 3); returns |n|."""
    for i in range(3):
        for c in range(3):
            P[i, c] = x[tris[f, i], c]
    for c in range(3):
        p[c] = P[1, c] - P[0, c]
        q[c] = P[2, c] - P[0, c]
    _cross_into(n, 0, p, q)
    for i in range(3):
        j, k = (i + 1) % 3, (i + 2) % 3
        for c in range(3):
            u[i, c] = P[k, c] - P[j, c]
        L[i] = np.sqrt(u[i, 0] * u[i, 0] + u[i, 1] * u[i, 1] + u[i, 2] * u[i, 2])
        for c in range(3):
            u[i, c] = u[i, c] / L[i]
    return np.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2])


@_njit
def altitudes(x, tris, order, h, dh):
    """`bending._altitudes`' altitudes h_i = |n| / L_i into h (m, 3) and, for order ≥ 1, their
    gradients over the corners into dh (m, 3, 9): numpy's operations in numpy's order (the cross
    product's two products and difference, each norm's squares summed from the first, ∇N summed
    over n̂'s components from the first, ∇h = ∇N / L − (N / L²) ∇L), so the bits are numpy's; the
    Jacobian's exact zeros and ∇L's zero blocks add nothing to those sums (tests/sim/shell/
    test_kernels.py compares the bytes)."""
    m = tris.shape[0]
    pc = np.array([-1.0, 1.0, 0.0])
    qc = np.array([-1.0, 0.0, 1.0])
    P = np.empty((3, 3))
    p = np.empty(3)
    q = np.empty(3)
    n = np.empty(3)
    Jn = np.empty((3, 9))
    dN = np.empty(9)
    u = np.empty((3, 3))
    L = np.empty(3)
    for f in range(m):
        N = _corners(x, tris, f, P, p, q, n, u, L)
        for i in range(3):
            h[f, i] = N / L[i]
        if order < 1:
            continue
        n0, n1, n2 = n[0] / N, n[1] / N, n[2] / N
        _cross_rows(Jn, 0, p, q, pc, qc)
        for j in range(9):
            s = 0.0  # einsum's sum starts from +0.0 (a sum of −0 terms is +0)
            s += n0 * Jn[0, j]
            s += n1 * Jn[1, j]
            s += n2 * Jn[2, j]
            dN[j] = s
        for i in range(3):
            a, b = 3 * ((i + 1) % 3), 3 * ((i + 2) % 3)
            s = N / (L[i] * L[i])
            for j in range(9):
                dh[f, i, j] = dN[j] / L[i]
            for c in range(3):
                dh[f, i, a + c] = dN[a + c] / L[i] - s * -u[i, c]
                dh[f, i, b + c] = dN[b + c] / L[i] - s * u[i, c]


@_njit
def reduced_coordinates(dh, gpsi, fe, side, slot_ic, gpsi_ic, uses_phi, sign, slot_index, side_perm, U):
    """`bending.FaceSFF`'s reduced coordinates into U (m, 6, 21), zero on entry: the altitudes'
    gradients dh (m, 3, 9) in rows 0–2, and in row 3 + i the gradient of slot i's angle, the edge's
    ψ gradient gpsi (e, 12) (or a clamped interior edge's own side's, gpsi_ic (k, 2, 12), where
    slot_ic (m, 3) ≥ 0), taken in the face's side order (side_perm where side (m, 3) is 1), at the
    slot's dofs slot_index (3, 12), and the edge dof's ±1 (sign where uses_phi). Copies alone."""
    m = fe.shape[0]
    for f in range(m):
        for r in range(3):
            for j in range(9):
                U[f, r, j] = dh[f, r, j]
        for i in range(3):
            e, s, k = fe[f, i], side[f, i], slot_ic[f, i]
            for t in range(12):
                src = side_perm[t] if s == 1 else t
                U[f, 3 + i, slot_index[i, t]] = gpsi_ic[k, s, src] if k >= 0 else gpsi[e, src]
            U[f, 3 + i, 18 + i] = sign[f, i] if uses_phi[f, i] else 0.0


@_njit
def altitude_hessian(x, tris, coef, base, out):
    """out (m, 9, 9) = base + Σ_i coef_i ∇²h_i over each face's corners, h_i = |n| / L_i the
    altitudes (`bending._altitudes`' contraction, the same terms: ∇²h_i = ∇²N/L − (∇N∇Lᵀ +
    ∇L∇Nᵀ)/L² + 2N ∇L∇Lᵀ/L³ − N ∇²L/L², ∇²N = Jnᵀ(I − n̂n̂ᵀ)Jn/N + Σ_c n̂_c ∇²n_c)."""
    m = tris.shape[0]
    pc = np.array([-1.0, 1.0, 0.0])
    qc = np.array([-1.0, 0.0, 1.0])
    P = np.empty((3, 3))
    p = np.empty(3)
    q = np.empty(3)
    n = np.empty(3)
    Jn = np.empty((3, 9))
    PJ = np.empty((3, 9))
    dN = np.empty(9)
    dLc = np.empty(9)
    dL = np.zeros((3, 9))
    u = np.empty((3, 3))
    L = np.empty(3)
    g = np.empty(3)
    H = np.empty((9, 9))
    for f in range(m):
        N = _corners(x, tris, f, P, p, q, n, u, L)
        for c in range(3):
            n[c] /= N  # n̂ from here on
        _cross_rows(Jn, 0, p, q, pc, qc)
        for j in range(9):
            dN[j] = n[0] * Jn[0, j] + n[1] * Jn[1, j] + n[2] * Jn[2, j]
        for i in range(3):
            j, k = 3 * ((i + 1) % 3), 3 * ((i + 2) % 3)
            for c in range(3):  # the other entries of row i stay 0 (its ends are the same every face)
                dL[i, j + c] = -u[i, c]
                dL[i, k + c] = u[i, c]
        scl = 0.0
        for i in range(3):
            scl += coef[f, i] / L[i]
        # Jnᵀ (I − n̂n̂ᵀ) Jn · Σ cᵢ/Lᵢ / N
        for r in range(3):
            for j in range(9):
                PJ[r, j] = (Jn[r, j] - n[r] * dN[j]) * (scl / N)
        for i in range(9):
            for j in range(9):
                H[i, j] = Jn[0, i] * PJ[0, j] + Jn[1, i] * PJ[1, j] + Jn[2, i] * PJ[2, j]
        for c in range(3):
            g[c] = n[c] * scl
        for j in range(3):
            for l in range(3):  # noqa: E741
                _cross_add(H, j, l, pc[l] * qc[j] - pc[j] * qc[l], g)
        # −Σ cᵢ/Lᵢ² (∇N∇Lᵢᵀ + ∇Lᵢ∇Nᵀ): one rank-2 term with the vector Σ (−cᵢ/Lᵢ²) ∇Lᵢ
        for a in range(9):
            dLc[a] = 0.0
        for i in range(3):
            kc = -coef[f, i] / (L[i] * L[i])
            for a in range(9):
                dLc[a] += kc * dL[i, a]
        for a in range(9):
            for b in range(9):
                H[a, b] += dN[a] * dLc[b] + dLc[a] * dN[b]
        for i in range(3):
            # 2N cᵢ/Lᵢ³ ∇Lᵢ∇Lᵢᵀ − N cᵢ/Lᵢ² ∇²Lᵢ on the blocks of edge i's ends j, k (∇Lᵢ = ∓uᵢ there)
            j, k = 3 * ((i + 1) % 3), 3 * ((i + 2) % 3)
            kd = 2.0 * N * coef[f, i] / (L[i] * L[i] * L[i])
            pe = N * coef[f, i] / (L[i] * L[i] * L[i])
            for r in range(3):
                for c in range(3):
                    uu = u[i, r] * u[i, c]
                    v = ((1.0 if r == c else 0.0) - uu) * pe
                    d = kd * uu
                    H[j + r, j + c] += d - v
                    H[k + r, k + c] += d - v
                    H[j + r, k + c] += v - d
                    H[k + r, j + c] += v - d
        for a in range(9):
            for b in range(9):
                out[f, a, b] = base[f, a, b] + H[a, b]


@_inline
def _may_collide(rest, a, b, r2):
    """Whether vertices a and b are not surely an excluded pair (their rest distance within the
    exclusion radius, r2 its square with a margin below, so a pair at the radius counts as
    colliding)."""
    if a == b:
        return False
    dx, dy = rest[a, 0] - rest[b, 0], rest[a, 1] - rest[b, 1]
    return dx * dx + dy * dy >= r2


@_inline
def _rest_distance(rest, centre, i, a):
    """The rest distance of vertex a from item i's centre."""
    return np.sqrt((rest[a, 0] - centre[i, 0]) ** 2 + (rest[a, 1] - centre[i, 1]) ** 2)


@_inline
def _surely_excluded(centre, reach, i, j, near):
    """Whether every vertex pair of items i and j lies within the exclusion radius in rest space:
    their centres closer than `near` (the radius with a margin below `_may_collide`'s) less both
    items' reaches, so `_may_collide` would answer False for each pair (one distance instead of up
    to four)."""
    dx, dy = centre[i, 0] - centre[j, 0], centre[i, 1] - centre[j, 1]
    return np.sqrt(dx * dx + dy * dy) + reach[i] + reach[j] < near


@_inline
def _meets_in(blo, bhi, ca, i, j, cell, span):
    """Whether boxes i and j overlap (touching counts) and `cell` is the grid cell of the larger of
    their lower corners (ca: each box's lowest cell per axis), the one cell in which the pair is
    tested."""
    key = 0
    for c in range(3):
        if blo[i, c] > bhi[j, c] or blo[j, c] > bhi[i, c]:
            return False
        key = key * span[c] + max(ca[i, c], ca[j, c])
    return key == cell


@_njit
def any_candidate(lo, hi, edges, faces, rest, r2):
    """Whether some pair of the sheet's primitives could be one of ipctk's broad-phase candidates:
    two edges without a shared vertex, or a face and a vertex not its own, whose boxes overlap and
    of whose cross vertex pairs one may collide (`_may_collide`: not surely within the exclusion
    radius in rest space, `rest` (n, 2), r2 the radius squared less a margin). lo, hi (n, 3): every
    vertex's box (its swept positions, inflated); an edge's or a face's box is its vertices' union.
    Conservative: where ipctk keeps a candidate, this finds one (boxes touching on their borders
    count, and a pair is dropped only when every cross vertex pair is excluded, as ipctk's filter
    does); it may find one where ipctk keeps none. A uniform grid of cells twice the median face
    box across: a pair is tested in the one cell that holds the larger of its boxes' lower corners,
    unless it is surely excluded in rest space (`_surely_excluded`, asked first: most pairs in a cell
    are rest neighbours; on `hand_tear`'s 10k sheet a static query 8.0 → 4.3 ms, a line search's
    11.2 → 6.4 ms, a query that finds a pair 4.7 → 7.5 ms).
    Where the grid or its entries would be too many (pieces far apart, long sweeps), True: the
    answer is left to ipctk."""
    ne, nf, nv = edges.shape[0], faces.shape[0], lo.shape[0]
    n_items = ne + nf + nv  # edges, then faces, then vertices
    blo, bhi = np.empty((n_items, 3)), np.empty((n_items, 3))
    extent = np.empty(nf)
    for e in range(ne):
        for c in range(3):
            blo[e, c] = min(lo[edges[e, 0], c], lo[edges[e, 1], c])
            bhi[e, c] = max(hi[edges[e, 0], c], hi[edges[e, 1], c])
    for f in range(nf):
        extent[f] = 0.0
        for c in range(3):
            blo[ne + f, c] = min(lo[faces[f, 0], c], lo[faces[f, 1], c], lo[faces[f, 2], c])
            bhi[ne + f, c] = max(hi[faces[f, 0], c], hi[faces[f, 1], c], hi[faces[f, 2], c])
            extent[f] = max(extent[f], bhi[ne + f, c] - blo[ne + f, c])
    size = 2.0 * np.median(extent)
    for v in range(nv):
        for c in range(3):
            blo[ne + nf + v, c] = lo[v, c]
            bhi[ne + nf + v, c] = hi[v, c]
    origin = np.empty(3)
    span = np.empty(3, dtype=np.int64)
    for c in range(3):
        origin[c] = blo[:, c].min()
        span[c] = int((bhi[:, c].max() - origin[c]) / size) + 2
    ncells = span[0] * span[1] * span[2]
    if ncells > 64 * n_items:  # a sparse grid (pieces far apart)
        return True
    ca = np.empty((n_items, 3), dtype=np.int64)  # the first and last cell of every box, per axis
    cb = np.empty((n_items, 3), dtype=np.int64)
    total = 0
    for i in range(n_items):
        k = 1
        for c in range(3):
            ca[i, c] = int((blo[i, c] - origin[c]) / size)
            cb[i, c] = int((bhi[i, c] - origin[c]) / size)
            k *= cb[i, c] - ca[i, c] + 1
        total += k
    if total > 64 * n_items:  # long sweeps
        return True
    # every item's rest-space centre and the rest distance of its vertices from it at most: a pair
    # whose centres lie closer than the radius less both reaches has every cross pair excluded
    centre, reach = np.empty((n_items, 2)), np.zeros(n_items)
    for e in range(ne):
        a, b = edges[e, 0], edges[e, 1]
        for c in range(2):
            centre[e, c] = 0.5 * (rest[a, c] + rest[b, c])
        reach[e] = max(_rest_distance(rest, centre, e, a), _rest_distance(rest, centre, e, b))
    for f in range(nf):
        a, b, d = faces[f, 0], faces[f, 1], faces[f, 2]
        for c in range(2):
            centre[ne + f, c] = (rest[a, c] + rest[b, c] + rest[d, c]) / 3.0
        reach[ne + f] = max(_rest_distance(rest, centre, ne + f, a), _rest_distance(rest, centre, ne + f, b),
                            _rest_distance(rest, centre, ne + f, d))
    for v in range(nv):
        for c in range(2):
            centre[ne + nf + v, c] = rest[v, c]
    near = np.sqrt(r2) * (1.0 - 1e-9)
    first = np.zeros(ncells + 1, dtype=np.int64)  # a stable counting sort of (cell, item) by cell
    for i in range(n_items):
        for u in range(ca[i, 0], cb[i, 0] + 1):
            for v in range(ca[i, 1], cb[i, 1] + 1):
                for w in range(ca[i, 2], cb[i, 2] + 1):
                    first[(u * span[1] + v) * span[2] + w + 1] += 1
    for cell in range(ncells):
        first[cell + 1] += first[cell]
    items = np.empty(first[ncells], dtype=np.int64)
    fill = first[:-1].copy()
    for i in range(n_items):  # edges, faces, vertices: each cell's items stay in this order
        for u in range(ca[i, 0], cb[i, 0] + 1):
            for v in range(ca[i, 1], cb[i, 1] + 1):
                for w in range(ca[i, 2], cb[i, 2] + 1):
                    cell = (u * span[1] + v) * span[2] + w
                    items[fill[cell]] = i
                    fill[cell] += 1
    for cell in range(ncells):
        start, end = first[cell], first[cell + 1]
        if end - start < 2:
            continue
        nf0 = start  # the cell's first face, then its first vertex
        while nf0 < end and items[nf0] < ne:
            nf0 += 1
        nv0 = nf0
        while nv0 < end and items[nv0] < ne + nf:
            nv0 += 1
        for p in range(start, nf0):
            i = items[p]
            for q in range(p + 1, nf0):
                j = items[q]
                if _surely_excluded(centre, reach, i, j, near) or not _meets_in(blo, bhi, ca, i, j, cell, span):
                    continue
                a0, a1, b0, b1 = edges[i, 0], edges[i, 1], edges[j, 0], edges[j, 1]
                if a0 == b0 or a0 == b1 or a1 == b0 or a1 == b1:
                    continue
                if (_may_collide(rest, a0, b0, r2) or _may_collide(rest, a0, b1, r2)
                        or _may_collide(rest, a1, b0, r2) or _may_collide(rest, a1, b1, r2)):
                    return True
        for p in range(nf0, nv0):
            i = items[p]
            f = i - ne
            for q in range(nv0, end):
                j = items[q]
                if _surely_excluded(centre, reach, i, j, near) or not _meets_in(blo, bhi, ca, i, j, cell, span):
                    continue
                v = j - ne - nf
                f0, f1, f2 = faces[f, 0], faces[f, 1], faces[f, 2]
                if v == f0 or v == f1 or v == f2:
                    continue
                if _may_collide(rest, v, f0, r2) or _may_collide(rest, v, f1, r2) or _may_collide(rest, v, f2, r2):
                    return True
    return False
