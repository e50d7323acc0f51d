"""Major-axis similarity index and the differentiable alignment quantities (paper eq 30, method.md 7-8).

All quantities use the translational block J_v (3, n) of a LOCAL_WORLD_ALIGNED Jacobian and its
Hessian H_v (n, 3, n) (rows 0:3 of ``kinematic_hessian``). A = J_v J_vᵀ with eigenpairs λ₁ ≥ λ₂ ≥ λ₃.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TIE_GAP = 1e-3  # method.md 7: λ₁ − λ₂ < TIE_GAP·λ₁ flags a sample whose major axis is arbitrary


def _unit(v: np.ndarray, name: str) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    norm = float(np.linalg.norm(v))
    if not np.isfinite(norm) or norm == 0.0:
        raise ValueError(f"{name} = {v.tolist()}: needs a finite, non-zero direction")
    return v / norm


def similarity_index(theta_desired: np.ndarray, theta_obtained: np.ndarray) -> float:
    """S = |θ_desᵀθ_obt| / (‖θ_des‖‖θ_obt‖) ∈ [0, 1] (paper eq 30 as corrected in method.md 7).

    The absolute value makes S independent of an eigenvector's arbitrary sign.
    """
    return float(min(1.0, abs(_unit(theta_desired, "theta_desired") @ _unit(theta_obtained, "theta_obtained"))))


@dataclass(frozen=True)
class MajorAxis:
    """Top eigenpair of A = J_v J_vᵀ: ``direction`` (3,), ``eigenvalues`` (3,) descending,
    ``anisotropy`` λ₂/λ₁ (0 = needle, 1 = round), ``tie`` True when λ₁ − λ₂ < TIE_GAP·λ₁."""

    direction: np.ndarray
    eigenvalues: np.ndarray
    eigenvectors: np.ndarray
    anisotropy: float
    tie: bool


def major_axis(J_v: np.ndarray, theta_desired: np.ndarray | None = None) -> MajorAxis:
    """Major axis of the translational velocity ellipsoid of J_v (3, n); its sign is fixed so that
    v₁ᵀθ_des ≥ 0 when a desired direction is given (method.md 8), else so that its largest entry is positive."""
    lam, vec = np.linalg.eigh(J_v @ J_v.T)
    lam, vec = np.clip(lam[::-1], 0.0, None), vec[:, ::-1].copy()
    v1 = vec[:, 0]
    if theta_desired is None:
        flip = v1[np.argmax(np.abs(v1))] < 0
    else:
        flip = v1 @ np.asarray(theta_desired, dtype=float) < 0
    if flip:
        vec[:, 0] = -v1
    anisotropy = float(lam[1] / lam[0]) if lam[0] > 0 else 1.0
    tie = lam[0] <= 0.0 or lam[0] - lam[1] < TIE_GAP * lam[0]
    return MajorAxis(vec[:, 0], lam, vec, anisotropy, bool(tie))


def ellipsoid_derivative(J_v: np.ndarray, H_v: np.ndarray) -> np.ndarray:
    """∂A/∂q_k = H_{k,v} J_vᵀ + J_v H_{k,v}ᵀ for all k, shape (n, 3, 3)."""
    HJ = np.einsum("kin,jn->kij", H_v, J_v)
    return HJ + HJ.transpose(0, 2, 1)


def major_axis_derivative(
    J_v: np.ndarray, H_v: np.ndarray, theta_desired: np.ndarray | None = None, gap_floor: float = 1e-3
) -> tuple[np.ndarray, np.ndarray]:
    """The major axis v₁ (3,) and its derivative ∂v₁/∂q (3, n) (method.md 8).

    ∂v₁/∂q_k = Σ_{i≥2} v_i v_iᵀ (∂A/∂q_k) v₁ / max(λ₁ − λ_i, gap_floor·λ₁). At a repeated top eigenvalue the
    true derivative does not exist (v₁ is not a function of q there); the floored gap keeps the returned
    value finite and bounded by ‖∂A‖/(gap_floor·λ₁). With λ₁ = 0 (J_v = 0) the derivative is 0.
    """
    axis = major_axis(J_v, theta_desired)
    lam, vec, v1 = axis.eigenvalues, axis.eigenvectors, axis.direction
    if lam[0] <= 0.0:
        return v1, np.zeros((3, J_v.shape[1]))
    dA = ellipsoid_derivative(J_v, H_v)
    gaps = np.maximum(lam[0] - lam[1:], gap_floor * lam[0])  # (2,)
    coeff = np.einsum("ia,kij,j->ka", vec[:, 1:], dA, v1) / gaps  # (n, 2): v_iᵀ dA_k v₁ / gap_i
    return v1, vec[:, 1:] @ coeff.T


def alignment_error(J_v: np.ndarray, H_v: np.ndarray, theta_desired: np.ndarray, gap_floor: float = 0.02
                    ) -> tuple[float, np.ndarray]:
    """e = 1 − (θ̂ᵀv₁)² ∈ [0, 1] and its gradient ∂e/∂q (n,) (method.md 8; sign-invariant in v₁).

    ``gap_floor`` (default 0.02, method.md 8) bounds the gradient near ties, where it is only a surrogate.
    """
    theta = _unit(theta_desired, "theta_desired")
    v1, dv1 = major_axis_derivative(J_v, H_v, theta, gap_floor)
    c = float(theta @ v1)
    return 1.0 - c * c, -2.0 * c * (theta @ dv1)


def elongation_share(J_v: np.ndarray, H_v: np.ndarray, theta_desired: np.ndarray) -> tuple[float, np.ndarray]:
    """ρ = θ̂ᵀAθ̂ / tr(A) ∈ [0, 1] and ∂ρ/∂q (n,) (method.md 8): smooth, defined at ties, and large only
    when the ellipsoid is long along θ̂. ρ = 0 with a zero gradient when A = 0."""
    theta = _unit(theta_desired, "theta_desired")
    A = J_v @ J_v.T
    trace = float(np.trace(A))
    if trace <= 0.0:
        return 0.0, np.zeros(J_v.shape[1])
    dA = ellipsoid_derivative(J_v, H_v)
    num = float(theta @ A @ theta)
    d_num = np.einsum("i,kij,j->k", theta, dA, theta)
    d_trace = np.trace(dA, axis1=1, axis2=2)
    return num / trace, (d_num * trace - num * d_trace) / trace**2
