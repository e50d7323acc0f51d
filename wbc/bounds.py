"""Merging the constraints' boxes on Δq into one, by priority (method.md 3, 10).

Each constraint may bound Δq (nv,) with a box (``wbc.constraints.constraint.Bounds``). The QP's box is their
intersection; where boxes are disjoint (a start outside a limit), the lower priority number wins.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from wbc.constraints.constraint import Bounds


def merge_bounds(bounds: Sequence[Bounds], nv: int, out: tuple[np.ndarray, np.ndarray] | None = None
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Intersect boxes in ascending ``priority``; a disjoint box collapses to the nearest point of the
    intersection so far (lower priority numbers win), so the result (lb, ub), each (nv,), is never empty.
    ``out``: arrays (lb, ub) to write the result into (returned), else new ones."""
    lb, ub = out if out is not None else (np.empty(nv), np.empty(nv))
    if not bounds:
        lb.fill(-np.inf)
        ub.fill(np.inf)
        return lb, ub
    if len(bounds) == 1:
        lb[:], ub[:] = bounds[0].lower, bounds[0].upper
        return lb, ub
    # Intersected in place, the first two boxes straight into (lb, ub), in the given order: max and min are
    # exact, so the order of boxes that all intersect is immaterial. lb only rises and ub only falls, so a box
    # disjoint from the intersection before it (rare: a start outside the limits) leaves lb > ub at the end,
    # whatever the order: one check for all boxes, then the general path redoes the merge by priority.
    first, second = bounds[0], bounds[1]
    np.maximum(first.lower, second.lower, out=lb)
    np.minimum(first.upper, second.upper, out=ub)
    for b in bounds[2:]:
        np.maximum(lb, b.lower, out=lb)
        np.minimum(ub, b.upper, out=ub)
    if np.count_nonzero(np.greater(lb, ub)):  # ndarray.any costs 3x more on (nv,) arrays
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
