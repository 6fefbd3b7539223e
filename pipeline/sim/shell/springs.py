"""Spring grips (`[[loads.grip]] stiffness`): a grip whose nodes are pulled towards their targets by
springs instead of being prescribed, a compliant hand or a testing machine's load train.

A grip of total stiffness k spreads it over its nodes by lumped area, kᵢ = k Aᵢ / Σ A, so that a
common translation of its nodes by d costs ½ k |d|² whatever the mesh. The term has Newton's
barrier interface (pipeline.sim.shell.newton: `terms(x, order)` and `max_step(x, dx)`): energy
½ Σ kᵢ |xᵢ − tᵢ|², gradient kᵢ (xᵢ − tᵢ), Hessian diag(kᵢ) per coordinate; it never limits a step.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp


@dataclass(frozen=True)
class GripSprings:
    """nodes (k,) unique node indices, stiffness (k,) N/m per node, target (k, 3) m; n_nodes the
    sheet's node count."""

    nodes: np.ndarray
    stiffness: np.ndarray
    target: np.ndarray
    n_nodes: int

    def terms(self, x: np.ndarray, order: int):
        """Energy (J), and with order ≥ 1 the gradient (3n,), with order 2 the Hessian (3n, 3n)."""
        d = x[self.nodes] - self.target
        value = 0.5 * float(np.sum(self.stiffness[:, None] * d * d))
        grad = hess = None
        dofs = (3 * self.nodes[:, None] + np.arange(3)[None, :]).ravel()
        if order >= 1:
            grad = np.zeros(3 * self.n_nodes)
            grad[dofs] = (self.stiffness[:, None] * d).ravel()
        if order >= 2:
            diag = np.zeros(3 * self.n_nodes)
            diag[dofs] = np.repeat(self.stiffness, 3)
            hess = sp.diags(diag, format="csr")
        return value, grad, hess

    def max_step(self, x: np.ndarray, dx: np.ndarray) -> float:
        return 1.0

    def force(self, x: np.ndarray) -> np.ndarray:
        """(n, 3) N: the springs' force on the sheet, kᵢ (tᵢ − xᵢ) at their nodes, 0 elsewhere."""
        out = np.zeros((self.n_nodes, 3))
        out[self.nodes] = self.stiffness[:, None] * (self.target - x[self.nodes])
        return out


def _per_node(scene, per_grip: list, none, grip: np.ndarray) -> np.ndarray:
    """(n,) the value of each node's [[loads.grip]] entry in `per_grip` (`none` for nodes of no grip).
    grip: (n,) entry per node (−1: none)."""
    return np.array(per_grip + [none])[np.where(grip >= 0, grip, len(scene.loads.grip))]


def spring_stiffness(scene, grip: np.ndarray, area: np.ndarray) -> np.ndarray:
    """(n,) N/m per node: each spring grip's `stiffness` split over its nodes by lumped area (0 for
    nodes of no spring grip). grip: (n,) entry of [[loads.grip]] per node (−1: none); area: (n,) m²."""
    label = np.where(grip >= 0, grip, len(scene.loads.grip))
    total = np.bincount(label, weights=area, minlength=len(scene.loads.grip) + 1)
    share = np.divide(area, total[label], out=np.zeros_like(area), where=total[label] > 0)
    return _per_node(scene, [g.stiffness or 0.0 for g in scene.loads.grip], 0.0, grip) * share


def rigid_grips(scene, grip: np.ndarray) -> np.ndarray:
    """(n,) bool: nodes of grips without `stiffness` (prescribed)."""
    return _per_node(scene, [g.stiffness is None for g in scene.loads.grip], False, grip)


def clamping_grips(scene, grip: np.ndarray) -> np.ndarray:
    """(n,) bool: nodes of grips that clamp the director (rigid and never turning, so +z stays its
    normal): a spring grip or a turning one holds its nodes only."""
    from pipeline.sim.loads import rotates

    return _per_node(scene, [g.stiffness is None and not rotates(g) for g in scene.loads.grip], False, grip)
