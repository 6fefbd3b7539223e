"""Shared builders for the shell tests (defined once here): the paper constants, energies on grid
and jittered meshes, lifted and bent states, the linear plate solve with the flat-state Hessian and
the scikit-fem Morley oracle."""
from __future__ import annotations

import numpy as np
import scipy.sparse.linalg as spl

from pipeline.sim.fem import plane_stress_matrix
from pipeline.sim.mesh import grid_mesh, jittered_mesh
from pipeline.sim.shell.energy import ShellEnergy

E, NU, T = 4e9, 0.3, 1e-4  # Pa, -, m: SHELL.md's plate


def plate_rigidity(E: float = E, nu: float = NU, t: float = T) -> float:
    """D = E t³ / (12 (1 − ν²)), N·m."""
    return E * t**3 / (12.0 * (1.0 - nu**2))


def mesh_of(kind: str, width: float, height: float, res: int, seed: int = 0):
    """A "grid" (alternating diagonals) or "jittered" (Delaunay, jitter 0.3 cells) mesh."""
    if kind == "grid":
        return grid_mesh(width, height, res)
    return jittered_mesh(width, height, res, 0.3, np.random.default_rng(seed))


def energy_on(mesh, nu: float = NU, clamp=None, D=None, t: float = T) -> ShellEnergy:
    """ShellEnergy on a mesh; clamp: predicate on (k, 2) rest points selecting clamped boundary edges."""
    D = plane_stress_matrix(E, nu) if D is None else D
    energy = ShellEnergy(mesh.rest, mesh.tris, D, t)
    if clamp is None:
        return energy
    return ShellEnergy(mesh.rest, mesh.tris, D, t, clamped_edges=energy.topology.boundary_edges_where(mesh.rest, clamp))


def lifted(rest: np.ndarray) -> np.ndarray:
    """(n, 3) rest positions at z = 0."""
    return np.column_stack([rest, np.zeros(len(rest))])


def lumped_area(energy: ShellEnergy) -> np.ndarray:
    """(n,) a third of every adjacent triangle's rest area, m²."""
    return np.bincount(energy.tris.ravel(), weights=np.repeat(energy.area / 3.0, 3), minlength=energy.n_vertices)


def linear_deflection(energy: ShellEnergy, pressure: float, fixed_vertices: np.ndarray) -> np.ndarray:
    """(n,) deflection w (m) of the flat sheet under a uniform `pressure` (Pa, along +z, as nodal
    forces by lumped area), from the Hessian at the flat state: w = 0 at `fixed_vertices` (bool (n,)),
    clamped edge dofs fixed, every other edge dof free."""
    n = energy.n_vertices
    q0 = energy.initial_dofs(lifted(energy.rest), relax=False)
    H = energy.evaluate(q0, 2, project=False).hess
    free = np.zeros(energy.n_dofs, dtype=bool)
    free[3 * np.flatnonzero(~fixed_vertices) + 2] = True
    free[3 * n + np.flatnonzero(~energy.clamped)] = True
    f = np.zeros(energy.n_dofs)
    f[2:3 * n:3] = pressure * lumped_area(energy)
    idx = np.flatnonzero(free)
    u = np.zeros(energy.n_dofs)
    u[idx] = spl.spsolve(H[idx][:, idx].tocsc(), f[idx])
    return u[2:3 * n:3]


def morley_deflection(mesh, pressure: float, clamped: bool, nu: float = NU) -> np.ndarray:
    """(n,) vertex deflections of scikit-fem's ElementTriMorley Kirchhoff plate (the linear oracle)
    on the same triangles, same lumped nodal load, w = 0 on the boundary (and ∂w/∂n = 0 if clamped)."""
    from skfem import Basis, BilinearForm, ElementTriMorley, MeshTri, asm, condense, solve
    from skfem.helpers import dd, ddot, eye, trace

    @BilinearForm
    def bending(u, v, w):
        def moment(K):  # plane-stress law on the curvature
            return E / (1 + nu) * (K + nu / (1 - nu) * eye(trace(K), 2))
        return T**3 / 12.0 * ddot(moment(dd(u)), dd(v))

    basis = Basis(MeshTri(mesh.rest.T.copy(), mesh.tris.T.copy()), ElementTriMorley())
    K = asm(bending, basis)
    rest, tris = mesh.rest, mesh.tris
    d1, d2 = rest[tris[:, 1]] - rest[tris[:, 0]], rest[tris[:, 2]] - rest[tris[:, 0]]
    area = 0.5 * np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])
    f = np.zeros(basis.N)
    f[basis.nodal_dofs[0]] = pressure * np.bincount(tris.ravel(), weights=np.repeat(area / 3, 3), minlength=len(rest))
    fixed = basis.get_dofs().all() if clamped else basis.get_dofs().all("u")
    w = solve(*condense(K, f, D=fixed))
    return w[basis.nodal_dofs[0]]


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """(3, 3) a random proper rotation."""
    Q, R = np.linalg.qr(rng.normal(size=(3, 3)))
    Q = Q * np.sign(np.diag(R))
    return Q if np.linalg.det(Q) > 0 else -Q


def cylinder(rest: np.ndarray, radius: float, angle: float) -> np.ndarray:
    """(n, 3) the sheet (centred rest coordinates) rolled isometrically onto a cylinder of `radius`
    m, curving along the rest direction at `angle` rad (its axis along the perpendicular)."""
    d = np.array([np.cos(angle), np.sin(angle)])
    dp = np.array([-d[1], d[0]])
    s, r = rest @ d, rest @ dp
    x = np.zeros((len(rest), 3))
    x[:, :2] = r[:, None] * dp + (radius * np.sin(s / radius))[:, None] * d
    x[:, 2] = radius * (1.0 - np.cos(s / radius))
    return x
