"""Major-axis similarity index and the differentiable alignment quantities (paper eq 30, method.md 7-8).

All quantities use the translational block J_v (3, n) of a LOCAL_WORLD_ALIGNED Jacobian and its
Hessian H_v (n, 3, n) (rows 0:3 of ``kinematic_hessian``). A = J_v J_vᵀ with eigenpairs λ₁ ≥ λ₂ ≥ λ₃.
The derivatives are computed once, by the kernels ``major_axis_jacobian`` and ``alignment_terms``, which the
planner (``wbc.ik``) calls too, and ``alignment_rows``, which forms ``EllipsoidAlignmentTask``'s rows with them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from wbc.analysis.hessian import chain_hessian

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


def _flip(v1: np.ndarray, theta_desired: np.ndarray | None) -> bool:
    """Whether v₁ needs its sign flipped: v₁ᵀθ_des ≥ 0 with a desired direction, else its largest entry positive."""
    if theta_desired is None:
        return bool(v1[np.argmax(np.abs(v1))] < 0)
    return bool(v1 @ np.asarray(theta_desired, dtype=float) < 0)


def major_axis(J_v: np.ndarray, theta_desired: np.ndarray | None = None) -> MajorAxis:
    """Major axis of the translational velocity ellipsoid of J_v (3, n); its sign is fixed so that
    v₁ᵀθ_des ≥ 0 when a desired direction is given (method.md 8), else so that its largest entry is positive."""
    lam, vec = np.linalg.eigh(J_v @ J_v.T)
    lam, vec = np.clip(lam[::-1], 0.0, None), vec[:, ::-1].copy()
    if _flip(vec[:, 0], theta_desired):
        vec[:, 0] = -vec[:, 0]
    anisotropy = float(lam[1] / lam[0]) if lam[0] > 0 else 1.0
    tie = lam[0] <= 0.0 or lam[0] - lam[1] < TIE_GAP * lam[0]
    return MajorAxis(vec[:, 0], lam, vec, anisotropy, bool(tie))


@njit(cache=True)
def _eigh_descending(J_v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues λ₁ ≥ λ₂ ≥ λ₃ ≥ 0 (clipped against round-off) and eigenvectors (columns) of A = J_v J_vᵀ."""
    A = np.empty((3, 3))
    for r in range(3):
        for s in range(r, 3):
            x = 0.0
            for j in range(J_v.shape[1]):
                x += J_v[r, j] * J_v[s, j]
            A[r, s] = x
            A[s, r] = x
    lam, vec = np.linalg.eigh(A)  # ascending
    return np.maximum(lam[::-1], 0.0), vec[:, ::-1].copy()


@njit(cache=True)
def _ellipsoid_derivative(J_v: np.ndarray, H_v: np.ndarray, k: int, dA: np.ndarray) -> None:
    """∂A/∂q_k = H_{k,v} J_vᵀ + J_v H_{k,v}ᵀ (3, 3) into dA."""
    for r in range(3):
        for s in range(r, 3):
            x = 0.0
            for j in range(J_v.shape[1]):
                x += H_v[k, r, j] * J_v[s, j] + J_v[r, j] * H_v[k, s, j]
            dA[r, s] = x
            dA[s, r] = x


@njit(cache=True)
def _axis_derivative(lam: np.ndarray, vec: np.ndarray, dA: np.ndarray, gap_floor: float, out: np.ndarray) -> None:
    """∂v₁/∂q_k = Σ_{i≥2} v_i v_iᵀ (∂A/∂q_k) v₁ / max(λ₁ − λ_i, gap_floor·λ₁) (3,) into out, from dA = ∂A/∂q_k."""
    out[:] = 0.0
    for i in range(1, 3):
        x = 0.0
        for r in range(3):
            for s in range(3):
                x += vec[r, i] * dA[r, s] * vec[s, 0]
        x /= max(lam[0] - lam[i], gap_floor * lam[0])
        for r in range(3):
            out[r] += x * vec[r, i]


@njit(cache=True)
def major_axis_jacobian(J_v: np.ndarray, H_v: np.ndarray, gap_floor: float, dv1: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray]:
    """The eigenpairs of A = J_v J_vᵀ and ∂v₁/∂q into dv1 (3, n) (method.md 8), from J_v (3, m) and the
    Hessian's translational slices H_v (n, 3, m), H_v[k] = ∂J_v/∂q_k:

        ∂v₁/∂q_k = Σ_{i≥2} v_i v_iᵀ (∂A/∂q_k) v₁ / max(λ₁ − λ_i, gap_floor·λ₁),  ∂A/∂q_k = H_k J_vᵀ + J_v H_kᵀ

    Returns (λ (3,) descending, V (3, 3) with columns v_i); dv1 is for V's sign of v₁, 0 when λ₁ = 0 (J_v = 0).
    The floored gap keeps dv1 finite at a repeated λ₁, where v₁ is not a function of q. Compiled (numba);
    ``.py_func`` is the same code in Python."""
    lam, vec = _eigh_descending(J_v)
    dv1[:] = 0.0
    if lam[0] <= 0.0:
        return lam, vec
    dA = np.empty((3, 3))
    for k in range(H_v.shape[0]):
        _ellipsoid_derivative(J_v, H_v, k, dA)
        _axis_derivative(lam, vec, dA, gap_floor, dv1[:, k])
    return lam, vec


@njit(cache=True)
def alignment_terms(J_v: np.ndarray, H_v: np.ndarray, theta: np.ndarray, gap_floor: float, grad: np.ndarray
                    ) -> tuple[float, float, float]:
    """(e, ρ, |θ̂ᵀv₁|) and [∂e/∂q; ∂ρ/∂q] into grad (2, n) (method.md 8), from J_v (3, m), the Hessian's
    translational slices H_v (n, 3, m), H_v[k] = ∂J_v/∂q_k, and the unit direction θ̂ (3,):

        e = 1 − (θ̂ᵀv₁)²,   ∂e/∂q_k = −2(θ̂ᵀv₁) θ̂ᵀ ∂v₁/∂q_k   (``major_axis_jacobian``, floored gap)
        ρ = θ̂ᵀAθ̂ / tr A,   ∂ρ/∂q_k = [θ̂ᵀ(∂A/∂q_k)θ̂ · tr A − θ̂ᵀAθ̂ · tr ∂A/∂q_k] / (tr A)²

    Both are even in v₁'s sign. With J_v = 0 (no ellipsoid) e = 1, ρ = 0 and grad = 0. Compiled (numba);
    ``.py_func`` is the same code in Python."""
    grad[:] = 0.0
    trace = 0.0
    for r in range(3):
        for j in range(J_v.shape[1]):
            trace += J_v[r, j] * J_v[r, j]
    if trace <= 0.0:
        return 1.0, 0.0, 0.0
    lam, vec = _eigh_descending(J_v)
    c = theta[0] * vec[0, 0] + theta[1] * vec[1, 0] + theta[2] * vec[2, 0]
    num = 0.0  # θ̂ᵀAθ̂ = ‖J_vᵀθ̂‖²
    for j in range(J_v.shape[1]):
        u = theta[0] * J_v[0, j] + theta[1] * J_v[1, j] + theta[2] * J_v[2, j]
        num += u * u
    dA = np.empty((3, 3))
    dv1 = np.empty(3)
    for k in range(H_v.shape[0]):
        _ellipsoid_derivative(J_v, H_v, k, dA)
        _axis_derivative(lam, vec, dA, gap_floor, dv1)
        grad[0, k] = -2.0 * c * (theta[0] * dv1[0] + theta[1] * dv1[1] + theta[2] * dv1[2])
        d_num = 0.0
        for r in range(3):
            for s in range(3):
                d_num += theta[r] * dA[r, s] * theta[s]
        grad[1, k] = (d_num * trace - num * (dA[0, 0] + dA[1, 1] + dA[2, 2])) / (trace * trace)
    return 1.0 - c * c, num / trace, abs(c)


@njit(cache=True)
def alignment_rows(J: np.ndarray, path: np.ndarray, columns: np.ndarray, scale: np.ndarray, theta: np.ndarray,
                   gap_floor: float, axis_scale: float, rho_scale: float, rows: np.ndarray
                   ) -> tuple[float, float, float]:
    """(e, ρ, |θ̂ᵀv₁|) of J̃_v = J_v C (``alignment_terms``, method.md 8) and the rows [axis_scale·∂e/∂q;
    rho_scale·∂ρ/∂q] into rows (2, nv), 0 off the path, from the frame's LWA Jacobian J (6, nv):

        J̃_v = J[0:3, path[columns]] C,   H̃_k = ∂J̃_v/∂q_path[k] = H_k C   (``chain_hessian`` over the path)

    ``path`` (p,) are the ascending velocity indices of every joint that moves the frame (the differentiation
    variables), ``columns`` (m,) the positions of the ellipsoid's joints among them, C = diag(scale) (m,) constant
    (W^{-1/2}, ones for W = I) and θ̂ (3,) a unit vector. Compiled (numba); ``.py_func`` is the same code in
    Python."""
    p, m = path.shape[0], columns.shape[0]
    J_path = np.empty((6, p))
    for r in range(6):
        for c in range(p):
            J_path[r, c] = J[r, path[c]]
    H_v = chain_hessian(J_path, columns, np.empty((p, 3, m)))
    J_v = np.empty((3, m))
    for r in range(3):
        for c in range(m):
            J_v[r, c] = J_path[r, columns[c]] * scale[c]
            for k in range(p):
                H_v[k, r, c] *= scale[c]
    grad = np.empty((2, p))
    e, rho, cosine = alignment_terms(J_v, H_v, theta, gap_floor, grad)
    rows[:, :] = 0.0
    for c in range(p):
        rows[0, path[c]] = axis_scale * grad[0, c]
        rows[1, path[c]] = rho_scale * grad[1, c]
    return e, rho, cosine


def major_axis_derivative(
    J_v: np.ndarray, H_v: np.ndarray, theta_desired: np.ndarray | None = None, gap_floor: float = 1e-3
) -> tuple[np.ndarray, np.ndarray]:
    """The major axis v₁ (3,) and its derivative ∂v₁/∂q (3, n) (``major_axis_jacobian``), v₁ signed as by
    ``major_axis``. The floored gap bounds the derivative by ‖∂A‖/(gap_floor·λ₁) at a repeated top eigenvalue,
    where the true one does not exist; with λ₁ = 0 (J_v = 0) it is 0."""
    dv1 = np.empty((3, H_v.shape[0]))
    _, vec = major_axis_jacobian(np.asarray(J_v, dtype=float), np.asarray(H_v, dtype=float), gap_floor, dv1)
    v1 = vec[:, 0]
    if _flip(v1, theta_desired):
        return -v1, -dv1
    return v1, dv1


def _terms(J_v: np.ndarray, H_v: np.ndarray, theta_desired: np.ndarray, gap_floor: float
           ) -> tuple[float, float, np.ndarray]:
    grad = np.empty((2, H_v.shape[0]))
    theta = _unit(theta_desired, "theta_desired")
    e, rho, _ = alignment_terms(np.asarray(J_v, dtype=float), np.asarray(H_v, dtype=float), theta, gap_floor, grad)
    return e, rho, grad


def alignment_error(J_v: np.ndarray, H_v: np.ndarray, theta_desired: np.ndarray, gap_floor: float = 0.02
                    ) -> tuple[float, np.ndarray]:
    """e = 1 − (θ̂ᵀv₁)² ∈ [0, 1] and its gradient ∂e/∂q (n,) (``alignment_terms``; sign-invariant in v₁).

    ``gap_floor`` (default 0.02, method.md 8) bounds the gradient near ties, where it is only a surrogate.
    """
    e, _, grad = _terms(J_v, H_v, theta_desired, gap_floor)
    return e, grad[0]


def elongation_share(J_v: np.ndarray, H_v: np.ndarray, theta_desired: np.ndarray) -> tuple[float, np.ndarray]:
    """ρ = θ̂ᵀAθ̂ / tr(A) ∈ [0, 1] and ∂ρ/∂q (n,) (``alignment_terms``): smooth, defined at ties, and large only
    when the ellipsoid is long along θ̂. ρ = 0 with a zero gradient when A = 0."""
    _, rho, grad = _terms(J_v, H_v, theta_desired, TIE_GAP)  # ρ does not depend on the gap floor
    return rho, grad[1]
