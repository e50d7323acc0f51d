"""The paper's offline configuration search for one hand position (method.md 13, 14): IK by nonlinear least
squares, the major-axis alignment and the clearance as residuals or constraints, on a hand's chain.

Only the chain's joints vary (default hip + arm, 8 for humanoid15; or a subset of them, ``joints``); the base,
the neck and the other arm keep the seed's values. Every quantity is a function of the chain's joint vector x
(m,) at fixed other joints:

    hand position       p(x) − p*                 (3,)  m,   ∂/∂x = J_v (LWA, method.md 0)
    alignment error     e(x) = 1 − (θ̂ᵀv₁)²        ()    method.md 8 (``wbc.analysis.similarity``)
    elongation share    ρ(x) = θ̂ᵀAθ̂ / tr A         ()    method.md 8
    clearance           d_i(x) − d_min            (P,)  m, the scene's signed distances (``wbc.scene``),
                                                        clipped at the cutoff beyond which the query is blind

``HandProblem`` evaluates them once per x (a cache by x's bytes, since scipy asks for values and gradients
at the same x separately). ``solve_ik`` is the paper's Levenberg–Marquardt IK (P eqs 31-33): scipy's
trust-region reflective least squares over the joint box, whose trust radius plays the role of Sugihara's
damping (it shrinks as the residual grows and vanishes at a solution), with the alignment and elongation
as weighted secondary residuals so the search lands on a configuration whose major axis matches θ̂.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.optimize import least_squares

from wbc.analysis.hessian import ChainHessian
from wbc.analysis.similarity import alignment_terms, major_axis
from wbc.errors import InputError
from wbc.robot import Chain, RobotModel

# The eigen-gap floor of the alignment gradient in the search: small, since an optimiser needs the true
# gradient near its optimum (the QP task uses a larger one for robustness, method.md 8).
SEARCH_GAP_FLOOR = 1e-3


class HandEvaluation:
    """The quantities of the module docstring at one x (m,), each computed on first access: ``position`` (3,),
    ``J_v`` (3, m); with an axis ``S`` (plain similarity index, method.md 7), ``anisotropy`` λ₂/λ₁, ``e`` and
    ``de`` (m,), ``rho`` and ``drho`` (m,); with a scene ``clearance`` (P,) and ``dclearance`` (P, m)."""

    def __init__(self, problem: HandProblem, q: np.ndarray) -> None:
        robot = problem.robot
        robot.update(q)
        J = robot.jacobian(problem.frame)[:, problem.columns]
        self.position, self.J, self.J_v = robot.position(problem.frame), J, J[:3]
        self._problem = problem
        if problem.scene is not None:  # now: the scene reads the robot's kinematics of this q
            query = problem.scene.query_current()
            self.clearance = np.minimum(query.distance, problem.scene.cutoff) - problem.d_min
            self.dclearance = query.jacobian[:, problem.columns]
        else:
            self.clearance, self.dclearance = np.zeros(0), np.zeros((0, problem.columns.size))

    def _theta(self) -> np.ndarray:
        if self._problem.theta is None:
            raise InputError("axis: not set (call HandProblem.set_axis)")
        return self._problem.theta

    @cached_property
    def _H_v(self) -> np.ndarray:
        return self._problem.hessian(self.J)[:, :3]

    @cached_property
    def _alignment(self) -> tuple[float, float, np.ndarray]:
        """(e, ρ, [∂e/∂x; ∂ρ/∂x] (2, m)), one kernel call for both."""
        theta, H_v = self._theta(), self._H_v
        grad = np.empty((2, H_v.shape[0]))
        e, rho, _ = alignment_terms(self.J_v, H_v, theta, SEARCH_GAP_FLOOR, grad)
        return e, rho, grad

    e = property(lambda self: self._alignment[0])
    de = property(lambda self: self._alignment[2][0])
    rho = property(lambda self: self._alignment[1])
    drho = property(lambda self: self._alignment[2][1])

    @property
    def S(self) -> float:
        """|θ̂ᵀv₁| = √(1 − e)."""
        return math.sqrt(max(1.0 - self.e, 0.0))

    @cached_property
    def anisotropy(self) -> float:
        return major_axis(self.J_v).anisotropy


class HandProblem:
    """One hand's chain at fixed other joints, with an optional collision ``scene`` and clearance ``d_min``.

    Args:
        robot: the model (its kinematics cache is updated by every evaluation).
        side: 'left' or 'right'. chain: the varying joints (``wbc.robot.Chain``).
        joints: positions within the chain's joints of the ones that vary (default all), e.g. (0, 1, 2, 3) of
            the 5-joint arm for a problem with a 1-D null space; the others keep q_fixed's values.
        q_fixed: the full configuration (nq,) whose other entries stay fixed.
        scene: a ``wbc.scene.Scene`` (obstacles and self-collision pairs) or None.
        d_min: the clearance every pair must keep, m.
        limit_margin: the distance the search keeps from each joint limit (rad).
    """

    def __init__(self, robot: RobotModel, side: str, q_fixed: np.ndarray, chain: Chain | str = Chain.HIP_ARM,
                 scene: object | None = None, d_min: float = 0.02, limit_margin: float = 0.0,
                 joints: Sequence[int] | None = None) -> None:
        self.robot, self.side, self.scene, self.d_min = robot, side, scene, float(d_min)
        self.frame = robot.hand_frame(side)
        self.columns = robot.chain_indices(side, chain)
        if joints is not None:
            chosen = np.asarray(joints)
            if (chosen.ndim != 1 or chosen.size == 0 or chosen.dtype.kind not in "iu"
                    or np.unique(chosen).size != chosen.size or chosen.min() < 0 or chosen.max() >= self.columns.size):
                raise InputError(f"joints = {list(joints)}: expected distinct positions in 0..{self.columns.size - 1} "
                                 f"(the {Chain(chain).value} chain's joints)")
            self.columns = self.columns[chosen]
        self.q_fixed = robot.check_q(q_fixed, "q_fixed").copy()
        self.lower = robot.limits.q_min[self.columns] + limit_margin
        self.upper = robot.limits.q_max[self.columns] - limit_margin
        self.theta: np.ndarray | None = None
        self.hessian = ChainHessian(self.columns, self.columns)  # ∂J/∂x over the chain (method.md 8)
        self._key: bytes | None = None
        self._value: HandEvaluation | None = None

    def set_axis(self, theta: np.ndarray | None) -> None:
        """The desired major axis θ (3,) (any length and sign) or None (no alignment quantities)."""
        if theta is None:
            self.theta = None
        else:
            theta = np.asarray(theta, dtype=float)
            norm = float(np.linalg.norm(theta)) if theta.shape == (3,) else 0.0
            if not (np.isfinite(norm) and norm > 0.0):
                raise InputError(f"axis = {theta.tolist()}: needs a finite, non-zero direction (3,)")
            self.theta = theta / norm
        self._key = None

    def q(self, x: np.ndarray) -> np.ndarray:
        """The full configuration (nq,) of the chain's joints x (m,)."""
        q = self.q_fixed.copy()
        q[self.columns] = x
        return q

    def x(self, q: np.ndarray) -> np.ndarray:
        """The chain's joints (m,) of a full configuration q (nq,)."""
        return np.asarray(q, dtype=float)[self.columns].copy()

    def evaluate(self, x: np.ndarray) -> HandEvaluation:
        """The quantities of the module docstring at x (m,), cached for the last x."""
        x = np.asarray(x, dtype=float)
        key = x.tobytes()
        if key == self._key and self._value is not None:
            return self._value
        value = HandEvaluation(self, self.q(x))
        self._key, self._value = key, value
        return value


@dataclass(frozen=True)
class IKSolution:
    """``q`` (nq,) the configuration found, ``error`` its hand position error (m), ``S`` its similarity index
    (0 without an axis), ``clearance`` its smallest clearance above d_min (m, +inf without a scene),
    ``success`` whether the error is within the tolerance and the clearance non-negative."""

    q: np.ndarray
    error: float
    S: float
    clearance: float
    success: bool


def solve_ik(problem: HandProblem, p_target: np.ndarray, x_seed: np.ndarray, axis_weight: float = 0.0,
             elongation_weight: float = 0.0, rho_target: float = 0.7, clearance_weight: float = 10.0,
             tolerance: float = 1e-4, max_evaluations: int = 200) -> IKSolution:
    """IK for the hand at ``p_target`` (3,) from the chain seed ``x_seed`` (m,) (module docstring).

    Residuals: p(x) − p* (3, m); ``axis_weight``·e(x) and ``elongation_weight``·max(ρ_t − ρ(x), 0) when the
    problem has an axis; ``clearance_weight``·max(−(d_i(x) − d_min), 0) per pair when it has a scene. The
    weights are relative to a position residual in metres, so a weight of 0.01 trades 1 % of alignment
    error against a millimetre of position: keep them small, the position is the task.
    """
    p_target = np.asarray(p_target, dtype=float)
    if p_target.shape != (3,) or not np.all(np.isfinite(p_target)):
        raise InputError(f"p_target = {p_target.tolist()}: expected 3 finite numbers (m)")
    aligned = problem.theta is not None and (axis_weight > 0.0 or elongation_weight > 0.0)

    def residual(x: np.ndarray) -> np.ndarray:
        ev = problem.evaluate(x)
        parts = [ev.position - p_target]
        if aligned:
            parts.append([axis_weight * ev.e, elongation_weight * max(rho_target - ev.rho, 0.0)])
        if ev.clearance.size:
            parts.append(clearance_weight * np.maximum(-ev.clearance, 0.0))
        return np.concatenate(parts)

    def jacobian(x: np.ndarray) -> np.ndarray:
        ev = problem.evaluate(x)
        parts = [ev.J_v]
        if aligned:
            parts.append([axis_weight * ev.de, -elongation_weight * ev.drho * (ev.rho < rho_target)])
        if ev.clearance.size:
            parts.append(-clearance_weight * ev.dclearance * (ev.clearance < 0.0)[:, None])
        return np.vstack(parts)

    lo, hi = problem.lower, problem.upper
    x0 = np.clip(np.asarray(x_seed, dtype=float), lo, hi)
    result = least_squares(residual, x0, jac=jacobian, bounds=(lo, hi), method="trf", x_scale="jac",
                           xtol=1e-10, ftol=1e-10, gtol=1e-10, max_nfev=max_evaluations)
    ev = problem.evaluate(result.x)
    error = float(np.linalg.norm(ev.position - p_target))
    clearance = float(ev.clearance.min()) if ev.clearance.size else float("inf")
    S = ev.S if problem.theta is not None else 0.0
    return IKSolution(problem.q(result.x), error, S, clearance, error <= tolerance and clearance >= 0.0)
