"""Yoshikawa manipulability, velocity and force ellipsoids, inverse condition number (paper eqs 3-4, 8).

Conventions (method.md 0, 2): J has shape (m, n) and rows [v; ω] (linear first). Its thin SVD is
J = U Σ Vᵀ with σ₁ ≥ … ≥ σ_k, k = min(m, n); A = J Jᵀ has eigenpairs (λ_i = σ_i², u_i).
Mixed-unit 6×6 ellipsoids are meaningless as shapes, so ellipsoids are built on the translational block
(rows 0:3) unless a caller passes another block explicitly. The gradients of measures of the singular values
are the kernel ``singular_value_gradient``, which ``manipulability_gradient`` and ``ManipulabilityTask`` call.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

# Singular values below this fraction of σ₁ count as zero (rank and condition number).
RANK_TOL = 1e-12


def singular_values(J: np.ndarray) -> np.ndarray:
    """Singular values of J (m, n), descending, shape (min(m, n),)."""
    return np.linalg.svd(np.asarray(J, dtype=float), compute_uv=False)


def singular_value_product(J: np.ndarray) -> float:
    """∏_{i ≤ min(m,n)} σ_i = √det(JᵀJ) when m > n (method.md 2: the measure of a 5-DoF arm's 6-D task)."""
    return float(np.prod(singular_values(J)))


def yoshikawa(J: np.ndarray) -> float:
    """Yoshikawa manipulability w = √det(J Jᵀ) (paper eq 4, method.md 2), J shape (m, n).

    Computed as ∏σ_i, which equals √det(JJᵀ) for m ≤ n and is more accurate than the determinant.
    For m > n (a 5-joint arm with a 6-D task) JJᵀ is singular and w = 0 exactly; use
    ``singular_value_product`` for the ∏σ_i measure of such a chain.
    """
    J = np.asarray(J, dtype=float)
    if J.shape[0] > J.shape[1]:
        return 0.0
    return singular_value_product(J)


def inverse_condition_number(J: np.ndarray, require_full_rank: bool = False) -> float:
    """c = σ_k / σ₁ ∈ [0, 1] (method.md 2), 0 when σ₁ = 0; with ``require_full_rank``, 0 when rank < m."""
    J = np.asarray(J, dtype=float)
    s = singular_values(J)
    if s.size == 0 or s[0] <= 0.0:
        return 0.0
    if require_full_rank and (J.shape[0] > J.shape[1] or s[-1] <= RANK_TOL * s[0]):
        return 0.0
    return float(s[-1] / s[0])


@dataclass(frozen=True)
class Ellipsoid:
    """An ellipsoid in task space: ``axes`` (m,) semi-axis lengths, descending; ``directions`` (m, m),
    column i is the unit direction of ``axes[i]``. Force-ellipsoid axes are inf where σ_i = 0."""

    axes: np.ndarray
    directions: np.ndarray


def _eig_descending(J: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues λ (m,) of A = J Jᵀ, descending and clipped at 0, with eigenvectors (m, m) in columns."""
    J = np.asarray(J, dtype=float)
    lam, vec = np.linalg.eigh(J @ J.T)
    return np.clip(lam[::-1], 0.0, None), vec[:, ::-1]


def velocity_ellipsoid(J: np.ndarray) -> Ellipsoid:
    """Velocity ellipsoid {J q̇ : ‖q̇‖ ≤ 1}: semi-axes √λ_i along u_i (paper section 3, method.md 2)."""
    lam, vec = _eig_descending(J)
    return Ellipsoid(np.sqrt(lam), vec)


def force_ellipsoid(J: np.ndarray) -> Ellipsoid:
    """Force ellipsoid {F : ‖Jᵀ F‖ ≤ 1}: semi-axes 1/√λ_i along the same u_i (paper section 3).

    Kept in the velocity ellipsoid's order, so ``directions`` is shared and the axes ascend; an axis is inf
    where λ_i = 0 (the force ellipsoid is unbounded there; clip it for plotting).
    """
    lam, vec = _eig_descending(J)
    safe = np.where(lam > 0.0, lam, 1.0)
    return Ellipsoid(np.where(lam > 0.0, 1.0 / np.sqrt(safe), np.inf), vec)


def manipulability_gradient(J: np.ndarray, H: np.ndarray) -> np.ndarray:
    """Gradient of w = ∏σ_i over q, shape (n,) (method.md 8), from J (m, n) and its Hessian H (n, m, n).

    ∂w/∂q_k = Σ_i (∏_{j≠i} σ_j) u_iᵀ H_k v_i (``singular_value_gradient``): the log-derivative
    Σ_i u_iᵀH_k v_i/σ_i multiplied out so it stays finite at a singularity. Assumes simple singular values
    (generic configurations). For m > n this is the gradient of ``singular_value_product``; Yoshikawa's w is
    identically 0 there.
    """
    J, H = np.asarray(J, dtype=float), np.asarray(H, dtype=float)
    U, s, Vt = np.linalg.svd(J, full_matrices=False)
    others = np.array([np.prod(np.delete(s, i)) for i in range(s.size)])
    return singular_value_gradient(U, others, Vt, H, np.ones(J.shape[0]), np.ones(J.shape[1]), np.empty(H.shape[0]))


@njit(cache=True)
def singular_value_gradient(U: np.ndarray, df_ds: np.ndarray, Vt: np.ndarray, H: np.ndarray, row_scale: np.ndarray,
                            column_scale: np.ndarray, out: np.ndarray) -> np.ndarray:
    """∂f/∂q_k = Σ_i (∂f/∂σ_i) ∂σ_i/∂q_k (method.md 8) into out (n,), returned, for a function f of the singular
    values σ_i of J̃ = S J C, S = diag(row_scale) (r,) and C = diag(column_scale) (m,) constant:

        ∂σ_i/∂q_k = u_iᵀ S H_k C v_i   (simple σ_i),   so   ∂f/∂q_k = ⟨S K C, H_k⟩,  K = Σ_i (∂f/∂σ_i) u_i v_iᵀ

    from J̃'s thin SVD U (r, s), Vt (s, m), df_ds (s,) and the Hessian H (n, r, m) of J, H[k] = ∂J/∂q_k.
    df_ds = ∏_{j≠i}σ_j gives ∂w/∂q of w = ∏σ_i (``manipulability_gradient``), 1/σ_i gives ∂log w/∂q = ⟨J̃⁺ᵀ, H̃_k⟩
    (``ManipulabilityTask``). Compiled (numba); ``.py_func`` is the same code in Python."""
    K = np.empty((U.shape[0], Vt.shape[1]))
    for r in range(U.shape[0]):
        for j in range(Vt.shape[1]):
            x = 0.0
            for i in range(df_ds.shape[0]):
                x += U[r, i] * df_ds[i] * Vt[i, j]
            K[r, j] = x * row_scale[r] * column_scale[j]
    for k in range(H.shape[0]):
        x = 0.0
        for r in range(U.shape[0]):
            for j in range(Vt.shape[1]):
                x += K[r, j] * H[k, r, j]
        out[k] = x
    return out
