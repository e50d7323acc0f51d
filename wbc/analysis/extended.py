"""Augmented (penalised) Jacobians per hyperoctant and the extended manipulability (P eqs 24-29, method.md 6).

Inputs are a task Jacobian J (m, n) with rows [v; ω] (m = 6), or the translational block (m = 3): the
hand's LOCAL_WORLD_ALIGNED Jacobian for non-coordinated tasks or J_rel for coordinated ones (P eq 25), and
per-joint penalties pen⁻, pen⁺ ∈ (0, 1] (n,), pen^± = (w^± o^±)^(-1/2) from ``wbc.analysis.penalties``.

For each of the 2^m sign patterns s (bit i of the octant index k set ⇒ s_i = −1) the penalised Jacobian is

    Ĵ_k[i, j] = J[i, j] · P^{sign s_i}[i, j] · pen_j^τ,   τ = + iff s_i·J[i, j] ≥ 0 (J[i, j] = 0 counts as +),

i.e. to move along s_i e_i joint j must turn in direction sign(s_i J_ij) and is penalised for that direction.
P^± are Simox's Cartesian row penalties (method.md 5, ``obstacle_mode="simox_rows"``), ones by default.
w_ext = min_k ∏_{i≤r} σ_i(Ĵ_k) and C_ext = min_k σ_r(Ĵ_k)/σ_1(Ĵ_k) (P eq 29 read per octant, then the
minimum, as Simox does). Ĵ_k jumps where J_ij changes sign: use it for analysis, not for gradients.

With every penalty equal to 1 each Ĵ_k is J, so w_ext and C_ext equal the conventional w and c. Entry-wise
shrinking can in rare cases raise ∏σ of every octant slightly (a random 4×5 J with both directions of
several joints penalised: +0.2 %), so "w_ext ≤ w" holds on the robot's configurations, not as a theorem.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from typing import Any

import numpy as np

from wbc.analysis.penalties import (
    PenaltyParameters,
    directional_joint_limit_weights,
    directional_obstacle_weights,
    in_collision,
    joint_limit_factor,
    obstacle_diagnostic,
    penalties,
    simox_obstacle_rows,
)
from wbc.errors import InputError

OBSTACLE_MODES = ("per_joint", "simox_rows")


@cache
def hyperoctant_signs(m: int) -> np.ndarray:
    """Sign patterns (2^m, m) of ±1: row k has s_i = −1 where bit i of k is set (method.md 6). Read-only."""
    k = np.arange(2**m)[:, None]
    signs = np.where((k >> np.arange(m)) & 1, -1.0, 1.0)
    signs.setflags(write=False)
    return signs


def penalised_jacobians(
    J: np.ndarray,
    pen_minus: np.ndarray,
    pen_plus: np.ndarray,
    rows_minus: np.ndarray | None = None,
    rows_plus: np.ndarray | None = None,
) -> np.ndarray:
    """The 2^m penalised Jacobians Ĵ_k (2^m, m, n) of J (m, n) (method.md 6), vectorised over octants.

    pen_minus, pen_plus: (n,) penalties of negative / positive joint motion. rows_minus, rows_plus: (m, n)
    Cartesian row penalties P⁻ (used where s_i < 0) and P⁺ (s_i > 0); None means ones.
    """
    J = np.asarray(J, dtype=float)
    if J.ndim != 2:
        raise InputError(f"J: shape {J.shape}, expected (m, n)")
    m, n = J.shape
    pen_minus, pen_plus = (np.asarray(p, dtype=float) for p in (pen_minus, pen_plus))
    if pen_minus.shape != (n,) or pen_plus.shape != (n,):
        raise InputError(f"pen_minus, pen_plus: shapes {pen_minus.shape}, {pen_plus.shape}, expected ({n},)")
    s = hyperoctant_signs(m)[:, :, None]                      # (K, m, 1)
    same_sign = s * np.where(J >= 0.0, 1.0, -1.0) > 0.0       # (K, m, n): joint moves in + direction
    J_hat = J * np.where(same_sign, pen_plus, pen_minus)
    if rows_minus is not None or rows_plus is not None:
        ones = np.ones((m, n))
        P_minus = ones if rows_minus is None else np.asarray(rows_minus, dtype=float)
        P_plus = ones if rows_plus is None else np.asarray(rows_plus, dtype=float)
        if P_minus.shape != (m, n) or P_plus.shape != (m, n):
            raise InputError(f"rows_minus, rows_plus: shapes {P_minus.shape}, {P_plus.shape}, expected ({m}, {n})")
        J_hat *= np.where(s > 0.0, P_plus, P_minus)
    return J_hat


@dataclass(frozen=True)
class ExtendedManipulability:
    """Result of ``extended_manipulability``.

    manipulability: w_ext = min_k w_k. inverse_condition_number: C_ext = min_k c_k.
    octant_manipulability, octant_inverse_condition_number: w_k, c_k, shape (2^m,).
    worst_octant: argmin_k w_k; worst_signs: its sign pattern s (m,).
    """

    manipulability: float
    inverse_condition_number: float
    octant_manipulability: np.ndarray
    octant_inverse_condition_number: np.ndarray
    worst_octant: int
    worst_signs: np.ndarray


def _rows_scaled(J: np.ndarray, kappa_rot: float) -> np.ndarray:
    J = np.asarray(J, dtype=float)
    if J.shape[0] == 6 and kappa_rot != 1.0:
        J = J.copy()
        J[3:] *= kappa_rot
    return J


def _rank(J: np.ndarray, r: int | None) -> int:
    k = min(J.shape)
    if r is None:
        return k
    if not 1 <= r <= k:
        raise InputError(f"r = {r!r}: expected 1 <= r <= min(m, n) = {k}")
    return r


def _measures(sigma: np.ndarray, r: int) -> tuple[np.ndarray, np.ndarray]:
    """(∏_{i<r} σ_i, σ_{r-1}/σ_0 or 0) along the last axis of descending singular values."""
    w = np.prod(sigma[..., :r], axis=-1)
    top = sigma[..., 0]
    c = np.divide(sigma[..., r - 1], top, out=np.zeros_like(top), where=top > 0.0)
    return w, c


def conventional_manipulability(J: np.ndarray, r: int | None = None, kappa_rot: float = 1.0) -> tuple[float, float]:
    """(w, c) of J (m, n) with the same r and κ_rot conventions as the extended measure (method.md 2)."""
    J = _rows_scaled(J, kappa_rot)
    w, c = _measures(np.linalg.svd(J, compute_uv=False), _rank(J, r))
    return float(w), float(c)


def extended_manipulability(
    J: np.ndarray,
    pen_minus: np.ndarray,
    pen_plus: np.ndarray,
    *,
    rows_minus: np.ndarray | None = None,
    rows_plus: np.ndarray | None = None,
    kappa_rot: float = 1.0,
    r: int | None = None,
) -> ExtendedManipulability:
    """Extended manipulability w_ext and extended inverse condition number C_ext (P eqs 26-29, method.md 6).

    J: (6, n) task Jacobian [v; ω] (rotational rows scaled by ``kappa_rot``) or any (m, n) block, e.g. the
    translational (3, n) one (8 octants). pen_minus, pen_plus: (n,) joint penalties in (0, 1].
    rows_minus, rows_plus: optional (m, n) Simox row penalties. r: singular values used (default min(m, n)).
    Cost: 2^m SVDs of m×n (64 for 6-D).
    """
    J = _rows_scaled(J, kappa_rot)
    r = _rank(J, r)
    sigma = np.linalg.svd(penalised_jacobians(J, pen_minus, pen_plus, rows_minus, rows_plus), compute_uv=False)
    w, c = _measures(sigma, r)
    worst = int(np.argmin(w))
    return ExtendedManipulability(
        manipulability=float(w[worst]),
        inverse_condition_number=float(np.min(c)),
        octant_manipulability=w,
        octant_inverse_condition_number=c,
        worst_octant=worst,
        worst_signs=hyperoctant_signs(J.shape[0])[worst].copy(),
    )


def translational_extended_manipulability(
    J: np.ndarray, pen_minus: np.ndarray, pen_plus: np.ndarray, *, r: int | None = None,
    rows_minus: np.ndarray | None = None, rows_plus: np.ndarray | None = None,
) -> ExtendedManipulability:
    """``extended_manipulability`` of the translational rows J[:3] (8 octants, method.md 6).

    rows_minus, rows_plus, if given, are (3, n) or (6, n) (their first 3 rows are used).
    """
    def top(rows: np.ndarray | None) -> np.ndarray | None:
        return None if rows is None else np.asarray(rows, dtype=float)[:3]

    return extended_manipulability(np.asarray(J, dtype=float)[:3], pen_minus, pen_plus,
                                   rows_minus=top(rows_minus), rows_plus=top(rows_plus), r=r)


def conventional_and_proposed(
    J: np.ndarray,
    q: np.ndarray,
    q_min: np.ndarray,
    q_max: np.ndarray,
    distances: np.ndarray | None = None,
    distance_jacobian: np.ndarray | None = None,
    params: PenaltyParameters | None = None,
    r: int | None = None,
    obstacle_mode: str = "per_joint",
    normals: np.ndarray | None = None,
) -> dict[str, Any]:
    """Conventional (no penalties) and proposed (penalised) measures of one task, side by side (P section 5).

    J: (6, n) task Jacobian over the chain's joints; q, q_min, q_max: (n,) those joints' positions and
    bounds. distances: (p,) robot-obstacle distances in metres and distance_jacobian (p, n) their ∂d/∂θ
    over the same joints (None: no obstacles). Joint penalties: directional joint-limit weights (eq 16)
    times, with ``obstacle_mode="per_joint"`` (default), the per-joint directional obstacle weights (eq 22,
    method.md 5); with "simox_rows" the nearest pair's Cartesian row penalties instead (needs ``normals``
    (p, 3), unit vectors from the robot toward the obstacle). In collision (d − d_min < 1e-10) the
    proposed measures are 0 (Simox). Returns plain floats and lists (JSON-ready); ``*_translational``
    entries use rows 0:3 (8 octants).
    """
    params = params or PenaltyParameters()
    if obstacle_mode not in OBSTACLE_MODES:
        raise InputError(f"obstacle_mode = {obstacle_mode!r}: expected one of {list(OBSTACLE_MODES)}")
    J = np.asarray(J, dtype=float)
    n = J.shape[1]
    w_minus, w_plus = directional_joint_limit_weights(q, q_min, q_max)
    if distances is None or np.size(distances) == 0:
        distances, distance_jacobian, normals = np.zeros(0), np.zeros((0, n)), np.zeros((0, 3))
    distances = np.atleast_1d(np.asarray(distances, dtype=float))
    distance_jacobian = np.atleast_2d(np.asarray(distance_jacobian, dtype=float))
    shape = (params.rho, params.alpha, params.beta, params.d_min)
    o_minus, o_plus = directional_obstacle_weights(distances, distance_jacobian, *shape)
    rows_minus = rows_plus = None
    if obstacle_mode == "simox_rows":
        if normals is None:
            raise InputError("obstacle_mode = 'simox_rows' needs the pairs' normals")
        o_minus = o_plus = np.ones(n)
        if distances.size:
            k = int(np.argmin(distances))
            rows_minus, rows_plus = simox_obstacle_rows(J.shape[0], float(distances[k]), np.asarray(normals)[k],
                                                        distance_jacobian[k], *shape)
    pen_minus, pen_plus = penalties(w_minus, o_minus), penalties(w_plus, o_plus)
    colliding = in_collision(distances, params.d_min)
    out: dict[str, Any] = {
        "joint_limit_factor": joint_limit_factor(q, q_min, q_max, params.k, params.normalize),
        "w_minus": w_minus.tolist(), "w_plus": w_plus.tolist(),
        "o_minus": o_minus.tolist(), "o_plus": o_plus.tolist(),
        "obstacle_average": obstacle_diagnostic(o_minus, o_plus),
        "in_collision": colliding,
    }
    for label, rows in (("", slice(None)), ("_translational", slice(0, 3))):
        r_rows = None if label else r
        w, c = conventional_manipulability(J[rows], r_rows, params.kappa_rot)
        ext = extended_manipulability(
            J[rows], pen_minus, pen_plus, kappa_rot=params.kappa_rot, r=r_rows,
            rows_minus=None if rows_minus is None else rows_minus[rows],
            rows_plus=None if rows_plus is None else rows_plus[rows])
        out[f"conventional{label}"] = {"manipulability": w, "inverse_condition_number": c}
        out[f"proposed{label}"] = {
            "manipulability": 0.0 if colliding else ext.manipulability,
            "inverse_condition_number": 0.0 if colliding else ext.inverse_condition_number,
            "worst_signs": ext.worst_signs.astype(int).tolist(),
        }
    return out
