"""The differential-IK QP: its assembly from tasks and constraints, the solve and its checks (method.md 3, 10).

Variable Δq (nv,), the joint displacement over one period dt (s). The problem is

    min ½ Δqᵀ (Σ_tasks H_t + ε·W) Δq + (Σ_tasks c_t)ᵀ Δq
    s.t. lb ≤ Δq ≤ ub,   G Δq ≤ h,   A Δq = b,

where ε‖Δq‖²_W is the weighted least-norm regulariser of method.md 3 (P eq 9), W = diag(∏ metrics of the
constraints: Chan–Dubey joint-limit weights times obstacle weights, method.md 3 and 5), capped so H stays
well conditioned. Bounds are the solver's simple bounds, never rows (pitfalls.md: half of daqp's time).

The solver (``wbc.solvers``: daqp, OSQP or ProxQP) sees the assembled data; the box is the constraints' boxes
merged by priority (``wbc.bounds``). The assembly and the checks are a few compiled kernels (numba) around the
solver call: each task's term is added into H and c by its form (``add_least_squares``, ``add_diagonal``), the
regulariser by ``add_regulariser``; the rows are copied into the solver's stacked arrays (``stack_rows``), where
``solver_box_and_floors`` writes the merged box and floors the rows' bounds; ``solve`` checks the data
(``finite_data``) before the solver and the solution (``clip_to_box``, ``row_violation``) after it.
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
from numba import njit

from wbc.bounds import merge_bounds
from wbc.constraints.constraint import Bounds, Constraint, Rows
from wbc.errors import ConfigError
from wbc.robot import RobotModel
from wbc.solvers import INF, TIME_LIMIT, Solver, make_solver
from wbc.tasks.task import Task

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


# -- the compiled kernels of the assembly and the checks (each also runs as plain Python: ``kernel.py_func``) --


@njit(cache=True)
def add_least_squares(H: np.ndarray, c: np.ndarray, A: np.ndarray, r: np.ndarray, rate: np.ndarray | None,
                      scale: float, dt: float) -> None:
    """Add a least-squares term (``Objective.least_squares``) to H (nv, nv) and c (nv,) in place: H += AᵀA and
    c += Aᵀ(scale·r − dt·rate), with rows A (k, nv), residual r (k,), feed-forward rate (k,) or None. ``scale``
    is the gain cap's factor of the gain part (1 when uncapped), never of the feed-forward. Each entry of AᵀA
    goes to both triangles of H, so a symmetric H stays exactly symmetric."""
    k, nv = A.shape
    if H.shape != (nv, nv) or c.size != nv or r.size != k or (rate is not None and rate.size != k):
        raise ValueError("least-squares term: expected rows A (k, nv), residual r (k,) and rate (k,)")
    for i in range(k):
        residual = scale * r[i]
        if rate is not None:
            residual -= dt * rate[i]
        for j in range(nv):
            c[j] += residual * A[i, j]
    for p in range(nv):
        for q in range(p, nv):
            product = 0.0
            for i in range(k):
                product += A[i, p] * A[i, q]
            H[p, q] += product
            if q != p:
                H[q, p] += product


@njit(cache=True)
def add_diagonal(H: np.ndarray, c: np.ndarray, d: np.ndarray, linear: np.ndarray | None,
                 rate: np.ndarray | None, scale: float, dt: float) -> None:
    """Add a diagonal term (``Objective.diagonal``) to H (nv, nv) and c (nv,) in place: H += diag(d) and
    c += scale·linear − dt·rate, with d (nv,), linear (nv,) or None (c = 0), rate (nv,) or None."""
    nv = d.size
    if H.shape != (nv, nv) or c.size != nv or (linear is not None and linear.size != nv) or (
            rate is not None and rate.size != nv):
        raise ValueError("diagonal term: expected d, c and rate of shape (nv,)")
    for j in range(nv):
        H[j, j] += d[j]
        if linear is not None:
            c[j] += scale * linear[j]
        if rate is not None:
            c[j] -= dt * rate[j]


@njit(cache=True)
def add_regulariser(H: np.ndarray, metric: np.ndarray, metric_cap: float, regularization: float, mu: float
                    ) -> None:
    """Cap the metric W (nv,) at ``metric_cap`` in place and add ε·W + μ to the diagonal of H (nv, nv): the
    regulariser ε‖Δq‖²_W and the terms' summed LM damping μ."""
    for j in range(metric.size):
        metric[j] = np.minimum(metric[j], metric_cap)
        H[j, j] += regularization * metric[j] + mu


@njit(cache=True)
def stack_rows(C: np.ndarray, bu: np.ndarray, bl: np.ndarray, start: int, matrix: np.ndarray, vector: np.ndarray,
               equality: bool) -> None:
    """Copy rows M Δq ≤ v (or = v, ``equality``), M (n, nv) and v (n,), into rows start:start + n of C
    (capacity, nv) and their bounds into the stacked bound vectors bu = [ub; u] and bl = [lb; l], each
    (nv + capacity,) (``Solver``): u = v, and l = v for an equality, −INF for an inequality."""
    n, nv = matrix.shape
    if nv != C.shape[1] or vector.size != n or start + n > C.shape[0]:
        raise ValueError("rows: expected a matrix (n, nv) and a vector (n,) within C's capacity")
    for i in range(n):
        for j in range(nv):
            C[start + i, j] = matrix[i, j]
        bu[nv + start + i] = vector[i]
        bl[nv + start + i] = vector[i] if equality else -INF


@njit(cache=True)
def solver_box_and_floors(lb: np.ndarray, ub: np.ndarray, C: np.ndarray, bu: np.ndarray, bl: np.ndarray,
                          m_in: int, m_eq: int, hold: bool, reach: np.ndarray) -> int:
    """Write the merged box into the solver's bounds and floor the inequality rows' bounds (``QP.build``);
    returns the number of rows raised.

    lb, ub (nv,): the merged box, with ``hold`` first opened to 0 in place (lb ≤ 0 ≤ ub). C (capacity, nv): the
    rows, m_in inequalities G then m_eq equalities; bu, bl (nv + capacity,): the stacked bounds (``Solver``),
    whose first nv entries get the box with ±inf clipped to ±INF. reach (≥ m_in,): scratch.

    Each bound h_i = bu[nv + i] of an inequality row G_i is raised to the most the box can do along the row (a
    row asking more is infeasible alone; the hardest braking the box allows is the best step there): min over
    the box of G_i Δq, Σ_j min(G_ij lb_j, G_ij ub_j), or more where an equality a Δq = β that the box can meet
    confines it: the LP dual max over λ of Σ_j min((G_ij + λa_j) lb_j, (G_ij + λa_j) ub_j) − λβ, a concave
    piecewise-linear function whose maximum lies at a breakpoint λ = −G_ij/a_j (or λ = 0, the box alone). The
    base's lateral row confines its x and y to the heading, which the box alone does not see (measured: ~40 %
    of the infeasible QPs left, an approach row of the base column floored at a sideways step). To that is
    added ``FLOOR_SHARE`` of the row's range over the bounded joints, or with ``hold`` nothing but a floor at 0;
    then ``FLOOR_ROOM``. When any row is raised, every h_i becomes max(h_i, reach_i), NaN-propagating as
    ``np.maximum``."""
    nv = lb.size
    for j in range(nv):
        if hold:
            lb[j] = np.minimum(lb[j], 0.0)
            ub[j] = np.maximum(ub[j], 0.0)
        bl[j] = np.maximum(lb[j], -INF)
        bu[j] = np.minimum(ub[j], INF)
    if m_in == 0:
        return 0
    for i in range(m_in):
        total = 0.0
        for j in range(nv):
            total += np.minimum(C[i, j] * bl[j], C[i, j] * bu[j])
        reach[i] = total
    for e in range(m_in, m_in + m_eq):  # each equality alone: a bound the joint LP meets
        beta = bu[nv + e]
        lowest, highest, moves = 0.0, 0.0, False
        for j in range(nv):
            lowest += np.minimum(C[e, j] * bl[j], C[e, j] * bu[j])
            highest += np.maximum(C[e, j] * bl[j], C[e, j] * bu[j])
            moves = moves or C[e, j] != 0.0
        if not moves or not (lowest <= beta and beta <= highest):  # unmet by the box: the dual is unbounded
            continue
        for i in range(m_in):
            best = -np.inf  # the dual's maximum over the breakpoints
            for k in range(nv):
                if C[e, k] == 0.0:
                    continue
                lam = -C[i, k] / C[e, k]
                dual = 0.0
                for j in range(nv):
                    coef = C[i, j] + lam * C[e, j]
                    dual += np.minimum(coef * bl[j], coef * bu[j])
                best = np.maximum(best, dual - lam * beta)
            reach[i] = np.maximum(reach[i], best)
    raised = 0
    for i in range(m_in):
        if hold:
            reach[i] = np.maximum(reach[i], 0.0)
        else:  # room for the other rows: a row never asks more than (1 − FLOOR_SHARE) of the box's reach
            spread = 0.0
            for j in range(nv):
                width = bu[j] - bl[j] if bl[j] > -INF and bu[j] < INF else 0.0  # an unbounded side: no range
                spread += abs(C[i, j]) * width
            reach[i] += FLOOR_SHARE * spread
        reach[i] += FLOOR_ROOM
        if reach[i] > bu[nv + i]:
            raised += 1
    if raised:
        for i in range(m_in):
            bu[nv + i] = np.maximum(bu[nv + i], reach[i])
    return raised


@njit(cache=True)
def finite_data(H: np.ndarray, c: np.ndarray, C: np.ndarray, bu: np.ndarray, bl: np.ndarray) -> bool:
    """Whether the QP data are all finite: H (nv, nv), c (nv,), C (m, nv), bu, bl (nv + m,). Their sum is
    finite iff every entry is, barring overflow, which is as unusable."""
    total = 0.0
    for i in range(H.shape[0]):
        for j in range(H.shape[1]):
            total += H[i, j]
    for i in range(C.shape[0]):
        for j in range(C.shape[1]):
            total += C[i, j]
    for a in (c, bu, bl):
        for i in range(a.size):
            total += a[i]
    return math.isfinite(total)


@njit(cache=True)
def clip_to_box(x: np.ndarray, lb: np.ndarray, ub: np.ndarray) -> bool:
    """Clip a solution x (nv,) into the box [lb, ub] (nv,) in place, unless it has a non-finite entry (its sum is
    finite iff every entry is: x is a step, far from overflowing); returns whether it was finite (else x is left
    as it was)."""
    total = 0.0
    for i in range(x.size):
        total += x[i]
    if not math.isfinite(total):
        return False
    for i in range(x.size):
        x[i] = np.minimum(np.maximum(x[i], lb[i]), ub[i])
    return True


@njit(cache=True)
def row_violation(C: np.ndarray, u: np.ndarray, m_eq: int, x: np.ndarray) -> float:
    """Largest violation (≥ 0) by x (nv,) of the rows C (m, nv) against u (m,): C_i x ≤ u_i, and C_i x = u_i
    for the last m_eq rows (both signs of the error). A NaN excess makes it 0, as ``max(0.0, nan)`` does."""
    m, nv = C.shape
    if x.size != nv or u.size != m:
        raise ValueError("row violation: expected x (nv,) and u (m,) for C (m, nv)")
    worst = -np.inf
    for i in range(m):
        product = 0.0
        for j in range(nv):
            product += C[i, j] * x[j]
        excess = product - u[i]
        if i >= m - m_eq:
            excess = np.maximum(excess, -excess)
        worst = np.maximum(worst, excess)
    return worst if worst > 0.0 else 0.0


@dataclass
class QPResult:
    """Outcome of one solve: ``x`` (nv,) (zeros when not ``ok``), solver ``status`` text, largest
    constraint ``violation`` of the returned x (bounds and rows), ``solve_time`` in seconds."""

    x: np.ndarray
    ok: bool
    status: str
    violation: float
    solve_time: float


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

    The last build: H (nv, nv), c (nv,), the metric W (nv,), the merged box lb, ub (nv,) and the rows [G; A]
    with their bounds in the stacked arrays the solvers read (``Solver``): C (capacity, nv), bu = [ub; h; b]
    and bl = [lb; −INF; b] (nv + capacity,), of which the first m_in + m_eq rows are the build's.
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
        self.regularization, self.metric_cap, self.tolerance = float(regularization), float(metric_cap), tolerance
        if gain_cap is not None and not (np.isfinite(gain_cap) and 0 < gain_cap):
            raise ConfigError(f"gain_cap = {gain_cap!r}: expected a positive number or None")
        self.gain_cap = gain_cap
        self.H = np.zeros((nv, nv))
        self.c = np.zeros(nv)
        self.metric = np.ones(nv)
        self.lb, self.ub = np.full(nv, -np.inf), np.full(nv, np.inf)
        self.m_in = self.m_eq = 0
        self._allocate_rows(16)
        self.floored = 0  # rows of the last build whose bound was raised to what the box can deliver
        self._ineq: list[Rows] = []

    def _allocate_rows(self, rows: int) -> None:
        """Room for ``rows`` constraint rows: C, the stacked bounds bu, bl and the floors' scratch."""
        nv = self.nv
        self._C, self._bu, self._bl = np.zeros((rows, nv)), np.zeros(nv + rows), np.zeros(nv + rows)
        self._reach = np.zeros(rows)

    # Views of the rows [G; A] of the last build and of their bounds.
    @property
    def G(self) -> np.ndarray:
        return self._C[: self.m_in]

    @property
    def h(self) -> np.ndarray:
        return self._bu[self.nv: self.nv + self.m_in]

    @property
    def A(self) -> np.ndarray:
        return self._C[self.m_in: self.m_in + self.m_eq]

    @property
    def b(self) -> np.ndarray:
        return self._bu[self.nv + self.m_in: self.nv + self.m_in + self.m_eq]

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

        H = Σ terms' H + diag(ε·W + Σμ) and c = Σ terms' linear parts, each term added by its form
        (``Objective``): a least-squares one as Aᵀ A and Aᵀ(r − dt·rate), a diagonal one as d and c − dt·rate. The
        gain cap scales a capped task's r (or c) only, never its feed-forward rate (method.md 10).
        Each inequality bound is floored at what the merged box can deliver along its row
        (``solver_box_and_floors``).

        ``relax`` (``RELAX_LEVELS``, the fallbacks when the full problem is infeasible): 'acceleration' drops
        the relaxable bounds (the acceleration box); 'hold' drops them too and lets every inequality row and
        the box accept Δq = 0 (h ≥ 0, lb ≤ 0 ≤ ub), which makes the problem feasible whatever the state.
        """
        if relax is not None and relax not in RELAX_LEVELS:
            raise ConfigError(f"relax = {relax!r}: expected None or one of {list(RELAX_LEVELS)}")
        cap = self.gain_cap
        # (term, scale of its linear part): the tasks' terms, then the constraints' recovery terms
        terms = [(task.compute_qp_objective(robot),
                  cap / task.gain if cap is not None and task.gain > cap and task.rate_limited else 1.0)
                 for task in tasks]
        weights: list[np.ndarray] = []  # the constraints' metrics, W their product
        bounds: list[Bounds] = []
        ineq: list[Rows] = []
        eq: list[Rows] = []
        for con in constraints:
            metric_hook, bounds_hook, ineq_hook, eq_hook, objective_hook = _hooks(type(con))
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
            if objective_hook:
                recovery = con.compute_qp_objective(robot, dt)
                if recovery is not None:
                    terms.append((recovery, 1.0))
        H, c = self.H, self.c
        H.fill(0.0)
        c.fill(0.0)
        mu = 0.0  # the terms' LM damping, added to the diagonal with the regulariser
        for term, scale in terms:
            mu += term.mu
            if term.A is not None:
                add_least_squares(H, c, term.A, term.r, term.rate, scale, dt)
            elif term.d is not None:
                add_diagonal(H, c, term.d, term.c if term.has_c else None, term.rate, scale, dt)
            else:  # the dense form (a user-written task)
                H += term.H
                c += scale * term.c
        self.metric.fill(1.0)
        for w in weights:
            np.multiply(self.metric, w, out=self.metric)
        add_regulariser(H, self.metric, self.metric_cap, self.regularization, mu)
        self._stack(ineq, eq)
        merge_bounds(bounds, self.nv, out=(self.lb, self.ub))
        self.floored = solver_box_and_floors(self.lb, self.ub, self._C, self._bu, self._bl, self.m_in, self.m_eq,
                                             relax == "hold", self._reach)

    def _stack(self, ineq: list[Rows], eq: list[Rows]) -> None:
        """The inequality rows, then the equalities, into C, bu and bl (growing them when they are full)."""
        self.m_in = sum(r.vector.size for r in ineq)
        self.m_eq = sum(r.vector.size for r in eq)
        if self.m_in + self.m_eq > self._reach.size:
            self._allocate_rows(max(self.m_in + self.m_eq, 2 * self._reach.size))
        k = 0
        for r in ineq:
            stack_rows(self._C, self._bu, self._bl, k, r.matrix, r.vector, False)
            k += r.vector.size
        for r in eq:
            stack_rows(self._C, self._bu, self._bl, k, r.matrix, r.vector, True)
            k += r.vector.size
        self._ineq = ineq  # their labels are only read by diagnostics (``labels``)

    def solve(self, exact: bool = False) -> QPResult:
        """Solve the last ``build``; never raises for a numerical failure (``ok`` False instead). When an
        iterative solver (OSQP, ProxQP) fails, daqp solves the same data before the failure is reported: their
        failures are mostly not the problem's (module docstring), and only a problem with no solution may make
        the controller relax. ``fallbacks`` counts those solves. ``exact``: daqp at once (the controller's
        fallback levels, after a failure that daqp confirmed: an iterative solver would spend its whole cap)."""
        start = time.perf_counter()
        m, k = self.m_in + self.m_eq, self.nv + self.m_in + self.m_eq
        data = (self.H, self.c, self._C[:m], self._bu[:k], self._bl[:k])
        if not finite_data(*data):
            return QPResult(np.zeros(self.nv), False, "non-finite QP data", float("inf"), time.perf_counter() - start)
        if exact and self._exact is not None:
            return self._solve_with(self._exact, "daqp", data, start)
        result = self._solve_with(self._backend, self.solver, data, start)
        if result.ok or self._exact is None:
            return result
        self.fallbacks += 1
        exact = self._solve_with(self._exact, "daqp", data, start)
        exact.status = f"{result.status}; daqp fallback: {exact.status}"
        return exact

    def _solve_with(self, backend: Solver, name: str, data: tuple[np.ndarray, ...], start: float) -> QPResult:
        """``backend``'s solution of ``data`` (H, c, C, bu, bl), clipped to the box and checked against the rows."""
        try:
            x, status = backend.solve(*data, self.m_eq)
        except (ValueError, RuntimeError, ArithmeticError) as exc:
            x, status = None, f"{name} raised {type(exc).__name__}: {exc}"
        elapsed = time.perf_counter() - start
        # a finite x is clipped into the box, exact on it (merge_bounds never leaves lb > ub) where an iterative
        # solver may sit 1e-9 outside
        if x is None or x.shape != (self.nv,) or not clip_to_box(x, self.lb, self.ub):
            return QPResult(np.zeros(self.nv), False, status, float("inf"), elapsed)
        violation = self._row_violation(x)  # the box holds exactly now: only the rows can be violated
        if violation > self.tolerance:
            return QPResult(np.zeros(self.nv), False, f"{status}; violation {violation:.2e}", violation, elapsed)
        return QPResult(x, True, status, violation, elapsed)

    def violation(self, x: np.ndarray) -> float:
        """Largest violation of the bounds and rows by x (nv,), in units of Δq."""
        return max(float((self.lb - x).max()), float((x - self.ub).max()), self._row_violation(x))

    def _row_violation(self, x: np.ndarray) -> float:
        """Largest violation (≥ 0) of the rows alone by x (nv,)."""
        m = self.m_in + self.m_eq
        return row_violation(self._C[:m], self._bu[self.nv: self.nv + m], self.m_eq, x)

    def active(self, x: np.ndarray, joint_names: Sequence[str], tol: float = 1e-9) -> list[str]:
        """Names of the bounds and inequality rows that bind at x: 'joint:lower', 'joint:upper', row labels."""
        out = [f"{joint_names[i]}:lower" for i in np.flatnonzero(x - self.lb <= tol)]
        out += [f"{joint_names[i]}:upper" for i in np.flatnonzero(self.ub - x <= tol)]
        if self.m_in:
            labels = self.labels
            out += [labels[i] for i in np.flatnonzero(self.G @ x - self.h >= -tol)]
        return out
