"""Pose of a frame in the world (method.md 0: LWA working Jacobian; the paper's non-coordinated hand task).

Error (k,) with k = 6, 3 or 3 for ``mode`` 'pose', 'position' or 'orientation', rows [position; rotation]:

    e_p = p_world_frame − p_world_target                   (3,) metres, world axes
    e_R = log₃(R_world_frame · R_world_targetᵀ)            (3,) radians, world axes

so e = 0 at the target and, with the LWA Jacobian [J_v; J_ω] of the frame (6, nv),

    ∂e_p/∂q = J_v,    ∂e_R/∂q = Jlog₃(R_err)ᵀ J_ω          (Jlog₃ = right-Jacobian inverse of SO(3);
                                                             its transpose is the left one, since the
                                                             world angular velocity perturbs R_err on the left)

Feed-forward (``wbc.tasks.task``, method.md 10): a target moving with world twist ν* = [v*; ω*] (m/s, rad/s;
ṗ* = v*, Ṙ* = [ω*]× R*) changes the error at ∂e/∂t = −ṙ with

    ṙ_p = v*,    ṙ_R = Jlog₃(R_err) ω*                    (R_err = R R*ᵀ moves by −ω* on the right:
                                                             Jlog₃ itself here, its transpose for the frame)

the exact rate, = ω* at zero error.

Position and rotation are decoupled and both live in world axes, so a zero orientation weight gives an exact
position-only task and per-row weights act on world x, y, z.

Mapping to mink's ``FrameTask`` (mink 1.3): mink uses e_mink = log₆(T_frame⁻¹ T_target) (a body twist in the
frame's axes, SE(3) log) with J_mink = −Jlog₆(T_target⁻¹ T_frame) J_local. Exactly,

    e_mink = −log₆(SE3(R*ᵀ exp₃(e_R) R*, R*ᵀ e_p))          (R* = R_world_target)

and J_mink = (∂e_mink/∂e) J; at the target J_mink = −blkdiag(Rᵀ, Rᵀ) J. mink's ``position_cost`` c is the
square root of our weight (our ``position_weight`` = c²); both minimise ‖√W (J Δq + gain·e)‖².
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from numba import njit

from wbc.errors import InputError
from wbc.robot import RobotModel
from wbc.tasks.task import MAX_POSITION_ERROR, Objective, Task, check_limit, finite_array, saturate

POSE_ROWS = {"pose": slice(0, 6), "position": slice(0, 3), "orientation": slice(3, 6)}
_ROTATION_TOL = 1e-6


def check_rotation(value: object, field: str) -> np.ndarray:
    """A (3, 3) rotation matrix (orthonormal within 1e-6, det +1), or an ``InputError`` naming ``field``."""
    R = finite_array(value, (3, 3), field)
    if np.abs(R.T @ R - np.eye(3)).max() > _ROTATION_TOL or np.linalg.det(R) < 0.0:
        raise InputError(f"{field} = {R.tolist()}: not a rotation matrix")
    return R


def check_target(target: pin.SE3 | np.ndarray, rotation: np.ndarray | None, field: str
                 ) -> tuple[np.ndarray, np.ndarray | None]:
    """(position (3,), rotation (3, 3) or None) of a target given as pin.SE3 or as a position (+ rotation)."""
    if isinstance(target, pin.SE3):
        if rotation is not None:
            raise InputError(f"{field}: give a rotation only with a position, not with a pin.SE3")
        return (finite_array(target.translation, (3,), f"{field}.translation"),
                check_rotation(target.rotation, f"{field}.rotation"))
    position = finite_array(target, (3,), f"{field}.position")
    return position, None if rotation is None else check_rotation(rotation, f"{field}.rotation")


def check_twist(value: object, field: str) -> np.ndarray:
    """A target twist (6,) [v; ω] from (3,) v (then ω = 0) or (6,), finite, or an ``InputError`` naming ``field``."""
    try:
        shape = np.shape(value)
    except ValueError:  # a ragged sequence
        shape = None
    if shape not in ((3,), (6,)):
        raise InputError(f"{field} = {value!r}: expected a (3,) velocity or a (6,) twist")
    twist = finite_array(value, shape, field)
    return twist if twist.size == 6 else np.concatenate((twist, np.zeros(3)))


def pose_target_rate(J_log: np.ndarray | None, twist: np.ndarray, rows: slice) -> np.ndarray:
    """ṙ (k,) over ``rows`` of a target moving with ``twist`` (6,) [v*; ω*] in the error's axes (module
    docstring); ``J_log`` (3, 3) = Jlog₃(R_err), unused (None will do) when the rows have no rotation."""
    if rows.stop == 3:
        return twist[:3].copy()
    r_R = np.dot(J_log, twist[3:])
    return r_R if rows.start == 3 else np.concatenate((twist[:3], r_R))


@njit(cache=True)
def weighted_pose_rows(J: np.ndarray, J_log: np.ndarray, e_p: np.ndarray, e_R: np.ndarray, sw: np.ndarray,
                       gain: float, start: int, stop: int) -> tuple[np.ndarray, np.ndarray, float]:
    """Rows start:stop (0:6, 0:3 or 3:6) of the pose error e = [e_p; e_R] and its Jacobian J_e = L·J, L =
    blkdiag(I₃, Jlog₃(R_err)ᵀ) (module docstring), weighted: (√W J_e (k, nv), gain·√W e (k,), ‖√W e‖²).

    J (6, nv): rows [v; ω] in the error's axes; J_log (3, 3) = Jlog₃(R_err); e_p, e_R (3,) m and rad; sw (k,) = √W.
    A mode reads only its rows' inputs: the others may be any arrays of their shapes. Compiled (numba): one pass
    over the columns, no row transform and no (6, nv) temporaries; ``.py_func`` is the same code in Python."""
    k = stop - start
    A = np.empty((k, J.shape[1]))
    r = np.empty(k)
    squared = 0.0
    for i in range(k):
        row = start + i
        e = e_p[row] if row < 3 else e_R[row - 3]
        r[i] = gain * sw[i] * e
        sw_e = sw[i] * e
        squared += sw_e * sw_e
        if row < 3:
            for j in range(J.shape[1]):
                A[i, j] = sw[i] * J[row, j]
        else:  # column row − 3 of Jlog₃, scaled: row row − 3 of √W Jlog₃ᵀ
            b0, b1, b2 = sw[i] * J_log[0, row - 3], sw[i] * J_log[1, row - 3], sw[i] * J_log[2, row - 3]
            for j in range(J.shape[1]):
                A[i, j] = b0 * J[3, j] + b1 * J[4, j] + b2 * J[5, j]
    return A, r, squared


# J_log and e_R of a mode without rotation rows, which ``weighted_pose_rows`` does not read
_NO_ROTATION = np.zeros((3, 3))


def rotation_error(R: np.ndarray, R_target: np.ndarray, rows: slice) -> tuple[np.ndarray, np.ndarray]:
    """(Jlog₃(R_err) (3, 3), e_R = log₃(R_err) (3,)) with R_err = R R_targetᵀ; for ``rows`` without rotation,
    stand-ins of those shapes that ``weighted_pose_rows`` does not read."""
    if rows.stop == 3:
        return _NO_ROTATION, _NO_ROTATION[0]
    R_err = np.dot(R, R_target.T)
    return pin.Jlog3(R_err), pin.log3(R_err)


def pose_error_and_jacobian(R: np.ndarray, p: np.ndarray, J: np.ndarray, R_target: np.ndarray,
                            p_target: np.ndarray, rows: slice) -> tuple[np.ndarray, np.ndarray]:
    """The decoupled pose error (k,) of the module docstring and its Jacobian (k, nv), in the axes of ``J`` (6, nv)."""
    J_log, e_R = rotation_error(R, R_target, rows)
    J_e, e, _ = weighted_pose_rows(J, J_log, p - p_target, e_R, np.ones(rows.stop - rows.start), 1.0, rows.start,
                                   rows.stop)
    return e, J_e


def saturated_pose_error(e: np.ndarray, rows: slice, limit: float) -> np.ndarray:
    """A pose error (k,) of the ``rows`` with its position part saturated at ``limit`` m (in place)."""
    if rows.start == 0:
        saturate(e[:3], limit)
    return e


def pose_objective(task: Task, rows: slice, R: np.ndarray, p: np.ndarray, J: np.ndarray, R_target: np.ndarray,
                   p_target: np.ndarray, twist: np.ndarray | None) -> Objective:
    """The QP term ‖√W (J_e Δq + gain·e − dt·ṙ)‖² + μ‖Δq‖² of ``task``'s decoupled pose error over ``rows``.

    The pose (R (3, 3), p (3,)) against (R_target, p_target), J (6, nv) rows [v; ω] in the error's axes (LWA for
    ``FrameTask``, J_rel for ``RelativeFrameTask``), ``twist`` (6,) the target's twist in those axes, None at
    rest. The least-squares ``Objective`` of ``weighted_pose_rows``, its position error saturated at the task's
    ``max_position_error`` (``wbc.tasks.task.saturate``); rate √W ṙ of a target twist (``pose_target_rate``).
    """
    J_log, e_R = rotation_error(R, R_target, rows)
    e_p = p - p_target
    if rows.start == 0:
        saturate(e_p, task.max_position_error)
    sw = task.row_sqrt_weights(rows.stop - rows.start)
    A, r, squared = weighted_pose_rows(J, J_log, e_p, e_R, sw, task.gain, rows.start, rows.stop)
    mu = task.lm_damping * squared if task.lm_damping > 0.0 else 0.0
    rate = None if twist is None else sw * pose_target_rate(J_log, twist, rows)
    return Objective.least_squares(A, r, mu, rate)


def pose_rows(robot: RobotModel, name: str, mode: str, frames: dict[str, str]) -> slice:
    """The error rows of a pose task's ``mode``, after checking it and that every frame (by field name) exists;
    an ``InputError`` naming the task's field otherwise."""
    if mode not in POSE_ROWS:
        raise InputError(f"{name}.mode = {mode!r}: expected one of {list(POSE_ROWS)}")
    for field, frame in frames.items():
        try:
            robot.frame_id(frame)
        except InputError as exc:
            raise InputError(f"{name}.{field}: {exc}") from None
    return POSE_ROWS[mode]


def row_weights(position_weight: float | np.ndarray, orientation_weight: float | np.ndarray, rows: slice,
                name: str) -> np.ndarray:
    """Per-row weights (k,) from a position and an orientation weight, each a number or (3,)."""
    parts = []
    for field, value, used in (("position_weight", position_weight, rows.start == 0),
                               ("orientation_weight", orientation_weight, rows.stop == 6)):
        arr = np.array(value, dtype=float)
        if arr.shape not in ((), (3,)) or not np.all(np.isfinite(arr)) or np.any(arr < 0):
            raise InputError(f"{name}.{field} = {value!r}: expected a non-negative number or 3 numbers")
        if used:
            parts.append(np.broadcast_to(arr, (3,)))
    return np.concatenate(parts)


class FrameTask(Task):
    """Drive a frame (a hand or any frame of the model) to a world pose; see the module docstring.

    Args:
        robot: the model (frame and shapes are resolved once here).
        frame: a frame name, or 'left' / 'right' for that hand's tip frame.
        position_weight, orientation_weight: 1/m² and 1/rad², a number or 3 per-axis values (world axes).
        mode: 'pose' (6 rows), 'position' or 'orientation' (3 rows).
        gain, lm_damping, name: see ``wbc.tasks.task``.
        max_position_error: m, the position error the QP term uses is saturated at it (``wbc.tasks.task``).

    A target far out of reach is fine: the QP makes the best step it can, the same for any target farther
    than ``max_position_error`` in one direction.
    """

    def __init__(self, robot: RobotModel, frame: str, position_weight: float | np.ndarray = 1.0,
                 orientation_weight: float | np.ndarray = 1.0, mode: str = "pose", gain: float = 1.0,
                 lm_damping: float = 0.0, name: str | None = None,
                 max_position_error: float = MAX_POSITION_ERROR) -> None:
        name = name or f"FrameTask({frame})"
        self.max_position_error = check_limit(max_position_error, f"{name}.max_position_error")
        self.frame = robot.hand_frame(frame) if frame in ("left", "right") else frame
        self.mode = mode
        self._rows = pose_rows(robot, name, mode, {"frame": self.frame})
        super().__init__(row_weights(position_weight, orientation_weight, self._rows, name), gain, lm_damping,
                         name)
        self.p_world_target: np.ndarray | None = None
        self.R_world_target: np.ndarray | None = None
        self.twist_world_target: np.ndarray | None = None  # (6,) [v; ω] m/s, rad/s, world axes; None: at rest

    def set_target(self, target: pin.SE3 | np.ndarray, rotation: np.ndarray | None = None,
                   velocity: np.ndarray | None = None) -> None:
        """Target as ``pin.SE3`` T_world_target, or a position (3,) with an optional rotation (3, 3).

        A position alone keeps the previous target rotation (needed only in 'pose'/'orientation' mode).
        ``velocity``: the target's world twist, (3,) v (m/s) or (6,) [v; ω] (m/s, rad/s, world axes), the
        feed-forward of the module docstring, held until the next ``set_target`` (None: at rest).
        """
        p, R = check_target(target, rotation, f"{self.name}.target")
        twist = None if velocity is None else check_twist(velocity, f"{self.name}.velocity")
        self.p_world_target = p
        if R is not None:
            self.R_world_target = R
        self.twist_world_target = twist

    def set_target_from_configuration(self, robot: RobotModel) -> None:
        """Target = the frame's current world pose (after ``robot.update``)."""
        self.set_target(robot.placement(self.frame))

    def _target(self) -> tuple[np.ndarray, np.ndarray]:
        if self.p_world_target is None:
            raise InputError(f"{self.name}.target: not set (call set_target)")
        if self.R_world_target is None and self.mode != "position":
            raise InputError(f"{self.name}.target.rotation: not set, required in mode {self.mode!r}")
        R = self.R_world_target if self.R_world_target is not None else np.eye(3)
        return self.p_world_target, R

    def compute_error_and_jacobian(self, robot: RobotModel) -> tuple[np.ndarray, np.ndarray]:
        p_world_target, R_world_target = self._target()
        T = robot.placement(self.frame)
        return pose_error_and_jacobian(T.rotation, T.translation, robot.jacobian(self.frame), R_world_target,
                                       p_world_target, self._rows)

    def saturated_error(self, e: np.ndarray) -> np.ndarray:
        return saturated_pose_error(e, self._rows, self.max_position_error)

    def target_rate(self, robot: RobotModel) -> np.ndarray | None:
        if self.twist_world_target is None:
            return None
        R_world_target = self._target()[1]
        J_log = pin.Jlog3(robot.placement(self.frame).rotation @ R_world_target.T) if self._rows.stop == 6 else None
        return pose_target_rate(J_log, self.twist_world_target, self._rows)

    def compute_qp_objective(self, robot: RobotModel) -> Objective:
        p_world_target, R_world_target = self.p_world_target, self.R_world_target
        if p_world_target is None or R_world_target is None:  # not set, or a position target without rotation
            p_world_target, R_world_target = self._target()
        T = robot.placement(self.frame)
        return pose_objective(self, self._rows, T.rotation, T.translation, robot.jacobian(self.frame), R_world_target,
                              p_world_target, twist=self.twist_world_target)

    def compute_error(self, robot: RobotModel) -> np.ndarray:
        return self.compute_error_and_jacobian(robot)[0]

    def compute_jacobian(self, robot: RobotModel) -> np.ndarray:
        return self.compute_error_and_jacobian(robot)[1]
