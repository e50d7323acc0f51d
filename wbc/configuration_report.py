"""Manipulability analysis of one configuration: the numbers behind ``wbc analyze`` as a dict.

The 'left' and 'right' chains use the hand's LOCAL_WORLD_ALIGNED Jacobian over a ``Chain`` span
(default hip + arm, the paper's redundant 8-joint arm); 'relative' uses the relative Jacobian of the right
hand in the left-hand frame over both arms (the shared torso columns vanish, method.md 1).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from wbc.analysis.manipulability import (
    force_ellipsoid,
    inverse_condition_number,
    singular_values,
    velocity_ellipsoid,
    yoshikawa,
)
from wbc.analysis.relative import relative_jacobian
from wbc.errors import InputError
from wbc.robot import Chain, RobotModel

CHAINS = ("left", "right", "relative")


def chain_jacobian(robot: RobotModel, chain: str, span: Chain | str = Chain.HIP_ARM) -> tuple[np.ndarray, np.ndarray]:
    """The analysed Jacobian (6, k) at the last ``robot.update`` and its column indices (k,) into q.

    'relative' ignores ``span``: its columns are [left arm, right arm] (torso columns are identically zero).
    """
    if chain == "relative":
        left, right = robot.hand_frame("left"), robot.hand_frame("right")
        T_left, T_right = robot.placement(left), robot.placement(right)
        J = relative_jacobian(T_left.rotation, T_left.translation, T_right.translation, robot.jacobian(left),
                              robot.jacobian(right))
        cols = np.concatenate([robot.group_indices["left_arm"], robot.group_indices["right_arm"]])
        return J[:, cols], cols
    if chain not in CHAINS:
        raise InputError(f"chain = {chain!r}: expected one of {list(CHAINS)}")
    cols = robot.chain_indices(chain, span)
    return robot.jacobian(robot.hand_frame(chain))[:, cols], cols


def _finite_or_none(values: np.ndarray) -> list[float | None]:
    return [float(v) if np.isfinite(v) else None for v in values]


def analyze_configuration(robot: RobotModel, q: np.ndarray, chain: str = "left",
                          span: Chain | str = Chain.HIP_ARM) -> dict[str, Any]:
    """Manipulability, ellipsoids and condition numbers of ``chain`` at ``q`` (nq,), JSON-serialisable.

    Ellipsoids are translational (rows 0:3): axes in m/s per unit joint-velocity norm, descending, with
    ``ellipsoid_directions`` (3, 3) whose column i is the direction of axis i; ``force_ellipsoid_axes`` are
    the force ellipsoid's semi-axes 1/√λ_i along the same columns (None where unbounded).
    """
    robot.update(q)
    J, cols = chain_jacobian(robot, chain, span)
    J_v, J_w = J[:3], J[3:]
    vel = velocity_ellipsoid(J_v)
    force = force_ellipsoid(J_v)
    if chain == "relative":
        T = robot.placement(robot.hand_frame("left")).actInv(robot.placement(robot.hand_frame("right")))
        position, rotation, frame = T.translation, T.rotation, "left_hand"
    else:
        T = robot.placement(robot.hand_frame(chain))
        position, rotation, frame = T.translation, T.rotation, "world"
    outside = [name for name, qi, lo, hi in zip(robot.joint_names, robot.q, robot.limits.q_min,
                                                 robot.limits.q_max, strict=True) if not lo <= qi <= hi]
    return {
        "robot": robot.description.name,
        "joint_names": list(robot.joint_names),
        "q": dict(zip(robot.joint_names, map(float, robot.q), strict=True)),
        "chain": chain,
        "span": "both_arms" if chain == "relative" else Chain(span).value,
        "chain_joints": [robot.joint_names[i] for i in cols],
        "manipulability": yoshikawa(J),
        "manipulability_translational": yoshikawa(J_v),
        "manipulability_rotational": yoshikawa(J_w),
        "singular_values": singular_values(J).tolist(),
        "ellipsoid_axes": vel.axes.tolist(),
        "ellipsoid_directions": vel.directions.tolist(),
        "force_ellipsoid_axes": _finite_or_none(force.axes),
        "inverse_condition_number": inverse_condition_number(J),
        "inverse_condition_number_translational": inverse_condition_number(J_v),
        "hand_frame": frame,
        "hand_position": position.tolist(),
        "hand_rotation": rotation.tolist(),
        "joints_outside_limits": outside,
    }
