"""Raise the (optionally penalised) Yoshikawa manipulability of a hand's chain (paper eqs 4, 9-11; method.md 2, 8).

One row, log-barrier style with a target w_t > 0:

    e = max(log w_t − log w, 0)      (1,), dimensionless;   w = ∏σ_i(J̃),  J̃ = S J W^{-1/2}

with J the hand's LWA Jacobian over ``chain`` (default hip + arm), S the selected rows ('full': 6 rows with
the rotational ones scaled by κ_rot, method.md 2; 'translation': J_v, 3 rows) and W the frozen joint-limit
weights of method.md 3 (identity unless ``set_joint_weights`` is called). ∏σ_i is √det(J̃J̃ᵀ) when the chain
has at least as many joints as rows, and stays meaningful for a 5-joint arm with 6 rows (method.md 2).

Jacobian (1, nv): −∂log w/∂q_k = −Σ_i u_iᵀH̃_k v_i/σ_i with H̃_k = S H_k W^{-1/2} (method.md 8;
``wbc.analysis.manipulability.singular_value_gradient`` with ∂log w/∂σ_i = 1/σ_i) from the kinematic Hessian H_k
(``wbc.analysis.hessian.ChainHessian``); 0 when w ≥ w_t, so the row is then inactive and the task only ever
raises w. Why the logarithm: the row is scale-free (w of a 6×8 Jacobian spans decades) and
the cost (log w_t − log w)² grows without bound at a singularity, so the task acts as a barrier (weight it
accordingly: near a singularity its row dominates the QP). Below w = 1e-12 the error is frozen at
log(w_t/1e-12) and the row falls silent. Set w_t above what the robot can reach to keep pushing (``weight``
then sets how hard). Upstream joints (base, and hip for the arm chain) only rotate the chain's Jacobian, which
leaves every σ_i unchanged, so their columns are exactly 0.
"""

from __future__ import annotations

import math

import numpy as np

from wbc.analysis.hessian import ChainHessian
from wbc.analysis.manipulability import singular_value_gradient, singular_value_product
from wbc.errors import InputError
from wbc.robot import Chain, RobotModel
from wbc.tasks.task import Task, finite_array, joint_weight_scale

_W_FLOOR = 1e-12


class ManipulabilityTask(Task):
    """Manipulability task of one hand; see the module docstring.

    Args:
        robot: the model.
        target: w_t > 0 (units of ∏σ: m/rad per row for 'translation').
        side: 'left' or 'right'.
        chain: the Jacobian's joints (``wbc.robot.Chain``).
        rows: 'full' (6 rows) or 'translation' (3 rows).
        kappa_rot: scale of the rotational rows in 'full' (Simox uses 0.15).
    """

    def __init__(self, robot: RobotModel, target: float, side: str = "left", chain: Chain | str = Chain.HIP_ARM,
                 rows: str = "full", kappa_rot: float = 1.0, weight: float = 1.0, gain: float = 1.0,
                 lm_damping: float = 0.0, name: str | None = None) -> None:
        name = name or f"ManipulabilityTask({side})"
        if rows not in ("full", "translation"):
            raise InputError(f"{name}.rows = {rows!r}: expected 'full' or 'translation'")
        if not (math.isfinite(kappa_rot) and kappa_rot > 0.0):
            raise InputError(f"{name}.kappa_rot = {kappa_rot!r}: expected a positive number")
        if np.ndim(weight) != 0:
            raise InputError(f"{name}.weight = {weight!r}: expected a number (one row)")
        super().__init__(weight, gain, lm_damping, name)
        self.frame = robot.hand_frame(side)
        self.side = side
        self.nv = robot.nv
        self.chain_indices = robot.chain_indices(side, chain)
        self._rows = slice(0, 6 if rows == "full" else 3)
        self._row_scale = np.array([1.0, 1.0, 1.0, kappa_rot, kappa_rot, kappa_rot])[self._rows]  # S's diagonal
        self._scale: np.ndarray | None = None  # W^{-1/2} over the chain; None for W = I
        self._unit_scale = np.ones(self.chain_indices.size)  # W^{-1/2} for W = I
        self._hessian = ChainHessian(self.chain_indices, self.chain_indices, angular=rows == "full")
        self.set_target(target)

    def set_target(self, target: float) -> None:
        """w_t > 0."""
        value = float(finite_array(target, (), f"{self.name}.target"))
        if value <= 0.0:
            raise InputError(f"{self.name}.target = {target!r}: expected a positive number")
        self.log_target = math.log(value)

    def set_joint_weights(self, weights: np.ndarray | None) -> None:
        """Frozen joint-limit weights W = diag(weights) (nv,), each > 0 (method.md 3), or None for W = I."""
        self._scale = joint_weight_scale(weights, self.nv, self.chain_indices, f"{self.name}.joint_weights")

    def manipulability(self, robot: RobotModel) -> float:
        """w = ∏σ_i(J̃) at the robot's configuration."""
        J = robot.jacobian(self.frame)[self._rows, self.chain_indices] * self._row_scale[:, None]
        return singular_value_product(J if self._scale is None else J * self._scale)

    def compute_error_and_jacobian(self, robot: RobotModel) -> tuple[np.ndarray, np.ndarray]:
        J_chain = robot.jacobian(self.frame)[:, self.chain_indices]
        J = J_chain[self._rows] * self._row_scale[:, None]
        if self._scale is not None:
            J = J * self._scale
        U, s, Vt = np.linalg.svd(J, full_matrices=False)
        w = float(np.prod(s))
        jacobian = np.zeros((1, self.nv))
        e = self.log_target - math.log(max(w, _W_FLOOR))
        if e <= 0.0:
            return np.zeros(1), jacobian
        if w > _W_FLOOR:  # below it the error is frozen and the row falls silent (no 1/w blow-up)
            scale = self._unit_scale if self._scale is None else self._scale
            gradient = singular_value_gradient(U, 1.0 / s, Vt, self._hessian(J_chain), self._row_scale, scale,
                                               np.empty(self.chain_indices.size))
            jacobian[0, self.chain_indices] = -gradient
        return np.array([e]), jacobian

    def compute_error(self, robot: RobotModel) -> np.ndarray:
        return self.compute_error_and_jacobian(robot)[0]

    def compute_jacobian(self, robot: RobotModel) -> np.ndarray:
        return self.compute_error_and_jacobian(robot)[1]
