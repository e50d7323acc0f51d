"""Relative (dual-arm) Jacobian of the right hand in the left-hand frame (paper eqs 5-8, method.md 1).

The coordinated task treats both arms as one chain from the left hand (the reference) to the right hand.
With the LOCAL_WORLD_ALIGNED Jacobians J_L, J_R (6, n) of the hands, R = R_world_left and r = p_R − p_L
(world axes), in the Jamisola–Roberts form

    J_rel = Ω (J_R − Ψ(r) J_L),    Ω = blkdiag(Rᵀ, Rᵀ),    Ψ(r) = [[I, −[r]×], [0, I]]

so [ṗ_LR^L; ω_LR^L] = J_rel q̇ in left-hand axes. It equals the adjoint form blkdiag(R_LR, R_LR)(J^b_R −
Ad(T_LR⁻¹) J^b_L) of the LOCAL Jacobians (same matrix, tested); the columns of joints shared by both hands
(hip, base) vanish identically (method.md 1: P eq 7's zero block is exact). Paper eq 8's manipulability is
``yoshikawa(J_rel)``. ``RelativeFrameTask`` and ``wbc analyze --chain relative`` both use this one formula.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from numba import njit


@njit(cache=True)
def relative_jacobian(R_world_left: np.ndarray, p_world_left: np.ndarray, p_world_right: np.ndarray,
                      J_left: np.ndarray, J_right: np.ndarray) -> np.ndarray:
    """J_rel (6, n) = Ω (J_R − Ψ(r) J_L), rows [ṗ_LR^L; ω_LR^L] (m/s, rad/s per unit q̇, left-hand axes), from
    R_world_left (3, 3), the hands' world positions (3,) (m) and their LWA Jacobians J_left, J_right (6, n).

    Compiled (numba): the difference, the Ψ shift and the rotation by Rᵀ are one pass over the columns, with
    no (6, n) temporaries; ``.py_func`` is the same code in Python."""
    r0 = p_world_right[0] - p_world_left[0]
    r1 = p_world_right[1] - p_world_left[1]
    r2 = p_world_right[2] - p_world_left[2]
    out = np.empty((6, J_right.shape[1]))
    for j in range(J_right.shape[1]):
        w0, w1, w2 = J_left[3, j], J_left[4, j], J_left[5, j]
        # the Ψ(r) shift is r × ω_L: rotating the left hand sweeps the right hand's position in left-hand axes
        v0 = J_right[0, j] - J_left[0, j] + (r1 * w2 - r2 * w1)
        v1 = J_right[1, j] - J_left[1, j] + (r2 * w0 - r0 * w2)
        v2 = J_right[2, j] - J_left[2, j] + (r0 * w1 - r1 * w0)
        w0, w1, w2 = J_right[3, j] - w0, J_right[4, j] - w1, J_right[5, j] - w2
        for i in range(3):
            out[i, j] = R_world_left[0, i] * v0 + R_world_left[1, i] * v1 + R_world_left[2, i] * v2
            out[3 + i, j] = R_world_left[0, i] * w0 + R_world_left[1, i] * w1 + R_world_left[2, i] * w2
    return out


def relative_placement(T_world_left: pin.SE3, T_world_right: pin.SE3) -> pin.SE3:
    """T_LR = T_WL⁻¹ T_WR: the right hand's placement in the left-hand frame."""
    return T_world_left.actInv(T_world_right)
