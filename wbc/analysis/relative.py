"""Relative (dual-arm) Jacobian of the right hand in the left-hand frame (paper eqs 5-8, method.md 1).

The coordinated task treats both arms as one chain from the left hand (the reference) to the right hand.
With T_LR = T_WL⁻¹ T_WR and body (LOCAL) Jacobians J^b_L, J^b_R (6, n):

    J^b_rel = J^b_R − Ad(T_LR⁻¹) J^b_L          body twist of T_LR, in right-hand axes
    J_rel   = blkdiag(R_LR, R_LR) J^b_rel        [ṗ_LR^L; ω_LR^L], in left-hand axes

This is the adjoint form of the Jamisola–Roberts relative Jacobian −Ψ(r^L) Ω J_L + Ω J_R (same matrix);
the columns of joints shared by both hands (hip, base) vanish identically (method.md 1: P eq 7's zero block
is exact). Paper eq 8's manipulability is ``yoshikawa(J_rel)``.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin


def relative_jacobian(
    T_world_left: pin.SE3, T_world_right: pin.SE3, J_left_local: np.ndarray, J_right_local: np.ndarray
) -> np.ndarray:
    """J_rel (6, n): [ṗ_LR^L; ω_LR^L] = J_rel q̇, from the hands' placements and LOCAL Jacobians (6, n)."""
    T_left_right = T_world_left.actInv(T_world_right)
    J_body = J_right_local - T_left_right.inverse().toActionMatrix() @ J_left_local
    R = T_left_right.rotation
    out = np.empty_like(J_body)
    out[:3] = R @ J_body[:3]
    out[3:] = R @ J_body[3:]
    return out


def relative_placement(T_world_left: pin.SE3, T_world_right: pin.SE3) -> pin.SE3:
    """T_LR = T_WL⁻¹ T_WR: the right hand's placement in the left-hand frame."""
    return T_world_left.actInv(T_world_right)
