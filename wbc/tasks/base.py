"""The task interface: one class per task, each a least-squares term of the differential-IK QP.

The QP variable is the joint displacement Δq (nv,) over one control period (method.md 10: displacement
form, consistent units). A task with error e(q) (k,) and Jacobian J = ∂e/∂q (k, nv) asks for
e(q + Δq) ≈ (1 − gain)·e(q), i.e. it contributes

    ‖√W (J Δq + gain·e)‖² + μ ‖Δq‖²,   μ = lm_damping · ‖√W e‖²   (Levenberg–Marquardt damping)

to the objective, so H += JᵀWJ + μI and c += gain·JᵀW e. ``weight`` W is a scalar or a (k,) vector of
per-row weights (cost units: 1/(error unit)²).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from wbc.errors import InputError
from wbc.robot import RobotModel


@dataclass
class Objective:
    """A quadratic term ½ Δqᵀ H Δq + cᵀ Δq with H (nv, nv) symmetric PSD and c (nv,)."""

    H: np.ndarray
    c: np.ndarray


def finite_array(value: object, shape: tuple[int, ...], field: str) -> np.ndarray:
    """``value`` as a new float array of ``shape``, or an ``InputError`` naming ``field`` and the value."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{field} = {value!r}: expected numbers of shape {shape}") from None
    if arr.shape != shape:
        raise InputError(f"{field}: shape {arr.shape}, expected {shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{field} = {arr.tolist()}: not finite")
    return arr


def joint_weight_scale(weights: np.ndarray | None, nv: int, columns: np.ndarray, field: str) -> np.ndarray | None:
    """W^{-1/2} over ``columns`` (k,) from frozen joint weights W = diag(weights) (nv,), each > 0 (method.md 3),
    for tasks built on a penalised Jacobian J W^{-1/2}; None (W = I) when ``weights`` is None."""
    if weights is None:
        return None
    w = finite_array(weights, (nv,), field)
    if np.any(w <= 0.0):
        raise InputError(f"{field} = {w.tolist()}: expected positive weights")
    return 1.0 / np.sqrt(w[columns])


def selection_objective(nv: int, indices: np.ndarray, e: np.ndarray, weight: float | np.ndarray, gain: float,
                        lm_damping: float) -> Objective:
    """The objective of a task whose Jacobian selects the joints ``indices`` (J = rows of I): JᵀWJ is
    diagonal, so it is filled directly instead of through the (k, nv) products of the generic formula."""
    w = weight if np.ndim(weight) == 0 else np.asarray(weight)
    H = np.zeros((nv, nv))
    c = np.zeros(nv)
    c[indices] = gain * w * e
    diagonal = H.reshape(-1)[::nv + 1]  # a view: writes go to H's diagonal
    diagonal[indices] = w
    if lm_damping > 0.0:
        diagonal += lm_damping * float(e @ (w * e))
    return Objective(H, c)


def add_to_diagonal(H: np.ndarray, value: float) -> None:
    """H += value·I in place, for a square C-contiguous H (the LM damping term μI)."""
    H.reshape(-1)[::H.shape[0] + 1] += value


class Task(ABC):
    """Base class of every task. Subclasses implement ``compute_error`` and ``compute_jacobian``.

    ``rate_limited``: whether the controller may cap this task's effective gain (``ControllerConfig.
    max_task_rate``); False for tasks whose error is a per-tick motion request rather than a distance to close.
    """

    rate_limited: bool = True

    def __init__(self, weight: float | np.ndarray = 1.0, gain: float = 1.0, lm_damping: float = 0.0,
                 name: str | None = None) -> None:
        self.name = name or type(self).__name__
        self.weight = weight
        self.gain = gain
        self.lm_damping = lm_damping

    # Validated so a scenario or tuning file with a bad value fails at construction, naming the field.
    @property
    def gain(self) -> float:
        return self._gain

    @gain.setter
    def gain(self, value: float) -> None:
        if not (np.isfinite(value) and 0.0 <= value <= 1.0):
            raise InputError(f"{self.name}.gain = {value!r}: expected a number in [0, 1]")
        self._gain = float(value)

    @property
    def weight(self) -> float | np.ndarray:
        return self._weight

    @weight.setter
    def weight(self, value: float | np.ndarray) -> None:
        arr = np.array(value, dtype=float)
        if arr.ndim > 1 or not np.all(np.isfinite(arr)) or np.any(arr < 0):
            raise InputError(f"{self.name}.weight = {value!r}: expected a non-negative number or vector")
        # a private read-only copy, so the per-row √W cached from it (``row_sqrt_weights``) cannot go stale
        arr.setflags(write=False)
        self._weight = float(arr) if arr.ndim == 0 else arr

    def row_sqrt_weights(self, k: int) -> np.ndarray:
        """√W as a (k,) vector, recomputed only after ``weight`` is set (the fast objectives need it every tick)."""
        if getattr(self, "_sqrt_weight_of", None) is not self._weight:
            self._sqrt_weight = np.sqrt(np.broadcast_to(self._weight, (k,)))
            self._sqrt_weight_of = self._weight
        return self._sqrt_weight

    @property
    def lm_damping(self) -> float:
        return self._lm_damping

    @lm_damping.setter
    def lm_damping(self, value: float) -> None:
        if not (np.isfinite(value) and value >= 0.0):
            raise InputError(f"{self.name}.lm_damping = {value!r}: expected a non-negative number")
        self._lm_damping = float(value)

    @abstractmethod
    def compute_error(self, robot: RobotModel) -> np.ndarray:
        """Task error e (k,) at the robot's current configuration (after ``robot.update``)."""

    @abstractmethod
    def compute_jacobian(self, robot: RobotModel) -> np.ndarray:
        """∂e/∂q (k, nv), so that e(q + Δq) ≈ e(q) + J Δq."""

    def compute_error_and_jacobian(self, robot: RobotModel) -> tuple[np.ndarray, np.ndarray]:
        """(e, J) together; tasks override it when both share work (a placement, a logarithm)."""
        return self.compute_error(robot), self.compute_jacobian(robot)

    def compute_qp_objective(self, robot: RobotModel) -> Objective:
        """The task's term of the QP objective (see the module docstring)."""
        e, J = self.compute_error_and_jacobian(robot)
        w = np.broadcast_to(self.weight, e.shape)
        WJ = J * w[:, None]
        H = J.T @ WJ
        c = self.gain * (WJ.T @ e)
        if self.lm_damping > 0.0:
            add_to_diagonal(H, self.lm_damping * float(e @ (w * e)))
        return Objective(H, c)
