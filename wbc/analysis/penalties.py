"""Joint-limit and obstacle penalty functions (paper section 4.1-4.2, eqs 12-23; method.md 3-5).

Pure numpy on joint positions, their bounds and distances; no robot model. Conventions:

- ``q``, ``q_min``, ``q_max`` have shape (n,), radians (metres for prismatic joints). Bounds may be ±inf
  (the base joints): such a joint is never penalised (weight 1, gradient 0, factor term 1).
- A *weight* is ≥ 1 (1 = free, larger = slower, the diagonal of the WLN metric W of method.md 3); a
  *penalty* or *factor* is in [0, 1] (1 = free). The extended manipulability uses pen = (w·o)^(-1/2).
- ``w_plus`` / ``o_plus`` weigh positive motion of a joint, ``w_minus`` / ``o_minus`` negative motion.
- Distances are metres. Several robot-obstacle pairs are combined by summing their potentials,
  F(q) = Σ_p f(d_p(q)), so one pair reduces exactly to method.md 5 and near pairs dominate.

Clamping (so nothing is NaN or inf, even at or beyond a limit or in contact):
- joints are clamped into [q_min + ε, q_max − ε] with ε = 1e-10 (method.md 3), and |g_i| ≤ 1e10;
- distances are used as d_eff = max(d − d_min, 1e-6) in f and f′; weights are capped at 1e10.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from wbc.errors import InputError

# Joints closer than this to a limit (or beyond it) are evaluated at this distance inside (Simox).
LIMIT_EPS = 1e-10
# Cap of every gradient magnitude and weight, so products and square roots stay finite.
WEIGHT_CAP = 1e10
# The motion-based metric weights (method.md 3, 5) drop to 1 when a joint's last step moved it away from the
# limit or obstacle; a step × gradient product within this of zero (rad² for a joint limit, dimensionless
# for the obstacle potential) counts as rest, which keeps the weight as an exact zero step does: the smoother's
# round-off steps of a resting joint (~1e-20) would otherwise flip its weight by up to 1e4 from tick to tick.
REST_PRODUCT = 1e-12
# Smallest effective distance d − d_min used in the potential (method.md 5 edge cases), metres.
D_EFF_MIN = 1e-6
# Below this effective distance the robot counts as in collision: Simox's rule, the measure is 0.
COLLISION_EPS = 1e-10


@dataclass(frozen=True)
class PenaltyParameters:
    """Parameters of the penalties (see the README section "Penalty parameters" for the defaults).

    k: eq 15 scaling coefficient (dimensionless). rho: eq 19 amplitude. alpha: eq 19 decay rate, 1/m.
    beta: eq 19 power of 1/d (dimensionless). d_min: P's d_m in metres, the potential uses d − d_min.
    normalize: method.md 4 (multiply each eq 15 factor by 4 so mid-range gives 1 − e^{−k}).
    kappa_rot: weight of the rotational rows in 6-D scalars (method.md 2, Simox uses 0.15).
    """

    k: float = 50.0
    rho: float = 1.0
    alpha: float = 40.0
    beta: float = 1.0
    d_min: float = 0.0
    normalize: bool = True
    kappa_rot: float = 1.0

    def __post_init__(self) -> None:
        for name in ("k", "rho", "kappa_rot", "alpha", "beta", "d_min"):
            value = getattr(self, name)
            positive = name in ("k", "rho", "kappa_rot")
            if not (np.isfinite(value) and (value > 0 if positive else value >= 0)):
                raise InputError(f"penalty parameter {name} = {value!r}: expected a finite number "
                                 f"{'> 0' if positive else '>= 0'}")


def _bounds(q: np.ndarray, q_min: np.ndarray, q_max: np.ndarray) -> tuple[np.ndarray, ...]:
    """(q clamped inside the bounds, q_min, q_max, finite mask), all shape (n,).

    Unbounded joints get the stand-in range [-1, 1] and q = 0 so the formulas stay finite; callers then
    replace their values through the mask.
    """
    q = np.asarray(q, dtype=float)
    q_min = np.broadcast_to(np.asarray(q_min, dtype=float), q.shape)
    q_max = np.broadcast_to(np.asarray(q_max, dtype=float), q.shape)
    bad = np.flatnonzero(~(q_min < q_max))
    if bad.size:
        i = int(bad[0])
        raise InputError(f"joint {i}: q_min = {q_min[i]} must be below q_max = {q_max[i]}")
    bad = np.flatnonzero(~np.isfinite(q))
    if bad.size:
        raise InputError(f"q[{int(bad[0])}] = {q[bad[0]]}: not finite")
    finite = np.isfinite(q_min) & np.isfinite(q_max)
    lo = np.where(finite, q_min, -1.0)
    hi = np.where(finite, q_max, 1.0)
    eps = np.minimum(LIMIT_EPS, 0.25 * (hi - lo))
    q_c = np.where(finite, np.clip(np.where(finite, q, 0.0), lo + eps, hi - eps), 0.0)
    return q_c, lo, hi, finite


def joint_limit_criterion(q: np.ndarray, q_min: np.ndarray, q_max: np.ndarray) -> np.ndarray:
    """Per-joint terms of L(θ) (P eq 12, method.md 3 H(θ)), shape (n,); L = their sum.

    term_i = Δ_i² / [4 (θ_max − θ_i)(θ_i − θ_min)]: 1 at mid-range, → ∞ at a limit (≤ ~Δ·2.5e9 after
    clamping), exactly 1 for a joint with infinite bounds (the limit of the term as Δ → ∞).
    """
    q_c, lo, hi, finite = _bounds(q, q_min, q_max)
    span = hi - lo
    return np.where(finite, span**2 / (4.0 * (hi - q_c) * (q_c - lo)), 1.0)


def joint_limit_gradient(q: np.ndarray, q_min: np.ndarray, q_max: np.ndarray) -> np.ndarray:
    """g = ∂L/∂θ (P eq 14, method.md 3), shape (n,), 1/rad.

    g_i = Δ_i² (2θ_i − θ_max − θ_min) / [4 (θ_max − θ_i)² (θ_i − θ_min)²]; 0 at mid-range, |g_i| grows
    monotonically toward either limit, capped at 1e10 within 1e-10 of (or beyond) a limit; 0 for infinite
    bounds.
    """
    q_c, lo, hi, finite = _bounds(q, q_min, q_max)
    span = hi - lo
    g = span**2 * (2.0 * q_c - hi - lo) / (4.0 * (hi - q_c) ** 2 * (q_c - lo) ** 2)
    return np.where(finite, np.clip(g, -WEIGHT_CAP, WEIGHT_CAP), 0.0)


def directional_joint_limit_weights(
    q: np.ndarray, q_min: np.ndarray, q_max: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(w_minus, w_plus), each shape (n,), ≥ 1: P eq 16, static directional variant of method.md 3.

    In the upper half of the range (|θ − θ_min| > |θ_max − θ|) positive motion approaches the nearer
    limit: w⁺ = 1 + |g|, w⁻ = 1; otherwise w⁻ = 1 + |g|, w⁺ = 1. Both are 1 at mid-range.
    """
    q_c, lo, hi, _ = _bounds(q, q_min, q_max)
    weight = 1.0 + np.abs(joint_limit_gradient(q, q_min, q_max))
    upper = (q_c - lo) > (hi - q_c)
    return np.where(upper, 1.0, weight), np.where(upper, weight, 1.0)


def motion_joint_limit_weights(
    q: np.ndarray, q_prev_velocity: np.ndarray | None, q_min: np.ndarray, q_max: np.ndarray
) -> np.ndarray:
    """Chan–Dubey motion-based weights w (n,), the diagonal of the WLN metric W (P eq 13, method.md 3).

    w_i = 1 + |g_i| unless joint i last moved away from its nearer limit (q̇_i^prev·(θ_i − m_i) below
    −``REST_PRODUCT``; a resting joint keeps its weight), then 1. ``q_prev_velocity`` None (first step)
    penalises every joint (conservative). The formula is ``chan_dubey_weights``, which the controller's
    joint-limit metric calls too.
    """
    q_c, lo, hi, _ = _bounds(q, q_min, q_max)
    moving = q_prev_velocity is not None
    velocity = np.asarray(q_prev_velocity, dtype=float) if moving else np.zeros_like(q_c)
    return chan_dubey_weights(q_c, lo, hi, np.broadcast_to(velocity, q_c.shape), moving, np.empty_like(q_c))


@njit(cache=True)
def chan_dubey_weights(q: np.ndarray, lo: np.ndarray, hi: np.ndarray, velocity: np.ndarray, moving: bool,
                       out: np.ndarray) -> np.ndarray:
    """The Chan–Dubey weights (P eqs 13-14, method.md 3) of n joints with finite bounds lo < hi (n,) into out
    (n,), returned: w_i = 1 + min(|g_i|, ``WEIGHT_CAP``) with g_i = Δ_i² (2θ_i − θ_max − θ_min) /
    [4 (θ_max − θ_i)² (θ_i − θ_min)²] at θ_i clamped ``LIMIT_EPS`` inside the bounds, and 1 where ``moving``
    and velocity_i·(θ_i − m_i) < −``REST_PRODUCT`` (the last motion left the nearer limit; velocity (n,) may
    be the last step, only its sign counts). Compiled (numba); ``.py_func`` is the same code in Python."""
    for i in range(q.shape[0]):
        span = hi[i] - lo[i]
        eps = min(LIMIT_EPS, 0.25 * span)
        qc = min(max(q[i], lo[i] + eps), hi[i] - eps)
        g = span * span * (2.0 * qc - hi[i] - lo[i]) / (4.0 * (hi[i] - qc) ** 2 * (qc - lo[i]) ** 2)
        w = 1.0 + min(abs(g), WEIGHT_CAP)
        if moving and velocity[i] * (qc - 0.5 * (lo[i] + hi[i])) < -REST_PRODUCT:
            w = 1.0
        out[i] = w
    return out


def joint_limit_factor(
    q: np.ndarray, q_min: np.ndarray, q_max: np.ndarray, k: float = 50.0, normalize: bool = True
) -> float:
    """Scalar joint-limit factor P_JL ∈ [0, 1] (P eq 15, method.md 4), a multiplier of a scalar measure.

    P_JL = 1 − exp(−k ∏_i c·(θ_max − θ_i)(θ_i − θ_min)/Δ_i²), c = 4 if ``normalize`` else 1 (Simox).
    Normalised: 1 − e^{−k} at mid-range, 0 at any limit (θ is clamped, so beyond a limit is also 0 up to
    ~1e-10). Joints with infinite bounds are left out of the product.
    """
    q_c, lo, hi, finite = _bounds(q, q_min, q_max)
    scale = 4.0 if normalize else 1.0
    terms = np.where(finite, scale * (hi - q_c) * (q_c - lo) / (hi - lo) ** 2, 1.0)
    return float(1.0 - np.exp(-k * np.prod(terms)))


def _effective_distance(d: np.ndarray, d_min: float) -> np.ndarray:
    return np.maximum(np.asarray(d, dtype=float) - d_min, D_EFF_MIN)


def obstacle_potential(
    d: np.ndarray | float, rho: float = 1.0, alpha: float = 40.0, beta: float = 1.0, d_min: float = 0.0
) -> np.ndarray:
    """f(d) = ρ e^{−α d} d^{−β} (P eq 19, method.md 5) on d_eff = max(d − d_min, 1e-6), same shape as d.

    Decreases monotonically with d (for α, β ≥ 0), → 0 far away (0 for d = inf), finite at d ≤ d_min.
    """
    d_eff = _effective_distance(d, d_min)
    return rho * np.exp(-alpha * d_eff) * d_eff**-beta


def obstacle_potential_derivative(
    d: np.ndarray | float, rho: float = 1.0, alpha: float = 40.0, beta: float = 1.0, d_min: float = 0.0
) -> np.ndarray:
    """f′(d) = −ρ e^{−α d} d^{−β} (α + β/d) (P eq 20, method.md 5), 1/m, ≤ 0, on the clamped d_eff.

    For d − d_min ≤ 1e-6 it returns the (finite) value at the clamp, about −ρ·1e12 for α = 40, β = 1.
    """
    d_eff = _effective_distance(d, d_min)
    return -obstacle_potential(d, rho, alpha, beta, d_min) * (alpha + beta / d_eff)


def obstacle_potential_gradient(
    d: np.ndarray, distance_jacobian: np.ndarray, rho: float = 1.0, alpha: float = 40.0, beta: float = 1.0,
    d_min: float = 0.0,
) -> np.ndarray:
    """∇F = Σ_p f′(d_p) ∂d_p/∂θ (P eq 18, 21; method.md 5), shape (n,).

    d: distances (p,), metres. distance_jacobian: ∂d_p/∂θ (p, n), rows (e/d)ᵀ(J_a − J_b), dimensionless for
    revolute joints. Pairs with d = inf (beyond a query cutoff) contribute 0.
    """
    d = np.atleast_1d(np.asarray(d, dtype=float))
    distance_jacobian = np.atleast_2d(np.asarray(distance_jacobian, dtype=float))
    if distance_jacobian.shape[0] != d.size:
        raise InputError(f"distance_jacobian: shape {distance_jacobian.shape}, expected ({d.size}, n) for "
                         f"{d.size} distances")
    gradient = obstacle_gradient(d, distance_jacobian, rho, alpha, beta, d_min, np.empty(distance_jacobian.shape[1]))
    return np.clip(gradient, -WEIGHT_CAP, WEIGHT_CAP)


def in_collision(d: np.ndarray | float, d_min: float = 0.0) -> bool:
    """True when any pair has d − d_min < 1e-10: Simox's rule sets the penalised measure to 0 then."""
    d = np.asarray(d, dtype=float)
    return bool(d.size and np.min(d) - d_min < COLLISION_EPS)


def directional_obstacle_weights(
    d: np.ndarray, distance_jacobian: np.ndarray, rho: float = 1.0, alpha: float = 40.0, beta: float = 1.0,
    d_min: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """(o_minus, o_plus), each shape (n,), ≥ 1: per-joint directional reading of P eq 22 (method.md 5).

    γ_i = |∇F_i|. o_i⁺ = 1 + γ_i if ∇F_i > 0 (positive motion of joint i raises the potential, i.e. closes
    the gap: ∂d/∂θ_i < 0 for a single pair), else 1; o_i⁻ = 1 + γ_i if ∇F_i < 0, else 1. Weights are
    capped at 1e10; with no pairs (p = 0) both are 1. In collision see ``in_collision``.
    """
    grad = obstacle_potential_gradient(d, distance_jacobian, rho, alpha, beta, d_min)
    weight = np.minimum(1.0 + np.abs(grad), WEIGHT_CAP)
    return np.where(grad < 0, weight, 1.0), np.where(grad > 0, weight, 1.0)


def motion_obstacle_weights(
    potential_gradient: np.ndarray, q_prev_velocity: np.ndarray | None
) -> np.ndarray:
    """Motion-based obstacle weights o (n,) for the WLN metric (method.md 5, the Chan–Dubey analogue).

    o_i = 1 + |∇F_i| (capped at ``WEIGHT_CAP``) unless the previous motion of joint i lowered the potential
    (q̇_i ∇F_i below −``REST_PRODUCT``: it opened the gap; a resting joint keeps its weight), then 1; None
    (first step) penalises every joint. Combine as W = diag(w_i·o_i). The formula is
    ``motion_weights_from_gradient``, which the controller's obstacle metric calls too.
    """
    grad = np.asarray(potential_gradient, dtype=float)
    moving = q_prev_velocity is not None
    velocity = np.asarray(q_prev_velocity, dtype=float) if moving else np.zeros_like(grad)
    return motion_weights_from_gradient(grad, np.broadcast_to(velocity, grad.shape), moving, np.empty_like(grad))


@njit(cache=True)
def obstacle_gradient(d: np.ndarray, jacobian: np.ndarray, rho: float, alpha: float, beta: float, d_min: float,
                      out: np.ndarray) -> np.ndarray:
    """∇F = Σ_p f′(d_p) ∂d_p/∂θ (P eqs 18, 20, 21; method.md 5) into out (n,), returned: d (p,) m, jacobian
    (p, n); f′(d) = −ρ e^{−α d} d^{−β} (α + β/d) on d_eff = max(d − d_min, ``D_EFF_MIN``); a pair at d = inf
    adds 0. Compiled (numba); ``.py_func`` is the same code in Python."""
    out[:] = 0.0
    for p in range(d.shape[0]):
        de = max(d[p] - d_min, D_EFF_MIN)
        fprime = -rho * np.exp(-alpha * de) * de ** -beta * (alpha + beta / de)
        if fprime == 0.0:
            continue
        for j in range(out.shape[0]):
            out[j] += fprime * jacobian[p, j]
    return out


@njit(cache=True)
def motion_weights_from_gradient(gradient: np.ndarray, velocity: np.ndarray, moving: bool,
                                 out: np.ndarray) -> np.ndarray:
    """o_i = min(1 + |∇F_i|, ``WEIGHT_CAP``), or 1 where ``moving`` and velocity_i·∇F_i < −``REST_PRODUCT``
    (``motion_obstacle_weights``; velocity (n,) may be the last step, only its sign counts), into out (n,)."""
    for j in range(gradient.shape[0]):
        w = min(1.0 + abs(gradient[j]), WEIGHT_CAP)
        if moving and velocity[j] * gradient[j] < -REST_PRODUCT:
            w = 1.0
        out[j] = w
    return out


def obstacle_diagnostic(o_minus: np.ndarray, o_plus: np.ndarray) -> float:
    """P eq 23's average weight (1/n) Σ_i max(o_i⁻, o_i⁺): a diagnostic scalar only, never a weight (method.md 5)."""
    o = np.maximum(np.asarray(o_minus, dtype=float), np.asarray(o_plus, dtype=float))
    return float(np.mean(o)) if o.size else 1.0


def penalties(w: np.ndarray, o: np.ndarray | None = None) -> np.ndarray:
    """pen = (w·o)^(-1/2) ∈ (0, 1] (method.md 6 inputs), same shape; o = None means no obstacles."""
    total = np.asarray(w, dtype=float) if o is None else np.asarray(w, dtype=float) * np.asarray(o, dtype=float)
    return 1.0 / np.sqrt(np.minimum(total, WEIGHT_CAP))


def simox_obstacle_rows(
    m: int, d: float, obstacle_direction: np.ndarray, distance_jacobian: np.ndarray, rho: float = 1.0,
    alpha: float = 40.0, beta: float = 1.0, d_min: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Simox's Cartesian row penalties (P⁻, P⁺), each (m, n), for the nearest pair (method.md 5, static variant).

    obstacle_direction: o (3,), world axes, from the robot's witness point toward the obstacle (p_b − p_a).
    distance_jacobian: ∂d/∂θ (n,) of that pair; it stands for Simox's (J_vᵀo)/d, here with the witness
    point's Jacobian. c_j = (1 + |f′(d)|·|∂d/∂θ_j|)^(-1/2); translational row i of P⁺ is cᵀ if o_i > 0
    (moving along +axis i approaches the obstacle), otherwise row i of P⁻; rotational rows stay 1. In
    collision (d − d_min < 1e-10) both are 0, so the measure is 0.
    """
    grad = np.asarray(distance_jacobian, dtype=float)
    rows_minus, rows_plus = np.ones((m, grad.size)), np.ones((m, grad.size))
    if d - d_min < COLLISION_EPS:
        return 0.0 * rows_minus, 0.0 * rows_plus
    fprime = obstacle_potential_derivative(d, rho, alpha, beta, d_min)
    c = penalties(1.0 + np.abs(fprime) * np.abs(grad))
    for i in range(min(m, 3)):
        (rows_plus if obstacle_direction[i] > 0 else rows_minus)[i] = c
    return rows_minus, rows_plus
