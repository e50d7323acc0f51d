"""Align the major axis of a hand's translational velocity ellipsoid with a desired direction (method.md 8).

Beyond the paper's "update until similar" (P eq 30, method.md 7): a differentiable, two-row task on
A = J̃_v J̃_vᵀ (3, 3), J̃_v = J_v W^{-1/2} (3, m) the hand's translational LWA Jacobian over ``chain``
(default hip + arm, method.md 11.1), optionally column-scaled by frozen joint-limit weights W (method.md 3).
With eigenpairs λ₁ ≥ λ₂ ≥ λ₃, v₁ signed so that θ̂ᵀv₁ ≥ 0, and θ̂ the unit desired direction (world axes):

    e_axis = 1 − (θ̂ᵀv₁)²                  ∈ [0, 1]   (sign-invariant)
    e_ρ    = min(ρ − ρ_t, 0),  ρ = θ̂ᵀAθ̂ / tr A  ∈ [0, 1]   (elongation share; ρ_t = ``rho_target``)

Both rows are needed (method.md 8): e_axis alone is cheapest to satisfy by flattening the ellipsoid into a
disc and its gradient vanishes when v₁ is 90° off; ρ is smooth at ties and rewards a needle along θ̂.
Jacobian (2, nv), dimensionless per radian, from the kinematic Hessian H_k = ∂J/∂q_k (method.md 8):

    ∂A/∂q_k = H_{k,v} J̃_vᵀ + J̃_v H_{k,v}ᵀ    (H column-scaled by W^{-1/2} as J̃; W is frozen for the step)
    ∂e_axis/∂q_k = −2(θ̂ᵀv₁) Σ_{i≥2} (θ̂ᵀv_i)(v_iᵀ ∂A/∂q_k v₁) / max(λ₁ − λ_i, gap_floor·λ₁)
    ∂ρ/∂q_k = [θ̂ᵀ(∂A/∂q_k)θ̂ · tr A − θ̂ᵀAθ̂ · tr ∂A/∂q_k] / (tr A)²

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

import math
import struct
from collections.abc import Sequence

import numpy as np

from wbc.errors import InputError
from wbc.robot import Chain, RobotModel
from wbc.tasks.base import Objective, Task, finite_array, joint_weight_scale

# Rows of the hand Jacobian [a; ω] gathered for the cross products of ``_evaluate``: a (3), then [ω; a] with
# rows rolled by one (x_{r+1}) and by two (x_{r+2}), since (x × m)_r = x_{r+1} m_{r+2} − x_{r+2} m_{r+1}
_CROSS_ROWS = np.array([0, 1, 2, 4, 5, 3, 1, 2, 0, 5, 3, 4, 2, 0, 1])

# The 36 floats of S (``_evaluate``) written straight into its buffer: ~0.4 us, where np.array of a tuple
# costs ~1.1 us (NumPy inspects every element)
_PACK_S = struct.Struct("36d")


# Relative eigen-gap below which ``_eigh3`` defers to LAPACK: its cross-product eigenvectors lose
# ~eps·λ₁/gap of accuracy, 1e-13 at this gap, and LAPACK's are accurate at any gap.
_TIE = 1e-3


def _eigh3(A: list[list[float]]) -> tuple[float, ...] | None:
    """Eigenpairs of a symmetric PSD 3×3 ``A`` on Python floats, (λ₁, λ₂, λ₃, v₁, v₂, v₃) flat (12 floats, λ₁ ≥ λ₂
    ≥ λ₃, unit v_i), or None near a tie (relative gap < ``_TIE``), where the caller uses ``np.linalg.eigh``: the
    trigonometric closed form for the eigenvalues, cross products of rows of A − λI for v₁ and v₃, v₂ = v₃ × v₁.
    A 3×3 LAPACK call costs ~10 us of NumPy overhead; this costs ~2.5 us."""
    (a, b, c), (_, d, e), (_, _, f) = A
    q = (a + d + f) / 3.0
    aq, dq, fq = a - q, d - q, f - q
    p2 = (aq ** 2 + dq ** 2 + fq ** 2 + 2.0 * (b * b + c * c + e * e)) / 6.0
    if p2 <= 0.0:
        return None
    p = math.sqrt(p2)
    a0, d0, f0, bp = aq / p, dq / p, fq / p, b / p
    r = 0.5 * (a0 * (d0 * f0 - e * e / p2) - bp * (bp * f0 - e * c / p2) + c / p * (b * e / p2 - d0 * c / p))
    # clipped to [-1, 1] against round-off; conditionals, not min/max: a builtin call costs ~10 float operations
    r = r if r > -1.0 else -1.0
    phi = math.acos(r if r < 1.0 else 1.0) / 3.0
    lam1 = q + 2.0 * p * math.cos(phi)
    lam3 = q + 2.0 * p * math.cos(phi + 2.0 * math.pi / 3.0)
    lam2 = 3.0 * q - lam1 - lam3
    gap12, gap23 = lam1 - lam2, lam2 - lam3
    if (gap23 if gap23 < gap12 else gap12) < _TIE * lam1:
        return None
    v1 = _null_vector(a - lam1, b, c, d - lam1, e, f - lam1)
    if v1 is None:
        return None
    v3 = _null_vector(a - lam3, b, c, d - lam3, e, f - lam3)
    if v3 is None:
        return None
    (x1, y1, z1), (x3, y3, z3) = v1, v3
    return lam1, lam2, lam3, x1, y1, z1, y3 * z1 - z3 * y1, z3 * x1 - x3 * z1, x3 * y1 - y3 * x1, x3, y3, z3


def _null_vector(al: float, b: float, c: float, dl: float, e: float, fl: float
                 ) -> tuple[float, float, float] | None:
    """Unit null vector of the singular symmetric [[al, b, c], [b, dl, e], [c, e, fl]] (A − λI): the longest
    cross product of two of its rows (rows 0 × 1, 0 × 2, 1 × 2; the first one on a tie), or None if all vanish."""
    u0, u1, u2 = b * e - c * dl, c * b - al * e, al * dl - b * b
    v0, v1, v2 = b * fl - c * e, c * c - al * fl, al * e - b * c
    w0, w1, w2 = dl * fl - e * e, e * c - b * fl, b * e - dl * c
    n, x, y, z = 0.0, 0.0, 0.0, 0.0
    nu = u0 * u0 + u1 * u1 + u2 * u2
    if nu > n:
        n, x, y, z = nu, u0, u1, u2
    nv = v0 * v0 + v1 * v1 + v2 * v2
    if nv > n:
        n, x, y, z = nv, v0, v1, v2
    nw = w0 * w0 + w1 * w1 + w2 * w2
    if nw > n:
        n, x, y, z = nw, w0, w1, w2
    if n == 0.0:
        return None
    s = 1.0 / math.sqrt(n)
    return x * s, y * s, z * s


class _Scratch:
    """The intermediates of ``EllipsoidAlignmentTask._evaluate`` for m chain and nv joints: buffers and their
    views, made once (a slice or a reshape costs a NumPy call per tick). A copy or a pickle is a fresh instance:
    copied views would no longer view the copied buffers."""

    __slots__ = ("J_chain", "J_cross", "J_v", "J_vT", "M", "M_cross", "P", "P_rows", "S", "m", "nv", "weights_minus",
                 "weights_plus", "weights_rows")

    def __init__(self, m: int, nv: int) -> None:
        self.m, self.nv = m, nv
        self.J_chain = np.empty((15, m))
        self.J_v, self.J_cross = self.J_chain[:3], self.J_chain[3:].reshape(2, 2, 3, m)
        self.J_vT = self.J_v.T
        self.S = np.empty((12, 3))
        self.M = np.empty((12, m))
        self.M_cross = self.M.reshape(2, 2, 1, 3, m)
        self.P = np.empty((2, 2, 2, 3, m))
        self.P_rows = self.P.reshape(2, -1)
        weights = np.empty((2, 2, 3, m, nv))
        self.weights_rows = weights.reshape(-1, nv)
        self.weights_plus, self.weights_minus = weights

    def __reduce__(self) -> tuple[type[_Scratch], tuple[int, int]]:
        return _Scratch, (self.m, self.nv)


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
        # [−(i ≺ k), i ≽ k] for chain joint i and path joint k (velocity order is path order), 0 for k off the
        # path, shape (2, 1, m, nv); the sign is the one of M_i × ω̃_i = −ω̃_i × M_i. The second cross-product
        # term enters with a minus (``_evaluate``): its weights are the negated ones.
        on_path = np.isin(np.arange(self.nv), self.path_indices)[None, :]
        at_or_after = on_path & (self.chain_indices[:, None] >= np.arange(self.nv)[None, :])
        self._masks = np.stack((-1.0 * (on_path & ~at_or_after), 1.0 * at_or_after))[:, None]
        # flat indices into the C-ordered (6, nv) Jacobian: one ``take`` instead of 2-D fancy indexing
        self._chain_gather = _CROSS_ROWS[:, None] * self.nv + self.chain_indices[None, :]  # (15, m)
        self._scratch = _Scratch(self.chain_indices.size, self.nv)
        self._scale: np.ndarray | None = None  # W^{-1/2} over the chain; None for W = I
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
        self._theta = theta.tolist()
        self._theta_outer = np.outer(theta, theta).tolist()

    def set_joint_weights(self, weights: np.ndarray | None) -> None:
        """Frozen joint-limit weights W = diag(weights) (nv,), each ≥ 1 (method.md 3), or None for W = I."""
        self._scale = joint_weight_scale(weights, self.nv, self.chain_indices, f"{self.name}.joint_weights")

    def measures(self, robot: RobotModel) -> tuple[float, float]:
        """(S, ρ): the similarity index θ̂ᵀv₁ (method.md 7, of the possibly penalised ellipsoid) and ρ."""
        c, rho, _ = self._evaluate(robot)
        return c, rho

    def _evaluate(self, robot: RobotModel, axis_scale: float = 1.0, rho_scale: float = 1.0
                  ) -> tuple[float, float, np.ndarray]:
        """(θ̂ᵀv₁ ≥ 0, ρ, the Jacobian rows [axis_scale·∂e_axis/∂q; rho_scale·∂ρ/∂q] (2, nv)) at the robot's
        configuration; the ρ row is zero when inactive (ρ ≥ ρ_t without ``hold_elongation``). The scales are
        folded into S on floats, so √W costs the objective no NumPy call.

        Both rows are contractions ⟨H̃_k, S J̃_v⟩ of the scaled Hessian H̃_k = ∂J̃_v/∂q_k with a symmetric
        S (3, 3), because xᵀ(∂A/∂q_k)y = ⟨H̃_k, (xyᵀ + yxᵀ)J̃_v⟩ (module docstring):
            e_axis: S = −2(θ̂ᵀv₁)(y v₁ᵀ + v₁ yᵀ),  y = Σ_{i≥2} (θ̂ᵀv_i) v_i / gap_i
            ρ:      S = 2(θ̂θ̂ᵀ tr A − θ̂ᵀAθ̂ I)/(tr A)²
        With M = S J̃_v (3, m) and the cross-product Hessian of method.md 8 this is, for every joint k,
            ⟨H̃_k, M⟩ = ω_k · Σ_{i ≽ k} (ã_i × M_i) + a_k · Σ_{i ≺ k} (M_i × ω̃_i)
        (ã_i, ω̃_i the chain's scaled columns; ω_k, a_k the hand Jacobian's, zero off the path): one product
        of the cross products' two terms with the masked [a; ω] rows, so the (nv, 3, m) Hessian is never formed.
        """
        if self.direction is None:
            raise InputError(f"{self.name}.direction: not set (call set_direction)")
        J = robot.jacobian(self.frame)
        # [ã; [ω̃; ã] rolled by one; rolled by two] (15, m); mode 'clip' (the indices are valid): 'raise' buffers
        b = self._scratch
        J_chain = J.take(self._chain_gather, out=b.J_chain, mode="clip")
        if self._scale is not None:
            J_chain *= self._scale
        J_v = b.J_v
        A = np.dot(J_v, b.J_vT)
        eig = _eigh3(A.tolist())
        if eig is None:
            lam, vec = np.linalg.eigh(A)  # ascending: λ₃, λ₂, λ₁
            lam3, lam2, lam1 = lam.tolist()
            (v3x, v2x, v1x), (v3y, v2y, v1y), (v3z, v2z, v1z) = vec.tolist()
        else:
            lam1, lam2, lam3, v1x, v1y, v1z, v2x, v2y, v2z, v3x, v3y, v3z = eig
        trace = lam1 + lam2 + lam3
        if trace <= 0.0:  # J_v = 0: no ellipsoid, nothing to differentiate
            return 0.0, 0.0, np.zeros((2, self.nv))
        # every term below is even in each v_i, so no sign fixing is needed until c is returned
        tx, ty, tz = self._theta
        cos1, cos2, cos3 = (tx * v1x + ty * v1y + tz * v1z, tx * v2x + ty * v2y + tz * v2z,
                            tx * v3x + ty * v3y + tz * v3z)
        floor = self.gap_floor * lam1
        num = cos1 * cos1 * lam1 + cos2 * cos2 * lam2 + cos3 * cos3 * lam3  # θ̂ᵀAθ̂
        gap3, gap2 = lam1 - lam3, lam1 - lam2  # floored by conditionals: cheaper than calls of max
        k3, k2 = cos3 / (floor if floor > gap3 else gap3), cos2 / (floor if floor > gap2 else gap2)
        yx, yy, yz = k3 * v3x + k2 * v2x, k3 * v3y + k2 * v2y, k3 * v3z + k2 * v2z
        rho = num / trace
        if not (self.hold_elongation or rho < self.rho_target):
            rho_scale = 0.0
        sa, st, se = -2.0 * axis_scale * cos1, 2.0 * rho_scale / trace, 2.0 * rho_scale * num / trace**2
        (txx, txy, txz), (_, tyy, tyz), (_, _, tzz) = self._theta_outer
        # S_axis = sa·(y v₁ᵀ + v₁ yᵀ), S_ρ = st·θ̂θ̂ᵀ − se·I, unrolled on floats (cheaper than NumPy at 3×3)
        axy, axz, ayz = sa * (yx * v1y + v1x * yy), sa * (yx * v1z + v1x * yz), sa * (yy * v1z + v1y * yz)
        rxy, rxz, ryz = st * txy, st * txz, st * tyz
        sa2 = 2.0 * sa
        sxx, syy, szz = sa2 * yx * v1x, sa2 * yy * v1y, sa2 * yz * v1z
        pxx, pyy, pzz = st * txx - se, st * tyy - se, st * tzz - se
        # S_axis's then S_ρ's rows, each rolled by two then by one, so that M's rows come out as the m_{r+2},
        # m_{r+1} of the cross products: rows (z, x, y), then rows (y, z, x)
        _PACK_S.pack_into(b.S, 0, axz, ayz, szz, sxx, axy, axz, axy, syy, ayz,
                          axy, syy, ayz, axz, ayz, szz, sxx, axy, axz,
                          rxz, ryz, pzz, pxx, rxy, rxz, rxy, pyy, ryz,
                          rxy, pyy, ryz, rxz, ryz, pzz, pxx, rxy, rxz)
        np.dot(b.S, J_v, out=b.M)  # M (12, m), seen (2, 2, 1, 3, m): [M_axis, M_ρ] × [rolled by two, by one]
        # P[n, t, x] = x_{r+1} m_{r+2} (t = 0) and x_{r+2} m_{r+1} (t = 1) for x ∈ {ω̃, ã}: x × M_n = P[n, 0] − P[n, 1]
        np.multiply(b.J_cross, b.M_cross, out=b.P)  # (n, t, x, 3, m)
        # ⟨H̃_k, M_n⟩ = Σ over the chain of (x × M_n)·(ω_k where i ≽ k for x = ã; −a_k where i ≺ k for x = ω̃);
        # the weights carry the sign of t, so one product contracts over (t, x, row, i); the t = 1 half negates the
        # t = 0 half (the masks are 0 or ±1: the same bits as a product with the negated masks, at half the cost)
        np.multiply(self._masks, J.reshape(2, 3, 1, -1), out=b.weights_plus)  # (x, 3, m, nv): ω̃ with a, ã with ω
        np.negative(b.weights_plus, out=b.weights_minus)
        rows = np.dot(b.P_rows, b.weights_rows)
        return abs(cos1), rho, rows

    def compute_error_and_jacobian(self, robot: RobotModel) -> tuple[np.ndarray, np.ndarray]:
        c, rho, J = self._evaluate(robot)
        return np.array([1.0 - c * c, min(rho - self.rho_target, 0.0)]), J

    def compute_error(self, robot: RobotModel) -> np.ndarray:
        return self.compute_error_and_jacobian(robot)[0]

    def compute_jacobian(self, robot: RobotModel) -> np.ndarray:
        return self.compute_error_and_jacobian(robot)[1]

    def compute_qp_objective(self, robot: RobotModel) -> Objective:
        if self.weight is not self._weight_of:
            self._weight_of, self._sw_floats = self.weight, self.row_sqrt_weights(2).tolist()
        sw_axis, sw_rho = self._sw_floats
        c, rho, Jt = self._evaluate(robot, sw_axis, sw_rho)  # √W J (2, nv)
        e_rho = rho - self.rho_target
        e_axis, e_rho = sw_axis * (1.0 - c * c), sw_rho * (0.0 if e_rho > 0.0 else e_rho)  # √W e (min(·, 0))
        mu = self.lm_damping * (e_axis * e_axis + e_rho * e_rho)
        return Objective.least_squares(Jt, np.array((self.gain * e_axis, self.gain * e_rho)), mu)
