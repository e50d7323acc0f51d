"""Align the major axis of a hand's translational velocity ellipsoid with a desired direction (method.md 8).

Beyond the paper's "update until similar" (P eq 30, method.md 7): a differentiable, two-row task on
A = J̃_v J̃_vᵀ (3, 3), J̃_v = J_v W^{-1/2} (3, m) the hand's translational LWA Jacobian over ``chain``
(default hip + arm, method.md 11.1), optionally column-scaled by frozen joint-limit weights W (method.md 3).
With eigenpairs λ₁ ≥ λ₂ ≥ λ₃, v₁ signed so that θ̂ᵀv₁ ≥ 0, and θ̂ the unit desired direction (world axes):

    e_axis = 1 − (θ̂ᵀv₁)²                  ∈ [0, 1]   (sign-invariant)
    e_ρ    = min(ρ − ρ_t, 0),  ρ = θ̂ᵀAθ̂ / tr A  ∈ [0, 1]   (elongation share; ρ_t = ``rho_target``)

Both rows are needed (method.md 8): e_axis alone is cheapest to satisfy by flattening the ellipsoid into a
disc and its gradient vanishes when v₁ is 90° off; ρ is smooth at ties and rewards a needle along θ̂.
Jacobian (2, nv), dimensionless per radian: ∂e_axis/∂q and ∂ρ/∂q from ``wbc.analysis.similarity.alignment_rows``
(``alignment_terms`` on J̃_v and the scaled kinematic Hessian H̃_k = ∂J̃_v/∂q_k, ``wbc.analysis.hessian.chain_hessian``;
W is frozen for the step), with the eigen-gap floored at ``gap_floor``·λ₁.

k runs over every joint that moves the hand (base, hip, arm), not only the chain: a hip or base-yaw joint
outside the chain still rotates the ellipsoid in the world. The ρ row: with ``hold_elongation`` (default,
method.md 8's objective w_ρ‖J_ρΔq − α max(ρ_t − ρ, 0)‖²) its Jacobian row is ∂ρ/∂q even when ρ ≥ ρ_t, so a
satisfied ρ is held rather than let to drift below ρ_t and chatter; this is the one row whose Jacobian is
not the derivative of its error (that would be 0 there); ``hold_elongation=False`` uses the exact derivative.
The gap floor (default 0.02) bounds ∂e_axis near ties, where it is only a surrogate.

Per-row weights (``axis_weight``, ``elongation_weight``) are w_e, w_ρ; one ``gain`` serves both rows.
The desired direction may change every tick (``set_direction``); a preview of future directions is blended
in with weights decay^j, each sign-aligned to its predecessor (axes have no sign), so the arm starts turning
its ellipsoid before a corner (method.md 13, sharp turns).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from wbc.analysis.similarity import alignment_rows
from wbc.errors import InputError
from wbc.robot import Chain, RobotModel
from wbc.tasks.task import Objective, Task, finite_array, joint_weight_scale


def _unit(value: object, field: str) -> np.ndarray:
    v = finite_array(value, (3,), field)
    norm = float(np.linalg.norm(v))
    if norm < 1e-12:
        raise InputError(f"{field} = {v.tolist()}: needs a non-zero direction")
    return v / norm


class EllipsoidAlignmentTask(Task):
    """Two-row major-axis alignment task of a hand; see the module docstring.

    Args:
        robot: the model.
        side: 'left' or 'right' hand.
        chain: the joints whose columns form the ellipsoid (``wbc.robot.Chain``, default hip + arm).
        axis_weight, elongation_weight: weights of the e_axis and e_ρ rows (dimensionless errors).
        rho_target: ρ_t ∈ (0, 1]; 1/3 is a round ellipsoid, 1 a needle along θ̂.
        gap_floor: eigen-gap floor as a fraction of λ₁.
        preview_decay: weight ratio between successive preview directions, in [0, 1).
        hold_elongation: keep the ρ row's Jacobian when ρ ≥ ρ_t (method.md 8); see the module docstring.
    """

    def __init__(self, robot: RobotModel, side: str = "left", chain: Chain | str = Chain.HIP_ARM,
                 axis_weight: float = 1.0, elongation_weight: float = 1.0, rho_target: float = 0.7,
                 gap_floor: float = 0.02, preview_decay: float = 0.5, hold_elongation: bool = True,
                 gain: float = 1.0, lm_damping: float = 0.0, name: str | None = None) -> None:
        name = name or f"EllipsoidAlignmentTask({side})"
        for field, value, ok in (("rho_target", rho_target, 0.0 < rho_target <= 1.0),
                                 ("gap_floor", gap_floor, 0.0 < gap_floor < 1.0),
                                 ("preview_decay", preview_decay, 0.0 <= preview_decay < 1.0),
                                 ("axis_weight", axis_weight, axis_weight >= 0.0),
                                 ("elongation_weight", elongation_weight, elongation_weight >= 0.0)):
            if not (np.isfinite(value) and ok):
                raise InputError(f"{name}.{field} = {value!r}: out of range")
        super().__init__(np.array([axis_weight, elongation_weight], dtype=float), gain, lm_damping, name)
        self.frame = robot.hand_frame(side)
        self.side = side
        self.nv = robot.nv
        self.rho_target = float(rho_target)
        self.gap_floor = float(gap_floor)
        self.preview_decay = float(preview_decay)
        self.hold_elongation = hold_elongation
        self.chain_indices = robot.chain_indices(side, chain)
        # every joint that moves the hand: differentiation variables; the chain is a subset of them
        self.path_indices = robot.chain_indices(side, Chain.BASE_HIP_ARM)
        if not np.isin(self.chain_indices, self.path_indices).all():
            raise InputError(f"{name}.chain = {chain!r}: must lie on the path to {self.frame}")
        self._columns = np.searchsorted(self.path_indices, self.chain_indices)  # the chain's positions in the path
        self._scale: np.ndarray | None = None  # W^{-1/2} over the chain; None for W = I
        self._unit_scale = np.ones(self.chain_indices.size)  # W^{-1/2} for W = I
        self.direction: np.ndarray | None = None
        self._weight_of: float | np.ndarray | None = None  # the weight ``_sw_floats`` (√W as floats) was taken from

    def set_direction(self, direction: np.ndarray, preview: Sequence[np.ndarray] | None = None) -> None:
        """Desired major axis θ (3,) in world axes (any length, any sign), with optional future directions."""
        theta = _unit(direction, f"{self.name}.direction")
        if preview:
            blend, previous, weight = theta.copy(), theta, 1.0
            for j, future in enumerate(preview):
                u = _unit(future, f"{self.name}.preview[{j}]")
                u = u if u @ previous >= 0.0 else -u
                weight *= self.preview_decay
                blend += weight * u
                previous = u
            theta = _unit(blend, f"{self.name}.direction (blended with the preview)")
        self.direction = theta

    def set_joint_weights(self, weights: np.ndarray | None) -> None:
        """Frozen joint-limit weights W = diag(weights) (nv,), each ≥ 1 (method.md 3), or None for W = I."""
        self._scale = joint_weight_scale(weights, self.nv, self.chain_indices, f"{self.name}.joint_weights")

    def measures(self, robot: RobotModel) -> tuple[float, float]:
        """(S, ρ): the similarity index θ̂ᵀv₁ (method.md 7, of the possibly penalised ellipsoid) and ρ."""
        c, _, rho, _ = self._evaluate(robot)
        return c, rho

    def _evaluate(self, robot: RobotModel, axis_scale: float = 1.0, rho_scale: float = 1.0
                  ) -> tuple[float, float, float, np.ndarray]:
        """(θ̂ᵀv₁ ≥ 0, e_axis, ρ, the Jacobian rows [axis_scale·∂e_axis/∂q; rho_scale·∂ρ/∂q] (2, nv)) at the
        robot's configuration; the ρ row is zero when inactive (ρ ≥ ρ_t without ``hold_elongation``)."""
        if self.direction is None:
            raise InputError(f"{self.name}.direction: not set (call set_direction)")
        rows = np.empty((2, self.nv))
        e, rho, c = alignment_rows(robot.jacobian(self.frame), self.path_indices, self._columns,
                                   self._unit_scale if self._scale is None else self._scale, self.direction,
                                   self.gap_floor, axis_scale, rho_scale, rows)
        if not (self.hold_elongation or rho < self.rho_target):
            rows[1] = 0.0
        return c, e, rho, rows

    def compute_error_and_jacobian(self, robot: RobotModel) -> tuple[np.ndarray, np.ndarray]:
        _, e, rho, J = self._evaluate(robot)
        return np.array([e, min(rho - self.rho_target, 0.0)]), J

    def compute_error(self, robot: RobotModel) -> np.ndarray:
        return self.compute_error_and_jacobian(robot)[0]

    def compute_jacobian(self, robot: RobotModel) -> np.ndarray:
        return self.compute_error_and_jacobian(robot)[1]

    def compute_qp_objective(self, robot: RobotModel) -> Objective:
        if self.weight is not self._weight_of:
            self._weight_of, self._sw_floats = self.weight, self.row_sqrt_weights(2).tolist()
        sw_axis, sw_rho = self._sw_floats
        _, e, rho, Jt = self._evaluate(robot, sw_axis, sw_rho)  # √W J (2, nv)
        e_rho = rho - self.rho_target
        e_axis, e_rho = sw_axis * e, sw_rho * (0.0 if e_rho > 0.0 else e_rho)  # √W e (min(·, 0))
        mu = self.lm_damping * (e_axis * e_axis + e_rho * e_rho)
        return Objective.least_squares(Jt, np.array((self.gain * e_axis, self.gain * e_rho)), mu)
