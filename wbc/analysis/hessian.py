"""Kinematic Hessian of a LOCAL_WORLD_ALIGNED frame Jacobian (method.md 8).

H_k = ∂J/∂q_k (6, n) for a Jacobian J = [a_i; ω_i] whose columns follow Pinocchio's velocity order, so
that a joint's ancestors come before it, and whose columns are zero for joints that do not move the frame.
Then, for the joints of the frame's chain (totally ordered along it):

    ∂ω_i/∂q_k = ω_k × ω_i      if k < i, else 0
    ∂a_i/∂q_k = ω_k × a_i      if k ≤ i
              = ω_i × a_k      if i < k

Off-chain columns contribute zeros automatically. Prismatic joints enter through ω = 0. Valid only for
LOCAL_WORLD_ALIGNED Jacobians (Pinocchio's ``getFrameKinematicHessian`` is the cross-check in the tests).
"""

from __future__ import annotations

import numpy as np


def kinematic_hessian(J: np.ndarray) -> np.ndarray:
    """Kinematic Hessian H of shape (n, 6, n) with H[k] = ∂J/∂q_k, from an LWA Jacobian J of shape (6, n).

    The columns of J must be a subset of the robot's joints in ascending Pinocchio order (any chain of
    ``RobotModel.chain_indices`` or the full nv); the result is then the Hessian restricted to them.
    """
    J = np.asarray(J, dtype=float)
    a = J[:3].T  # (n, 3) linear columns
    w = J[3:].T  # (n, 3) angular columns
    n = J.shape[1]
    # cross[k, i] = ω_k × x_i, shapes (n, n, 3)
    w_x_a = np.cross(w[:, None, :], a[None, :, :])
    w_x_w = np.cross(w[:, None, :], w[None, :, :])
    k_idx, i_idx = np.indices((n, n))
    linear = np.where((k_idx <= i_idx)[..., None], w_x_a, w_x_a.transpose(1, 0, 2))  # [k, i] -> ω_i × a_k
    angular = np.where((k_idx < i_idx)[..., None], w_x_w, 0.0)
    H = np.empty((n, 6, n))
    H[:, :3, :] = linear.transpose(0, 2, 1)
    H[:, 3:, :] = angular.transpose(0, 2, 1)
    return H
