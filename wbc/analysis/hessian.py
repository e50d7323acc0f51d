"""Kinematic Hessian of a LOCAL_WORLD_ALIGNED frame Jacobian (method.md 8).

H_k = ∂J/∂q_k (6, n) for a Jacobian J = [a_i; ω_i] whose columns follow Pinocchio's velocity order, so
that a joint's ancestors come before it, and whose columns are zero for joints that do not move the frame.
Then, for the joints of the frame's chain (totally ordered along it):

    ∂ω_i/∂q_k = ω_k × ω_i      if k < i, else 0
    ∂a_i/∂q_k = ω_k × a_i      if k ≤ i
              = ω_i × a_k      if i < k

Off-chain columns contribute zeros automatically. Prismatic joints enter through ω = 0. Valid only for
LOCAL_WORLD_ALIGNED Jacobians; the tests check it against central differences of Pinocchio's Jacobian.
The formula is the kernel ``chain_hessian``, which ``ChainHessian`` and ``kinematic_hessian`` call.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def chain_hessian(J_path: np.ndarray, columns: np.ndarray, out: np.ndarray) -> np.ndarray:
    """H[k] = ∂J_chain/∂q_path[k] (method.md 8) into out (p, rows, m), returned, from the LWA Jacobian J_path
    (6, p) over the path's joints (ascending velocity indices) and the positions ``columns`` (m,) of the chain's
    joints among them (ascending). ``out`` with rows = 3 takes the translational rows only, with rows = 6 both:

        ∂a_i/∂q_k = ω_k × a_i (k ≤ i),  ω_i × a_k (i < k);   ∂ω_i/∂q_k = ω_k × ω_i (k < i), else 0

    Compiled (numba); ``.py_func`` is the same code in Python."""
    angular = out.shape[1] == 6
    for k in range(J_path.shape[1]):
        for c in range(columns.shape[0]):
            i = columns[c]
            # both branches of ∂a_i/∂q_k are ω_s × a_t with s the earlier joint of the two, t the later
            s, t = (k, i) if k <= i else (i, k)
            out[k, 0, c] = J_path[4, s] * J_path[2, t] - J_path[5, s] * J_path[1, t]
            out[k, 1, c] = J_path[5, s] * J_path[0, t] - J_path[3, s] * J_path[2, t]
            out[k, 2, c] = J_path[3, s] * J_path[1, t] - J_path[4, s] * J_path[0, t]
            if not angular:
                continue
            if k < i:
                out[k, 3, c] = J_path[4, k] * J_path[5, i] - J_path[5, k] * J_path[4, i]
                out[k, 4, c] = J_path[5, k] * J_path[3, i] - J_path[3, k] * J_path[5, i]
                out[k, 5, c] = J_path[3, k] * J_path[4, i] - J_path[4, k] * J_path[3, i]
            else:
                out[k, 3, c] = 0.0
                out[k, 4, c] = 0.0
                out[k, 5, c] = 0.0
    return out


class ChainHessian:
    """H[k] = ∂J_chain/∂q_path[k], shape (p, rows, m), from the frame's LWA Jacobian over ``path`` (6, p)
    (``chain_hessian``, method.md 8).

    ``path`` (p,) and ``chain`` (m,) are ascending velocity indices with ``chain`` ⊆ ``path``: the
    differentiation variables are every joint that moves the frame (an upstream joint outside the chain
    still moves the chain's columns), the columns only the chain's. ``angular=False`` returns the
    translational rows only (rows = 3).
    """

    def __init__(self, path: np.ndarray, chain: np.ndarray, angular: bool = True) -> None:
        self.sub = np.searchsorted(path, chain)
        self.shape = (np.asarray(path).size, 6 if angular else 3, self.sub.size)

    def __call__(self, J_path: np.ndarray) -> np.ndarray:
        return chain_hessian(J_path, self.sub, np.empty(self.shape))


def kinematic_hessian(J: np.ndarray) -> np.ndarray:
    """Kinematic Hessian H of shape (n, 6, n) with H[k] = ∂J/∂q_k, from an LWA Jacobian J of shape (6, n).

    The columns of J must be a subset of the robot's joints in ascending Pinocchio order (any chain of
    ``RobotModel.chain_indices`` or the full nv); the result is then the Hessian restricted to them.
    """
    J = np.asarray(J, dtype=float)
    columns = np.arange(J.shape[1])
    return ChainHessian(columns, columns)(J)
