"""The constraint interface: one class per constraint, returning bounds, rows or a metric on Δq.

The QP variable is the joint displacement Δq (nv,) over one control period ``dt`` (s). A constraint may
contribute any of:
- ``compute_bounds``: simple bounds lb ≤ Δq ≤ ub (nv,), passed to the solver as box constraints (they halve
  daqp's time compared with rows, pitfalls.md); -inf/inf where unbounded;
- ``compute_qp_inequalities``: rows G Δq ≤ h, G (m, nv), h (m,);
- ``compute_qp_equalities``: rows A Δq = b, A (p, nv), b (p,);
- ``compute_metric``: per-joint weights w (nv,) ≥ 1 of the regulariser ‖Δq‖²_W (the weighted least-norm
  metric of method.md 3 and 5: motion toward a limit or an obstacle costs more before any bound binds);
- ``compute_qp_objective``: a cost term (``wbc.tasks.task.Objective``) for recovering from a limit already
  crossed: a demand to move that must never make the hard set infeasible, so it is a cost, not a row.
Each returns None when it has nothing to add this tick. The arrays returned may be the constraint's own
buffers, rewritten by its next call (the QP copies them when it assembles).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wbc.robot import RobotModel
from wbc.tasks.task import Objective


@dataclass
class Bounds:
    """lb ≤ Δq ≤ ub, both (nv,).

    ``priority``: boxes are intersected in ascending priority; a box disjoint from the intersection so far
    is replaced by its nearest point in it, so lower priorities win and the box is never empty (a start
    outside the position limits recovers at the velocity limit). ``relaxable``: dropped by the controller's
    fallback solve when the full QP is infeasible (the acceleration box: Ruckig still limits acceleration).
    """

    lower: np.ndarray
    upper: np.ndarray
    priority: int = 0
    relaxable: bool = False


@dataclass
class Rows:
    """Linear rows M Δq (≤ or =) v, with M (m, nv) and v (m,); ``labels`` (m,) name each row for diagnostics."""

    matrix: np.ndarray
    vector: np.ndarray
    labels: tuple[str, ...] = ()


class Constraint:
    """Base class of every constraint; every hook is optional, so override only the ones needed."""

    def __init__(self, name: str | None = None) -> None:
        self.name = name or type(self).__name__

    def compute_bounds(self, robot: RobotModel, dt: float) -> Bounds | None:
        return None

    def compute_qp_inequalities(self, robot: RobotModel, dt: float) -> Rows | None:
        return None

    def compute_qp_equalities(self, robot: RobotModel, dt: float) -> Rows | None:
        return None

    def compute_metric(self, robot: RobotModel, dt: float) -> np.ndarray | None:
        return None

    def compute_qp_objective(self, robot: RobotModel, dt: float) -> Objective | None:
        return None

    def observe(self, step: np.ndarray) -> None:
        """Called after every tick with the displacement actually commanded, command velocity × dt (nv,)."""

    def reset(self) -> None:
        """Forget the history kept by ``observe`` (a new run)."""
