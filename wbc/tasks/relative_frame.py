"""Pose of the right hand in the left-hand frame, T_left_right (paper eqs 5-8, method.md 1; coordinated task).

Holding an object between the hands means holding T_left_right = T_world_left⁻¹ T_world_right constant while
both hands move. Error (6,) (or 3 rows in 'position' / 'orientation' mode), in left-hand axes:

    e_p = p_left_right − p_left_target                     metres
    e_R = log₃(R_left_right · R_left_targetᵀ)              radians

Jacobian: the relative Jacobian J_rel (6, nv) of method.md 1, [ṗ_LR^L; ω_LR^L] = J_rel q̇, in the
Jamisola–Roberts form J_rel = Ω(J_R − Ψ(r)J_L) of ``wbc.analysis.relative.relative_jacobian``; then
∂e_p/∂q = J_rel,v and ∂e_R/∂q = Jlog₃(R_err)ᵀ J_rel,ω (as in ``wbc.tasks.frame``). The columns of the shared
torso joints vanish identically (method.md 1).

Feed-forward (``wbc.tasks.task``): a moving target has the relative twist ν* = [v*; ω*] in left-hand axes
(ṗ_left_target = v*, Ṙ_left_target = [ω*]× R_left_target, the convention of J_rel), and ṙ = [v*; Jlog₃(R_err) ω*]
as in ``wbc.tasks.frame``.

Mapping to mink's ``RelativeFrameTask(frame=right hand, root=left hand)``: mink uses
e_mink = log₆(T_target⁻¹ T_left_right) with J_mink = Jlog₆(·)(J^b_R − Ad(T_left_right⁻¹) J^b_L) — note the
sign is opposite to mink's FrameTask. Exactly, e_mink = +log₆(SE3(R*ᵀ exp₃(e_R) R*, R*ᵀ e_p)).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from wbc.analysis.relative import relative_jacobian
from wbc.errors import InputError
from wbc.robot import RobotModel
from wbc.tasks.frame import (
    check_target,
    check_twist,
    pose_error_and_jacobian,
    pose_objective,
    pose_rows,
    pose_target_rate,
    row_weights,
    saturated_pose_error,
)
from wbc.tasks.task import MAX_POSITION_ERROR, Objective, Task, check_limit


class RelativeFrameTask(Task):
    """Drive T_left_right (the ``frame`` in the ``root`` frame; default right hand in left hand) to a target.

    Args:
        robot: the model.
        frame, root: frame names (default the right and the left hand tip).
        position_weight, orientation_weight: 1/m², 1/rad², a number or 3 values (root axes).
        mode: 'pose', 'position' or 'orientation'.
        max_position_error: m, the relative position error the QP term uses is saturated at it.
    """

    def __init__(self, robot: RobotModel, position_weight: float | np.ndarray = 1.0,
                 orientation_weight: float | np.ndarray = 1.0, mode: str = "pose", frame: str | None = None,
                 root: str | None = None, gain: float = 1.0, lm_damping: float = 0.0,
                 name: str | None = None, max_position_error: float = MAX_POSITION_ERROR) -> None:
        name = name or "RelativeFrameTask"
        self.max_position_error = check_limit(max_position_error, f"{name}.max_position_error")
        self.frame = frame or robot.hand_frame("right")
        self.root = root or robot.hand_frame("left")
        self.mode = mode
        self._rows = pose_rows(robot, name, mode, {"frame": self.frame, "root": self.root})
        super().__init__(row_weights(position_weight, orientation_weight, self._rows, name), gain, lm_damping,
                         name)
        self.p_left_target: np.ndarray | None = None
        self.R_left_target: np.ndarray | None = None
        self.twist_left_target: np.ndarray | None = None  # (6,) [v; ω] m/s, rad/s, root axes; None: at rest

    def set_target(self, target: pin.SE3 | np.ndarray, rotation: np.ndarray | None = None,
                   velocity: np.ndarray | None = None) -> None:
        """Target T_left_target as ``pin.SE3``, or a position (3,) (+ rotation (3, 3)) in root axes.

        ``velocity``: the target's relative twist, (3,) v (m/s) or (6,) [v; ω] (m/s, rad/s) in root axes (module
        docstring), held until the next ``set_target`` (None: at rest).
        """
        p, R = check_target(target, rotation, f"{self.name}.target")
        twist = None if velocity is None else check_twist(velocity, f"{self.name}.velocity")
        self.p_left_target = p
        if R is not None:
            self.R_left_target = R
        self.twist_left_target = twist

    def set_target_from_configuration(self, robot: RobotModel) -> None:
        """Target = the current relative pose (hold what the hands grasp)."""
        self.set_target(robot.placement(self.root).actInv(robot.placement(self.frame)))

    def _check_target(self) -> np.ndarray:
        """R_left_target (identity in 'position' mode), or an ``InputError`` when the target is not set."""
        if self.p_left_target is None:
            raise InputError(f"{self.name}.target: not set (call set_target)")
        if self.R_left_target is None and self.mode != "position":
            raise InputError(f"{self.name}.target.rotation: not set, required in mode {self.mode!r}")
        return self.R_left_target if self.R_left_target is not None else np.eye(3)

    def _relative(self, robot: RobotModel) -> tuple[pin.SE3, np.ndarray]:
        """(T_left_right, J_rel (6, nv) in root axes) at the last ``robot.update``."""
        T_left, T_right = robot.placement(self.root), robot.placement(self.frame)
        J_rel = relative_jacobian(T_left.rotation, T_left.translation, T_right.translation,
                                  robot.jacobian(self.root), robot.jacobian(self.frame))
        return T_left.actInv(T_right), J_rel

    def relative_jacobian(self, robot: RobotModel) -> np.ndarray:
        """J_rel (6, nv) in root axes (method.md 1)."""
        return self._relative(robot)[1]

    def compute_error_and_jacobian(self, robot: RobotModel) -> tuple[np.ndarray, np.ndarray]:
        R_left_target = self._check_target()
        T_left_right, J_rel = self._relative(robot)
        return pose_error_and_jacobian(T_left_right.rotation, T_left_right.translation, J_rel, R_left_target,
                                       self.p_left_target, self._rows)

    def saturated_error(self, e: np.ndarray) -> np.ndarray:
        return saturated_pose_error(e, self._rows, self.max_position_error)

    def target_rate(self, robot: RobotModel) -> np.ndarray | None:
        if self.twist_left_target is None:
            return None
        R_left_target = self._check_target()
        J_log = None
        if self._rows.stop == 6:
            R_left_right = robot.placement(self.root).actInv(robot.placement(self.frame)).rotation
            J_log = pin.Jlog3(R_left_right @ R_left_target.T)
        return pose_target_rate(J_log, self.twist_left_target, self._rows)

    def compute_qp_objective(self, robot: RobotModel) -> Objective:
        R_left_target = self.R_left_target
        if R_left_target is None or self.p_left_target is None:  # not set, or a position target without rotation
            R_left_target = self._check_target()
        T_left_right, J_rel = self._relative(robot)
        return pose_objective(self, self._rows, T_left_right.rotation, T_left_right.translation, J_rel, R_left_target,
                              self.p_left_target, twist=self.twist_left_target)

    def compute_error(self, robot: RobotModel) -> np.ndarray:
        return self.compute_error_and_jacobian(robot)[0]

    def compute_jacobian(self, robot: RobotModel) -> np.ndarray:
        return self.compute_error_and_jacobian(robot)[1]
