"""Joint damping: penalise the displacement of every joint (Tikhonov regularisation; cf. mink DampingTask).

The error is the displacement of this tick measured from the tick's own configuration, e = 0 (nv,), with
J = I (nv, nv): the task adds ‖√W Δq‖² (H = W, c = 0) and never pulls toward any configuration. Because the
anchor moves with q, e is identically 0 as a function of q and a finite-difference check does not apply;
the tests check the objective instead. ``weight`` is a number or (nv,) (1/rad², 1/m² for the base slides):
give the base joints a different value to trade base motion against arm motion.
"""

from __future__ import annotations

import numpy as np

from wbc.errors import InputError
from wbc.robot import RobotModel
from wbc.tasks.task import Objective, Task


class DampingTask(Task):
    """Damping task with H = diag(W) and c = 0 (a diagonal ``Objective``)."""

    def __init__(self, robot: RobotModel, weight: float | np.ndarray = 1.0, name: str | None = None) -> None:
        name = name or "DampingTask"
        arr = np.asarray(weight, dtype=float)
        if arr.shape not in ((), (robot.nv,)):
            raise InputError(f"{name}.weight: shape {arr.shape}, expected a number or ({robot.nv},)")
        super().__init__(weight, 1.0, 0.0, name)
        self.nv = robot.nv
        self._J = np.eye(robot.nv)
        self._J.setflags(write=False)
        self._objective_of: float | np.ndarray | None = None  # the weight the cached objective was built for

    def compute_error(self, robot: RobotModel) -> np.ndarray:
        return np.zeros(self.nv)

    def compute_jacobian(self, robot: RobotModel) -> np.ndarray:
        return self._J

    def compute_qp_objective(self, robot: RobotModel) -> Objective:
        # The diagonal term d = W, c = 0 depends on the weight only: built once per weight, read-only, so
        # callers may add it into their own arrays every tick but cannot alter the cached term.
        if self._objective_of is not self.weight:
            d = np.broadcast_to(self.weight, (self.nv,)).astype(float)
            d.setflags(write=False)
            self._objective, self._objective_of = Objective.diagonal(d), self.weight
        return self._objective
