"""Kinematic Hessian of a LOCAL_WORLD_ALIGNED frame Jacobian (method.md 8).

H_k = ∂J/∂q_k (6, n) for a Jacobian J = [a_i; ω_i] whose columns follow Pinocchio's velocity order, so
that a joint's ancestors come before it, and whose columns are zero for joints that do not move the frame.
Then, for the joints of the frame's chain (totally ordered along it):

    ∂ω_i/∂q_k = ω_k × ω_i      if k < i, else 0
    ∂a_i/∂q_k = ω_k × a_i      if k ≤ i
              = ω_i × a_k      if i < k

Off-chain columns contribute zeros automatically. Prismatic joints enter through ω = 0. Valid only for
LOCAL_WORLD_ALIGNED Jacobians; the tests check it against central differences of Pinocchio's Jacobian.
"""

from __future__ import annotations

import numpy as np

# _SKEW maps ω (3,) to the flattened [ω]× (9,), so all cross products of a tick are one matrix product.
_SKEW = np.zeros((3, 9))
for _i, _j, _l, _sign in ((0, 1, 2, -1), (0, 2, 1, 1), (1, 0, 2, 1), (1, 2, 0, -1), (2, 0, 1, -1), (2, 1, 0, 1)):
    _SKEW[_l, 3 * _i + _j] = _sign


class ChainHessian:
    """H[k] = ∂J_chain/∂q_path[k], shape (p, rows, m), from the frame's LWA Jacobian over ``path`` (6, p).

    ``path`` (p,) and ``chain`` (m,) are ascending velocity indices with ``chain`` ⊆ ``path``: the
    differentiation variables are every joint that moves the frame (an upstream joint outside the chain
    still moves the chain's columns), the columns only the chain's. ``angular=False`` returns the
    translational rows only (rows = 3). The masks are built once, so a call costs a few microseconds.
    """

    def __init__(self, path: np.ndarray, chain: np.ndarray, angular: bool = True) -> None:
        self.sub = np.searchsorted(path, chain)
        self._all = self.sub.size == np.asarray(path).size
        k = np.arange(np.asarray(path).size)[:, None, None]
        i = np.arange(np.asarray(path).size)[None, None, :]
        self._at_or_before = k <= i  # (p, 1, p): k ≼ i
        self._before = (k < i).astype(float)  # k ≺ i
        self.angular = angular

    def __call__(self, J_path: np.ndarray) -> np.ndarray:
        p = J_path.shape[1]
        a, w = J_path[:3], J_path[3:]
        skew = (w.T @ _SKEW).reshape(3 * p, 3)  # rows (k, r): [ω_k]×
        w_x_a = (skew @ a).reshape(p, 3, p)  # [k, :, i] = ω_k × a_i; its (i, :, k) transpose is ω_i × a_k
        H = np.where(self._at_or_before, w_x_a, w_x_a.transpose(2, 1, 0))
        if self.angular:
            H = np.concatenate((H, (skew @ w).reshape(p, 3, p) * self._before), axis=1)
        return H if self._all else H[:, :, self.sub]


def kinematic_hessian(J: np.ndarray) -> np.ndarray:
    """Kinematic Hessian H of shape (n, 6, n) with H[k] = ∂J/∂q_k, from an LWA Jacobian J of shape (6, n).

    The columns of J must be a subset of the robot's joints in ascending Pinocchio order (any chain of
    ``RobotModel.chain_indices`` or the full nv); the result is then the Hessian restricted to them.
    """
    J = np.asarray(J, dtype=float)
    columns = np.arange(J.shape[1])
    return ChainHessian(columns, columns)(J)
