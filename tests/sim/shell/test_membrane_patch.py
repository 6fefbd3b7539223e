"""In-plane small-strain patch test: the membrane Hessian at rest equals today's linear CST, and a
linear displacement field gives the same constant stress on every element (the exact Green strain
of the affine map, which is the CST stress to first order)."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.sim.fem import cst_stiffness, elasticity_matrix, element_stress
from pipeline.sim.material import Orthotropic
from pipeline.sim.shell.energy import ShellEnergy
from tests.sim.shell.cases import E, NU, T, lifted, mesh_of

LAW = Orthotropic(E1=E * 1.5, E2=E / 1.5, nu12=NU * 1.5, nu21=NU / 1.5, G12=E / (2 * (1 + NU)), angle=0.4)


@pytest.mark.parametrize("law", [None, LAW])
@pytest.mark.parametrize("kind", ["grid", "jittered"])
def test_rest_hessian_in_plane_block_is_the_cst_stiffness(kind, law):
    mesh = mesh_of(kind, 0.1, 0.07, 6, seed=5)
    scale = np.random.default_rng(0).uniform(0.7, 1.3, len(mesh.tris))  # a formation factor
    Ke, dofs = cst_stiffness(mesh.rest, mesh.tris, E, NU, T, law, scale)
    n = len(mesh.rest)
    K2 = np.zeros((2 * n, 2 * n))
    np.add.at(K2, (dofs[:, :, None], dofs[:, None, :]), Ke)
    D = elasticity_matrix(E, NU, law)
    energy = ShellEnergy(mesh.rest, mesh.tris, D[None] * scale[:, None, None], T)
    H = energy.evaluate(energy.initial_dofs(lifted(mesh.rest), relax=False), 2, project=False,
                        terms=("membrane",)).hess.toarray()
    inplane = (3 * np.arange(n)[:, None] + np.arange(2)).ravel()
    assert np.abs(H[np.ix_(inplane, inplane)] - K2).max() <= 1e-8 * np.abs(K2).max()
    z = 3 * np.arange(n) + 2
    assert np.abs(H[np.ix_(z, z)]).max() <= 1e-8 * np.abs(K2).max()  # no out-of-plane stiffness at rest


@pytest.mark.parametrize("kind", ["grid", "jittered"])
def test_linear_displacement_gives_the_constant_cst_stress(kind):
    mesh = mesh_of(kind, 0.1, 0.07, 6, seed=6)
    D = LAW.matrix()
    energy = ShellEnergy(mesh.rest, mesh.tris, D, T)
    G = np.array([[2e-4, -1e-4], [3e-4, -2e-4]])  # displacement gradient
    u = mesh.rest @ G.T
    S = energy.membrane_stress(lifted(mesh.rest + u))
    Ex = 0.5 * (G + G.T + G.T @ G)  # Green strain of the affine map, exact
    exact = D @ np.array([Ex[0, 0], Ex[1, 1], 2 * Ex[0, 1]])
    np.testing.assert_allclose(S, np.tile(exact, (len(mesh.tris), 1)), rtol=1e-9, atol=1e-9 * np.abs(exact).max())
    sigma = element_stress(mesh.rest, mesh.tris, u, E, NU, LAW)  # today's CST: the linear part
    cst = np.stack([sigma[:, 0, 0], sigma[:, 1, 1], sigma[:, 0, 1]], axis=1)
    # the two differ by D times the quadratic part ½GᵀG of the strain: |G|² ~ 1e-7 against |G| ~ 3e-4
    assert np.abs(S - cst).max() <= 2e-3 * np.abs(cst).max()
    assert np.abs(S - cst).max() > 0.0
