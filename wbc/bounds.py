"""Merging the constraints' boxes on Δq into one, by priority (method.md 3, 10).

Each constraint may bound Δq (nv,) with a box (``wbc.constraints.constraint.Bounds``). The QP's box is their
intersection; where boxes are disjoint (a start outside a limit), the lower priority number wins.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numba import njit

from wbc.constraints.constraint import Bounds


@njit(cache=True)
def intersect_box(lb: np.ndarray, ub: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> bool:
    """Intersect the box [lb, ub] (nv,) in place with [lower, upper] (nv,): lb = max(lb, lower), ub = min(ub,
    upper), NaN-propagating as ``np.maximum``/``np.minimum``. Returns whether the result is empty along any axis
    (some lb > ub)."""
    if lower.shape != lb.shape or upper.shape != ub.shape:
        raise ValueError("a box's lower and upper must have the merged box's shape (nv,)")
    empty = False
    for i in range(lb.size):
        lb[i] = np.maximum(lb[i], lower[i])
        ub[i] = np.minimum(ub[i], upper[i])
        if lb[i] > ub[i]:
            empty = True
    return empty


def merge_bounds(bounds: Sequence[Bounds], nv: int, out: tuple[np.ndarray, np.ndarray] | None = None
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Intersect boxes in ascending ``priority``; a disjoint box collapses to the nearest point of the
    intersection so far (lower priority numbers win), so the result (lb, ub), each (nv,), is never empty.
    ``out``: arrays (lb, ub) to write the result into (returned), else new ones."""
    lb, ub = out if out is not None else (np.empty(nv), np.empty(nv))
    lb.fill(-np.inf)
    ub.fill(np.inf)
    # Intersected in the given order: max and min are exact, so the order of boxes that all intersect is
    # immaterial. lb only rises and ub only falls, so a box disjoint from the intersection before it (rare: a
    # start outside the limits) leaves the last intersection empty, whatever the order; then the general path
    # redoes the merge by priority.
    empty = False
    for b in bounds:
        empty = intersect_box(lb, ub, b.lower, b.upper)
    if empty:
        return _merge_disjoint(sorted(bounds, key=_priority), lb, ub)
    return lb, ub


def _merge_disjoint(ordered: Sequence[Bounds], lb: np.ndarray, ub: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``merge_bounds`` of boxes sorted by priority, any of them disjoint, into (lb, ub)."""
    lo, hi = ordered[0].lower, ordered[0].upper
    for b in ordered[1:]:
        new_lo, new_hi = np.maximum(lo, b.lower), np.minimum(hi, b.upper)
        empty = new_lo > new_hi
        if empty.any():
            nearest = np.where(b.lower > hi, hi, lo)
            new_lo[empty] = nearest[empty]
            new_hi[empty] = nearest[empty]
        lo, hi = new_lo, new_hi
    lb[:], ub[:] = lo, hi
    return lb, ub


def _priority(b: Bounds) -> int:
    return b.priority
