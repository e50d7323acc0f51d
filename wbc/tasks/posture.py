"""Joint posture: pull selected joints toward a reference configuration (regularisation; cf. mink PostureTask).

Error e = q[S] − q*[S] (k,) over the selected joints S (radians or metres), Jacobian J = I[S] (k, nv),
constant. The default selection is every joint except the mobile base's planar pose (a posture on the base
would drag the robot back to the origin of the world); pass ``joints`` to choose. Our joints are 1-DoF
slides and hinges (nq = nv), so q − q* is the configuration difference (mink's q ⊖ q*). Weight 1/unit².

A target beyond a joint's limits is taken at the limit (the nearest reachable posture), and the error of a
selected unbounded joint enters the QP saturated at ``MAX_POSITION_ERROR`` per joint (``wbc.tasks.task``).

Feed-forward (``wbc.tasks.task``): the reference of a planned trajectory q*(t) may carry its joint velocity
q̇* (nv,), ṙ = q̇*[S], so the diagonal term's linear part is gain·W(q − q*) − dt·W q̇*. Where the target is
clipped at a limit (at or beyond it) and q̇* points out of the limits, that joint's q̇* is taken as 0: the
feed-forward never pushes through a limit that the clipped target sits on.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from wbc.errors import InputError
from wbc.robot import RobotModel
from wbc.tasks.task import MAX_POSITION_ERROR, Objective, Task, finite_array


class PostureTask(Task):
    """Posture task; ``weight`` is a number or one value per selected joint (k,)."""

    def __init__(self, robot: RobotModel, weight: float | np.ndarray = 1.0, target: np.ndarray | None = None,
                 joints: Sequence[str] | None = None, gain: float = 1.0, lm_damping: float = 0.0,
                 name: str | None = None) -> None:
        name = name or "PostureTask"
        if joints is None:
            base = set(robot.group_indices.get("base", np.empty(0, dtype=int)).tolist())
            self.indices = np.array([i for i in range(robot.nv) if i not in base], dtype=int)
        else:
            try:
                self.indices = robot.indices(list(joints), field=f"{name}.joints")
            except Exception as exc:  # ConfigError from the model; a run-time caller gets an InputError
                raise InputError(str(exc)) from None
        if self.indices.size == 0 or np.unique(self.indices).size != self.indices.size:
            raise InputError(f"{name}.joints = {joints!r}: expected distinct joints, at least one")
        k = self.indices.size
        arr = np.asarray(weight, dtype=float)
        if arr.shape not in ((), (k,)):
            raise InputError(f"{name}.weight: shape {arr.shape}, expected a number or ({k},)")
        super().__init__(weight, gain, lm_damping, name)
        self.nv = robot.nv
        self._J = np.eye(robot.nv)[self.indices]
        self._J.setflags(write=False)
        self._d_of: float | np.ndarray | None = None  # the weight and gain the cached diagonal was built for
        self._gain_d_of: float | None = None
        self._q_min, self._q_max = robot.limits.q_min, robot.limits.q_max
        bounded = np.isfinite(self._q_min) & np.isfinite(self._q_max)
        self._unbounded = self.indices[~bounded[self.indices]]  # q indices (nv,)
        self._unbounded_rows = np.flatnonzero(~bounded[self.indices])  # their rows of the error (k,)
        self.q_target = robot.q_home.copy()
        self.velocity_target: np.ndarray | None = None  # q̇* (nv,), outward entries at a clipped limit zeroed
        if target is not None:
            self.set_target(target)

    def set_target(self, q_target: np.ndarray, velocity: np.ndarray | None = None) -> None:
        """Reference configuration, shape (nq,) (only the selected entries matter), clipped into the limits;
        ``velocity`` (nv,) its joint velocity q̇* (rad/s, m/s; module docstring), held until the next
        ``set_target`` (None: at rest)."""
        target = finite_array(q_target, (self.nv,), f"{self.name}.target")
        if velocity is not None:
            velocity = finite_array(velocity, (self.nv,), f"{self.name}.velocity")
            velocity[((target <= self._q_min) & (velocity < 0.0)) | ((target >= self._q_max) & (velocity > 0.0))] = 0.0
        self.q_target = np.minimum(np.maximum(target, self._q_min), self._q_max)
        self.velocity_target = velocity

    def set_target_from_configuration(self, robot: RobotModel) -> None:
        """Reference = the robot's current configuration."""
        self.set_target(robot.q)

    def compute_error(self, robot: RobotModel) -> np.ndarray:
        return robot.q[self.indices] - self.q_target[self.indices]

    def compute_jacobian(self, robot: RobotModel) -> np.ndarray:
        return self._J

    def saturated_error(self, e: np.ndarray) -> np.ndarray:
        """e (k,) with the entries of unbounded joints clipped to ±``MAX_POSITION_ERROR``."""
        rows = self._unbounded_rows
        if rows.size:
            e[rows] = np.clip(e[rows], -MAX_POSITION_ERROR, MAX_POSITION_ERROR)
        return e

    def target_rate(self, robot: RobotModel) -> np.ndarray | None:
        return None if self.velocity_target is None else self.velocity_target[self.indices]

    def compute_qp_objective(self, robot: RobotModel) -> Objective:
        # The diagonal term: d = W on S (0 elsewhere) and c = gain·W·e, taken as gain·d ∘ (q − q*) over all
        # joints (the unselected entries are 0·finite), built once per weight and gain; rate d ∘ q̇*.
        if self._d_of is not self.weight or self._gain_d_of != self.gain:
            d = np.zeros(self.nv)
            d[self.indices] = self.weight
            gain_d = self.gain * d
            d.setflags(write=False)
            self._d, self._gain_d, self._d_of, self._gain_d_of = d, gain_d, self.weight, self.gain
        c = np.subtract(robot.q, self.q_target)
        if self._unbounded.size:  # ``saturated_error`` on c's selected entries (the others are multiplied by 0)
            c[self._unbounded] = self.saturated_error(c[self.indices])[self._unbounded_rows]
        mu = self.lm_damping * float(np.dot(c, self._d * c)) if self.lm_damping > 0.0 else 0.0
        np.multiply(self._gain_d, c, out=c)
        rate = None if self.velocity_target is None else self._d * self.velocity_target
        return Objective.diagonal(self._d, c, mu, rate)
