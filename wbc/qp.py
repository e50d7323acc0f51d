"""The differential-IK QP: its assembly from tasks and constraints, the solve and its checks (method.md 3, 10).

Variable Δq (nv,), the joint displacement over one period dt (s). The problem is

    min ½ Δqᵀ (Σ_tasks H_t + ε·W) Δq + (Σ_tasks c_t)ᵀ Δq
    s.t. lb ≤ Δq ≤ ub,   G Δq ≤ h,   A Δq = b,

where ε‖Δq‖²_W is the weighted least-norm regulariser of method.md 3 (P eq 9), W = diag(∏ metrics of the
constraints: Chan–Dubey joint-limit weights times obstacle weights, method.md 3 and 5), capped so H stays
well conditioned. Bounds are the solver's simple bounds, never rows (pitfalls.md: half of daqp's time).

The solver (``wbc.solvers``: daqp, OSQP or ProxQP) sees the assembled data; the box is the constraints' boxes
merged by priority (``wbc.bounds``).
A failed OSQP or ProxQP solve is retried with daqp on the same data (``QP.solve``): measured on the fuzz
tool's episodes, OSQP ran into its time limit on ~20 % of solves and ProxQP called ~9 % of feasible problems
infeasible (its padded rows; ~3 % even when the preconditioner is updated), which alone would make the
controller relax and brake where the problem has a solution.
Every solution is checked: the box is enforced exactly by clipping and any row violated by more than
``tolerance`` (1e-6) makes the solve a failure, so a hard constraint is never broken by more than that.

Bounded and validated: non-finite data (H, c, rows, bounds) fails the solve before any solver sees it (ProxQP
iterated for minutes on inf data and reported a NaN target as solved, pitfalls.md); every solver runs under
an iteration cap and OSQP under a time limit (``wbc.solvers``), so a solve ends within milliseconds.

What gives way (``build``'s ``relax``): tasks are costs, so they give way first, always. No inequality row asks
more than the merged box can deliver along it: h is floored at min over the box of G Δq (a damper row cannot
demand a deceleration the acceleration box does not have; the command's stop check holds the distance, see
``wbc.controller``). If the rows still conflict with the boxes, 'acceleration' drops the relaxable boxes,
then 'hold' also lets every row and the position box accept Δq = 0 (no approach, no recovery step), which
is always feasible. Rows are never soft: obstacle, self-collision and wheel rows hold in every level.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from wbc.bounds import merge_bounds
from wbc.constraints.constraint import Bounds, Constraint, Rows
from wbc.errors import ConfigError
from wbc.robot import RobotModel
from wbc.solvers import INF, TIME_LIMIT, Solver, make_solver
from wbc.tasks.task import Objective, Task

RELAX_LEVELS = ("acceleration", "hold")  # ``QP.build``'s fallbacks, in the order the controller tries them
# A floored row keeps this much room (units of Δq) beyond the box's vertex: a feasible set of zero width is exact
# for daqp but read as infeasible by the iterative solvers (ProxQP, measured: 1448 of 9254 solves in fuzz episodes).
FLOOR_ROOM = 1e-7
# Outside 'hold', a row is floored FLOOR_SHARE of its range over the box (Σ_j |G_ij|(ub_j − lb_j), over the
# bounded joints) above the box's hardest vertex: a row floored at the vertex itself leaves one point of the box,
# which no second braking row can share, so two pairs braking at once (a hand above the table while its forearm
# nears the torso) made the QP infeasible. With 10 % of room the relaxed ticks of the fuzz tool's seeds 300-339
# fell from 1.15 % to 0.05 %; the stop distance is held on the command either way (the stop check).
FLOOR_SHARE = 0.1
# ±INF as 0-d arrays: a ufunc converts a Python float operand on every call (~0.2 us at this size)
_INF, _NEG_INF = np.array(INF), np.array(-INF)


@dataclass
class QPResult:
    """Outcome of one solve: ``x`` (nv,) (zeros when not ``ok``), solver ``status`` text, largest
    constraint ``violation`` of the returned x (bounds and rows), ``solve_time`` in seconds."""

    x: np.ndarray
    ok: bool
    status: str
    violation: float
    solve_time: float


def _diagonal_view(H: np.ndarray) -> np.ndarray:
    """A writable view of the diagonal of the C-contiguous square H (``np.diagonal`` is read-only)."""
    return H.reshape(-1)[:: H.shape[0] + 1]


@functools.cache
def _hooks(cls: type) -> tuple[bool, bool, bool, bool, bool]:
    """Which of compute_metric, compute_bounds, compute_qp_inequalities, compute_qp_equalities and
    compute_qp_objective the constraint class overrides: the base class's return None, so the others are
    never called."""
    return tuple(getattr(cls, name) is not getattr(Constraint, name) for name in
                 ("compute_metric", "compute_bounds", "compute_qp_inequalities", "compute_qp_equalities",
                  "compute_qp_objective"))


class QP:
    """Builds the differential-IK QP from tasks and constraints and solves it (module docstring).

    Args:
        nv: number of variables. solver: one of ``SOLVERS``.
        regularization: ε of ε‖Δq‖²_W (cost per rad² of step); keeps H positive definite.
        metric_cap: upper cap of each W entry, so a joint at its limit cannot make H ill-conditioned.
        tolerance: largest accepted violation of a row by the returned solution (units of Δq).
        time_limit: the longest an OSQP solve may run, s (``TIME_LIMIT``); an expired solve fails.
        gain_cap: the largest effective task gain (fraction of a task's error closed per tick); a task with a
            higher ``gain`` has the gain part of its linear term scaled down to it (not its feed-forward),
            unless the task sets ``rate_limited`` False (see ``ControllerConfig.max_task_rate``). None: no cap.
    """

    def __init__(self, nv: int, solver: str = "daqp", regularization: float = 1e-3, metric_cap: float = 1e4,
                 tolerance: float = 1e-6, gain_cap: float | None = None, time_limit: float = TIME_LIMIT) -> None:
        if not (np.isfinite(regularization) and regularization > 0):
            raise ConfigError(f"regularization = {regularization!r}: expected a positive number")
        if not (np.isfinite(metric_cap) and metric_cap >= 1):
            raise ConfigError(f"metric_cap = {metric_cap!r}: expected a number >= 1")
        self.nv = nv
        self.solver = solver
        if not (np.isfinite(time_limit) and time_limit > 0):
            raise ConfigError(f"time_limit = {time_limit!r}: expected a positive duration in seconds")
        self._backend = make_solver(solver, nv, time_limit)
        self._exact = None if solver == "daqp" else make_solver("daqp", nv)  # ``solve``'s fallback
        self.fallbacks = 0
        self.regularization, self.metric_cap, self.tolerance = regularization, metric_cap, tolerance
        if gain_cap is not None and not (np.isfinite(gain_cap) and 0 < gain_cap):
            raise ConfigError(f"gain_cap = {gain_cap!r}: expected a positive number or None")
        self.gain_cap = gain_cap
        self.H = np.zeros((nv, nv))
        self.c = np.zeros(nv)
        self.metric = np.ones(nv)
        self._unit_metric = True  # metric holds ones: an unweighted build need not refill it
        self.lb, self.ub = np.full(nv, -np.inf), np.full(nv, np.inf)
        self.m_in = self.m_eq = 0
        self._allocate_rows(16)
        self._ub_solver.fill(INF)
        self._lb_solver.fill(-INF)
        self.floored = 0  # rows of the last build whose bound was raised to what the box can deliver
        self._ineq: list[Rows] = []
        self._H_diag = _diagonal_view(self.H)
        self._scratch = np.empty(nv)
        self._ones = np.ones(nv)
        self._rows, self._residual = np.empty((0, nv)), np.empty(0)  # the stacked least-squares terms
        self._m_rows = -1  # the row count of the views ``_A``, ``_At``, ``_r`` of them

    # ε and the metric cap, kept as 0-d arrays too for build's ufuncs
    @property
    def regularization(self) -> float:
        return float(self._regularization)

    @regularization.setter
    def regularization(self, value: float) -> None:
        self._regularization = np.array(float(value))

    @property
    def metric_cap(self) -> float:
        return float(self._metric_cap)

    @metric_cap.setter
    def metric_cap(self, value: float) -> None:
        self._metric_cap = np.array(float(value))

    def _allocate_rows(self, rows: int) -> None:
        """Room for ``rows`` constraint rows, zeroed: C and the stacked bound vectors of the backends, [ub; u]
        and [lb; l] (``Solver``), whose views are the solver box (``_ub_solver``, ``_lb_solver``) and the rows'
        bounds (``_up``, ``_lo``), so both are written where the solver reads them."""
        nv = self.nv
        self._C, self._bu, self._bl = np.zeros((rows, nv)), np.zeros(nv + rows), np.zeros(nv + rows)
        self._ub_solver, self._lb_solver = self._bu[:nv], self._bl[:nv]
        self._up, self._lo = self._bu[nv:], self._bl[nv:]
        self._lo_unbounded = 0  # lo[:_lo_unbounded] = -INF: the rows' lower bounds that need no rewrite
        self._set_row_count(self.m_in, self.m_eq)

    def _set_row_count(self, m_in: int, m_eq: int) -> None:
        """The row counts of the last build and the views the solves read (each slice costs a NumPy call,
        so they are made only when a count changes)."""
        m, k = m_in + m_eq, self.nv + m_in + m_eq
        self.m_in, self.m_eq = m_in, m_eq
        self._C_m, self._bu_k, self._bl_k, self._up_m = self._C[:m], self._bu[:k], self._bl[:k], self._up[:m]
        # the rows' excess over their bounds at a solution, then the equalities' excess negated (``_row_violation``)
        self._excess = np.empty(m + m_eq)
        self._excess_m = self._excess[:m]
        self._excess_eq, self._excess_eq_neg = self._excess[m_in:m], self._excess[m:]

    def _grow_rows(self, rows: int) -> None:
        """Room for at least ``rows`` stacked least-squares rows, keeping those already written."""
        rows = max(rows, 2 * len(self._residual), 16)
        A, r = np.empty((rows, self.nv)), np.empty(rows)
        A[: len(self._residual)] = self._rows
        r[: len(self._residual)] = self._residual
        self._rows, self._residual, self._m_rows = A, r, -1

    # Views of the stacked rows [G; A] of the last build.
    @property
    def G(self) -> np.ndarray:
        return self._C[: self.m_in]

    @property
    def h(self) -> np.ndarray:
        return self._up[: self.m_in]

    @property
    def A(self) -> np.ndarray:
        return self._C[self.m_in: self.m_in + self.m_eq]

    @property
    def b(self) -> np.ndarray:
        return self._up[self.m_in: self.m_in + self.m_eq]

    @property
    def labels(self) -> tuple[str, ...]:
        """Labels of the inequality rows of the last build (``Rows.labels``, or 'row<i>')."""
        out: list[str] = []
        k = 0
        for r in self._ineq:
            n = r.vector.size
            out += r.labels if len(r.labels) == n else [f"{k + i}" for i in range(n)]
            k += n
        return tuple(out)

    def build(self, robot: RobotModel, tasks: Sequence[Task], constraints: Sequence[Constraint], dt: float,
              relax: str | None = None) -> None:
        """Assemble H, c, W, bounds and rows at the robot's current configuration (after ``robot.update``).

        The tasks' least-squares terms (``Objective.least_squares``) are stacked into rows A (m, nv) and a
        residual r − dt·rate (m,), so H = AᵀA + Σ other terms' H + diag(ε·W + Σμ) and c = Aᵀ(r − dt·rate) +
        Σ other terms' (c − dt·rate). The gain cap scales a capped task's r (or c) only, never its feed-forward
        rate (method.md 10).
        Each inequality bound is floored at what the merged box can deliver along its row (``_floor_rows``).

        ``relax`` (``RELAX_LEVELS``, the fallbacks when the full problem is infeasible): 'acceleration' drops
        the relaxable bounds (the acceleration box); 'hold' drops them too and lets every inequality row and
        the box accept Δq = 0 (h ≥ 0, lb ≤ 0 ≤ ub), which makes the problem feasible whatever the state.
        """
        if relax is not None and relax not in RELAX_LEVELS:
            raise ConfigError(f"relax = {relax!r}: expected None or one of {list(RELAX_LEVELS)}")
        H, c, diag = self.H, self.c, self._H_diag
        cap = self.gain_cap
        rows, residual = self._rows, self._residual
        m = 0  # rows stacked from the least-squares terms
        mu = 0.0  # the terms' LM damping, added to the diagonal with the regulariser
        others: list[tuple[Objective, float | None]] = []  # the other terms, added after the product
        # (term, scale of its linear part): the tasks' terms, then the constraints' recovery terms
        terms = [(task.compute_qp_objective(robot),
                  cap / task.gain if cap is not None and task.gain > cap and task.rate_limited else None)
                 for task in tasks]
        for con in constraints:
            if _hooks(type(con))[4]:
                recovery = con.compute_qp_objective(robot, dt)
                if recovery is not None:
                    terms.append((recovery, None))
        for term, scale in terms:
            mu += term.mu
            if term.A is None:
                others.append((term, scale))
                continue
            end = m + len(term.r)
            if end > len(residual):
                self._grow_rows(end)
                rows, residual = self._rows, self._residual
            rows[m:end] = term.A
            if scale is None:
                residual[m:end] = term.r
            else:  # c = Aᵀr is linear in the gain: the term of gain = cap
                np.multiply(term.r, scale, out=residual[m:end])
            if term.rate is not None:  # the feed-forward, never scaled by the cap: r − dt·rate
                residual[m:end] -= dt * term.rate
            m = end
        if m:  # H = ΣAᵀA and c = ΣAᵀr of the least-squares terms, one product each
            if m != self._m_rows:  # views made once: each slice costs a NumPy call per tick
                A = self._rows[:m]
                self._A, self._At, self._r, self._m_rows = A, A.T, self._residual[:m], m
            np.dot(self._At, self._A, out=H)  # A.T of A itself: numpy's syrk, so H is exactly symmetric
            np.dot(self._r, self._A, out=c)
        else:
            H.fill(0.0)
            c.fill(0.0)
        for term, scale in others:
            if term.d is not None:
                np.add(diag, term.d, out=diag)
            else:
                np.add(H, term.H, out=H)
            if term.has_c:
                if scale is None:
                    np.add(c, term.c, out=c)
                else:
                    c += scale * term.c
            if term.rate is not None:  # c − dt·rate, as the least-squares residual
                c -= dt * term.rate
        weights: list[np.ndarray] = []  # the constraints' metrics, W their product
        bounds: list[Bounds] = []
        ineq: list[Rows] = []
        eq: list[Rows] = []
        for con in constraints:
            metric_hook, bounds_hook, ineq_hook, eq_hook, _ = _hooks(type(con))
            if metric_hook:
                w = con.compute_metric(robot, dt)
                if w is not None:
                    weights.append(w)
            if bounds_hook:
                b = con.compute_bounds(robot, dt)
                if b is not None and not (relax is not None and b.relaxable):
                    bounds.append(b)
            if ineq_hook:
                rows = con.compute_qp_inequalities(robot, dt)
                if rows is not None and rows.vector.size:
                    ineq.append(rows)
            if eq_hook:
                rows = con.compute_qp_equalities(robot, dt)
                if rows is not None and rows.vector.size:
                    eq.append(rows)
        metric = self.metric
        if weights:  # the first product (or the cap of a single metric) writes the metric: no copy
            self._unit_metric = False
            if len(weights) == 1:
                np.minimum(weights[0], self._metric_cap, out=metric)
            else:
                np.multiply(weights[0], weights[1], out=metric)
                for w in weights[2:]:
                    np.multiply(metric, w, out=metric)
                np.minimum(metric, self._metric_cap, out=metric)
            np.multiply(metric, self._regularization, out=self._scratch)
            if mu:
                np.add(self._scratch, mu, out=self._scratch)
            np.add(diag, self._scratch, out=diag)
        else:  # all ones: the regulariser is ε on the diagonal
            if not self._unit_metric:
                metric.fill(1.0)
                self._unit_metric = True
            np.add(diag, self._regularization if not mu else self.regularization + mu, out=diag)
        self._stack(ineq, eq)  # first: it may reallocate the bound vectors
        lb, ub = merge_bounds(bounds, self.nv, out=(self.lb, self.ub))
        if relax == "hold":
            np.minimum(lb, 0.0, out=lb)
            np.maximum(ub, 0.0, out=ub)
        np.maximum(lb, _NEG_INF, out=self._lb_solver)  # what the solvers read as unbounded
        np.minimum(ub, _INF, out=self._ub_solver)
        self._floor_rows(hold=relax == "hold")

    def _floor_rows(self, hold: bool) -> None:
        """Raise each inequality bound h_i to min of G_i Δq over the box and each equality row, the most the
        box can do along the row (a row asking more is infeasible alone; the hardest braking the box allows is
        the best step there), plus ``FLOOR_SHARE`` of the row's range over the box; with ``hold`` to at least 0
        instead; plus ``FLOOR_ROOM``. Counts the raised rows in ``floored``.

        Over the box alone the minimum is Σ_j min(G_ij lb_j, G_ij ub_j). With an equality a·Δq = β it is the
        LP dual max over λ of Σ_j min((G_ij + λa_j) lb_j, (G_ij + λa_j) ub_j) − λβ, a concave piecewise-linear
        function whose maximum lies at a breakpoint λ = −G_ij/a_j (or λ = 0, the box alone): the base's lateral
        row confines its x and y to the heading, which the box alone does not see (measured: ~40 % of the
        infeasible QPs left, an approach row of the base column floored at a sideways step)."""
        m_in = self.m_in
        if not m_in:
            self.floored = 0
            return
        G, h = self._C[:m_in], self._up[:m_in]
        lb, ub = self._lb_solver, self._ub_solver
        reach = np.minimum(G * lb, G * ub).sum(axis=1)
        for a, beta in zip(self.A, self.b, strict=True):  # each equality alone: a bound the joint LP meets
            moves = a != 0.0
            lowest, highest = np.minimum(a * lb, a * ub).sum(), np.maximum(a * lb, a * ub).sum()
            if not moves.any() or not lowest <= beta <= highest:  # unmet by the box: the dual is unbounded
                continue
            lam = -G[:, moves] / a[moves]  # (m_in, k) breakpoints
            coef = G[:, None, :] + lam[:, :, None] * a  # (m_in, k, nv)
            dual = np.minimum(coef * lb, coef * ub).sum(axis=2) - lam * beta
            np.maximum(reach, dual.max(axis=1), out=reach)
        if hold:
            np.maximum(reach, 0.0, out=reach)
        else:  # room for the other rows: a row never asks more than (1 − FLOOR_SHARE) of the box's reach
            width = np.where((lb > -INF) & (ub < INF), ub - lb, 0.0)  # an unbounded side has no finite range
            reach += FLOOR_SHARE * np.abs(G).dot(width)
        reach += FLOOR_ROOM
        raised = reach > h
        self.floored = int(np.count_nonzero(raised))
        if self.floored:
            np.maximum(h, reach, out=h)

    def _stack(self, ineq: list[Rows], eq: list[Rows]) -> None:
        m_in = 0
        for r in ineq:
            m_in += r.vector.size
        m = m_in
        for r in eq:
            m += r.vector.size
        if m > self._up.size:
            self._allocate_rows(max(m, 2 * self._up.size))
        C, lo, up = self._C, self._lo, self._up
        k = 0
        for r in ineq:
            n = r.vector.size
            C[k:k + n] = r.matrix
            up[k:k + n] = r.vector
            k += n
        self._ineq = ineq  # their labels are only read by diagnostics (``labels``)
        if m_in > self._lo_unbounded:  # else lo[:m_in] is -INF from a past build
            lo[:m_in] = -INF
        for r in eq:
            n = r.vector.size
            C[k:k + n] = r.matrix
            up[k:k + n] = r.vector
            lo[k:k + n] = r.vector
            k += n
        self._lo_unbounded = m_in if eq else max(m_in, self._lo_unbounded)
        if m_in != self.m_in or m - m_in != self.m_eq:
            self._set_row_count(m_in, m - m_in)

    def solve(self, exact: bool = False) -> QPResult:
        """Solve the last ``build``; never raises for a numerical failure (``ok`` False instead). When an
        iterative solver (OSQP, ProxQP) fails, daqp solves the same data before the failure is reported: their
        failures are mostly not the problem's (module docstring), and only a problem with no solution may make
        the controller relax. ``fallbacks`` counts those solves. ``exact``: daqp at once (the controller's
        fallback levels, after a failure that daqp confirmed: an iterative solver would spend its whole cap)."""
        start = time.perf_counter()
        if not self._finite_data():
            return QPResult(np.zeros(self.nv), False, "non-finite QP data", float("inf"), time.perf_counter() - start)
        if exact and self._exact is not None:
            return self._solve_with(self._exact, "daqp", start)
        result = self._solve_with(self._backend, self.solver, start)
        if result.ok or self._exact is None:
            return result
        self.fallbacks += 1
        exact = self._solve_with(self._exact, "daqp", start)
        exact.status = f"{result.status}; daqp fallback: {exact.status}"
        return exact

    def _solve_with(self, backend: Solver, name: str, start: float) -> QPResult:
        try:
            x, status = backend.solve(self.H, self.c, self._C_m, self._bu_k, self._bl_k, self.m_eq)
        except (ValueError, RuntimeError, ArithmeticError) as exc:
            x, status = None, f"{name} raised {type(exc).__name__}: {exc}"
        elapsed = time.perf_counter() - start
        # a sum is finite iff every entry is (x is a step, far from overflowing): one dot product, no mask
        if x is None or x.shape != self._ones.shape or not math.isfinite(np.dot(self._ones, x)):
            return QPResult(np.zeros(self.nv), False, status, float("inf"), elapsed)
        # exact on the box (merge_bounds never leaves lb > ub); iterative solvers may sit 1e-9 outside
        np.minimum(np.maximum(x, self.lb, out=x), self.ub, out=x)
        violation = self._row_violation(x)  # the box holds exactly now: only the rows can be violated
        if violation > self.tolerance:
            return QPResult(np.zeros(self.nv), False, f"{status}; violation {violation:.2e}", violation, elapsed)
        return QPResult(x, True, status, violation, elapsed)

    def _finite_data(self) -> bool:
        """Whether H, c, the rows and their bounds are all finite (a sum is finite iff every entry is, barring
        overflow, which is as unusable): a solver must never see inf or NaN."""
        total = self.H.sum() + self.c.sum() + self._C_m.sum() + self._bu_k.sum() + self._bl_k.sum()
        return math.isfinite(total)

    def violation(self, x: np.ndarray) -> float:
        """Largest violation of the bounds and rows by x (nv,), in units of Δq."""
        return max(float((self.lb - x).max()), float((x - self.ub).max()), self._row_violation(x))

    def _row_violation(self, x: np.ndarray) -> float:
        """Largest violation (≥ 0) of the rows alone by x (nv,)."""
        excess = self._excess
        if not excess.size:
            return 0.0
        np.dot(self._C_m, x, out=self._excess_m)
        np.subtract(self._excess_m, self._up_m, out=self._excess_m)  # r − h; r − b for the equalities
        if self.m_eq:  # b − r after r − b: both signs of an equality's error in the one reduction below (exact,
            # and an in-place np.absolute on a one-row view costs twice this)
            np.negative(self._excess_eq, out=self._excess_eq_neg)
        return max(0.0, float(np.maximum.reduce(excess)))  # ndarray.max costs a Python-level wrapper more

    def active(self, x: np.ndarray, joint_names: Sequence[str], tol: float = 1e-9) -> list[str]:
        """Names of the bounds and inequality rows that bind at x: 'joint:lower', 'joint:upper', row labels."""
        out = [f"{joint_names[i]}:lower" for i in np.flatnonzero(x - self.lb <= tol)]
        out += [f"{joint_names[i]}:upper" for i in np.flatnonzero(self.ub - x <= tol)]
        if self.m_in:
            labels = self.labels
            out += [labels[i] for i in np.flatnonzero(self.G @ x - self.h >= -tol)]
        return out
