"""The kinematic Hessian of one hand's LWA Jacobian, specialised for the tasks' tick budget (method.md 8).

Same closed form as ``wbc.analysis.hessian.kinematic_hessian`` (the reference the tests compare with), but
with the masks precomputed and all cross products done as one skew-matrix product, about 10× faster; and
split into differentiation variables (``path``: every joint that moves the frame, ordered along it) and
Jacobian columns (``chain`` ⊆ path), since an upstream joint outside the chain still moves the chain's columns.
"""

from __future__ import annotations

import numpy as np

# _SKEW maps ω (3,) to the flattened [ω]× (9,): [ω]×[i, j] = −ε_ijl ω_l
_SKEW = np.zeros((3, 9))
for _i, _j, _l, _sign in ((0, 1, 2, -1), (0, 2, 1, 1), (1, 0, 2, 1), (1, 2, 0, -1), (2, 0, 1, -1), (2, 1, 0, 1)):
    _SKEW[_l, 3 * _i + _j] = _sign


class ChainHessian:
    """H[k] = ∂J_chain/∂q_path[k], shape (p, rows, m), from the frame's LWA Jacobian over ``path`` (6, p).

    ``path`` (p,) and ``chain`` (m,) are ascending velocity indices and ``chain`` ⊆ ``path``; the joints of
    ``path`` must form one serial chain to the frame (true for a hand's base + hip + arm).
    """

    def __init__(self, path: np.ndarray, chain: np.ndarray, angular: bool = True) -> None:
        self.sub = np.searchsorted(path, chain)
        self._all = self.sub.size == path.size
        k = np.arange(path.size)[:, None, None]
        i = np.arange(path.size)[None, None, :]
        self._at_or_before = k <= i  # (p, 1, p): k ≼ i
        self._before = (k < i).astype(float)  # k ≺ i
        self.angular = angular

    def __call__(self, J_path: np.ndarray) -> np.ndarray:
        p = J_path.shape[1]
        a, w = J_path[:3], J_path[3:]
        skew = (w.T @ _SKEW).reshape(3 * p, 3)  # rows (k, r): [ω_k]×
        w_x_a = (skew @ a).reshape(p, 3, p)  # [k, :, i] = ω_k × a_i; its (i, :, k) transpose is ω_i × a_k
        H = np.where(self._at_or_before, w_x_a, w_x_a.transpose(2, 1, 0))
        if self.angular:
            H = np.concatenate((H, (skew @ w).reshape(p, 3, p) * self._before), axis=1)
        return H if self._all else H[:, :, self.sub]
