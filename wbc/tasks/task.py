"""The task interface: one class per task, each a least-squares term of the differential-IK QP.

The QP variable is the joint displacement Δq (nv,) over one control period (method.md 10: displacement
form, consistent units). A task with error e(q) (k,) and Jacobian J = ∂e/∂q (k, nv) asks for
e(q + Δq) ≈ (1 − gain)·e(q), i.e. it contributes

    ‖√W (J Δq + gain·e − dt·ṙ)‖² + μ ‖Δq‖²,   μ = lm_damping · ‖√W e‖²   (Levenberg–Marquardt damping)

to the objective, so H += JᵀWJ + μI and c += JᵀW (gain·e − dt·ṙ): the least-squares ``Objective`` with rows
√W J, residual gain·√W e and rate √W ṙ. ``weight`` W is a scalar or a (k,) vector of per-row weights (cost
units: 1/(error unit)²).

Feed-forward (method.md 10): ṙ (k,) = −∂e/∂t, the rate of change of a moving target in the error's
coordinates (error unit/s), so that e(q + Δq, t + dt) ≈ (1 − gain)·e(q, t) holds for a moving target too;
without it a target moving at rate ṙ is followed with a lag e = dt·ṙ/gain. ṙ = 0 (no rate) for a target at
rest. The gain cap of ``QP.build`` scales the gain part only, never the feed-forward.

Errors that grow with the distance to a target (a hand position, a base position) enter the QP saturated
(``saturate``, ``MAX_POSITION_ERROR``): any finite target, however far, asks for the same step as one at that
distance in its direction, so a target 1e12 m away gives the same command as one 0.2 m away and no term of the
QP carries numbers near 1e12. The reported error (``compute_error``) is not saturated, and neither is the
feed-forward.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod

import numpy as np

from wbc.errors import InputError
from wbc.robot import RobotModel


class Objective:
    """A task's term ½ ΔqᵀHΔq + cᵀΔq of the QP objective, H (nv, nv) symmetric PSD and c (nv,).

    ``Objective(H, c)`` is the dense form (mink's ``Objective``); a user-written task may always return it.
    The built-in tasks return one of two factored forms instead, which ``QP.build`` sums for all tasks together
    (one stacked product rather than a dense H per task):

    - ``Objective.least_squares(A, r, mu, rate)``: ½‖AΔq + r − dt·rate‖² + ½μ‖Δq‖² less its constant, i.e.
      H = AᵀA + μI and linear term Aᵀ(r − dt·rate), with rows A (k, nv), residual r (k,) (the gain part
      gain·√W e), μ ≥ 0 (LM damping) and ``rate`` (k,) the feed-forward √W ṙ (module docstring), None for 0.
      The QP adds AᵀA and the linear term of each such term to its H and c in one compiled pass.
    - ``Objective.diagonal(d, c, mu, rate)``: H = diag(d) + μI with d (nv,), and linear term c − dt·rate with
      c (nv,) or None for c = 0 (then ``has_c`` is False and the QP skips it) and ``rate`` (nv,) the
      feed-forward (W q̇* of a posture), None for 0; the QP adds d to the diagonal of its H.

    The period dt is the QP's (``QP.build`` forms r − dt·rate and c − dt·rate): ``c`` is the linear term
    without the feed-forward, Aᵀr for the least-squares form, and the gain cap scales r and c only. ``A``,
    ``r``, ``d`` and ``rate`` are None outside their form (the dense form has no feed-forward), ``mu`` is 0.
    ``H`` and ``c`` of a factored form are formed on first access, read-only.
    """

    __slots__ = ("A", "_H", "_c", "d", "has_c", "mu", "r", "rate")

    def __init__(self, H: np.ndarray, c: np.ndarray) -> None:
        self._H, self._c, self.has_c = H, c, True
        self.A = self.r = self.d = self.rate = None
        self.mu = 0.0

    @classmethod
    def least_squares(cls, A: np.ndarray, r: np.ndarray, mu: float = 0.0, rate: np.ndarray | None = None
                      ) -> Objective:
        """The term of ½‖AΔq + r − dt·rate‖² + ½μ‖Δq‖², A (k, nv), r (k,), rate (k,) or None."""
        term = cls.__new__(cls)
        term._H = term._c = term.d = None
        term.A, term.r, term.mu, term.has_c, term.rate = A, r, mu, True, rate
        return term

    @classmethod
    def diagonal(cls, d: np.ndarray, c: np.ndarray | None = None, mu: float = 0.0,
                 rate: np.ndarray | None = None) -> Objective:
        """H = diag(d) + μI, d (nv,); linear term c − dt·rate, c (nv,) and rate (nv,), None for 0."""
        term = cls.__new__(cls)
        term._H = term.A = term.r = None
        term.d, term._c, term.mu, term.has_c, term.rate = d, c, mu, c is not None, rate
        return term

    @property
    def H(self) -> np.ndarray:
        if self._H is None:
            H = np.dot(self.A.T, self.A) if self.A is not None else np.diag(self.d)
            if self.mu:
                add_to_diagonal(H, self.mu)
            H.setflags(write=False)
            self._H = H
        return self._H

    @property
    def c(self) -> np.ndarray:
        if self._c is None:
            c = np.dot(self.r, self.A) if self.A is not None else np.zeros(self.d.shape[0])
            c.setflags(write=False)
            self._c = c
        return self._c


# The largest position error a task hands to the QP (m): with the default gain cap (0.1 at 100 Hz) it asks for
# 2 cm a tick, beyond what any joint's velocity limit delivers, so saturation never slows a reach.
MAX_POSITION_ERROR = 0.2


def saturate(e: np.ndarray, limit: float) -> np.ndarray:
    """Scale the error ``e`` (k,) in place to Euclidean norm ≤ ``limit``, keeping its direction; returns e. Any
    finite e: scaled by its largest entry first, so the norm cannot overflow."""
    peak = float(np.max(np.abs(e))) if e.size else 0.0
    if peak * math.sqrt(e.size) <= limit:  # ‖e‖ ≤ √k·max|e|: nothing to do (the common case)
        return e
    e /= peak
    norm = float(np.linalg.norm(e))
    e *= min(peak, limit / norm)
    return e


def check_limit(value: float, field: str) -> float:
    """A positive error limit (m), or an ``InputError`` naming ``field``."""
    if not (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) and value > 0):
        raise InputError(f"{field} = {value!r}: expected a positive distance in metres")
    return float(value)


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
                        lm_damping: float, rate: np.ndarray | None = None) -> Objective:
    """The objective of a task whose Jacobian selects the joints ``indices`` (J = rows of I): JᵀWJ is
    diagonal, so it is the diagonal ``Objective`` instead of the (k, nv) products of the generic formula;
    ``rate`` (k,) is the target's ṙ (None for 0), the term's feed-forward W ṙ."""
    w = weight if np.ndim(weight) == 0 else np.asarray(weight)
    d = np.zeros(nv)
    c = np.zeros(nv)
    c[indices] = gain * w * e
    d[indices] = w
    mu = lm_damping * float(e @ (w * e)) if lm_damping > 0.0 else 0.0
    feed_forward = None
    if rate is not None:
        feed_forward = np.zeros(nv)
        feed_forward[indices] = w * rate
    return Objective.diagonal(d, c, mu, feed_forward)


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

    def saturated_error(self, e: np.ndarray) -> np.ndarray:
        """The error (k,) the QP term uses, from ``compute_error``'s e (module docstring; may write e): e itself
        unless the task saturates it."""
        return e

    def target_rate(self, robot: RobotModel) -> np.ndarray | None:
        """ṙ = −∂e/∂t (k,), the rate of change of the task's target in the error's coordinates (error unit/s;
        module docstring), at the robot's current configuration; None for a target at rest (the default)."""
        return None

    def compute_qp_objective(self, robot: RobotModel) -> Objective:
        """The task's term of the QP objective (see the module docstring)."""
        e, J = self.compute_error_and_jacobian(robot)
        e = self.saturated_error(e)
        sw = np.sqrt(np.broadcast_to(self.weight, e.shape))
        sw_e = sw * e
        mu = self.lm_damping * float(sw_e @ sw_e) if self.lm_damping > 0.0 else 0.0
        rate = self.target_rate(robot)
        return Objective.least_squares(J * sw[:, None], self.gain * sw_e, mu, None if rate is None else sw * rate)
