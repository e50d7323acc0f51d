"""QP assembly and solvers: every solver against daqp on random QPs of this problem's size, the box merge,
failures reported rather than raised, violation within the 1e-6 tolerance."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from tests.conftest import random_q
from tests.tasks.helpers import every_task, set_targets
from wbc.bounds import intersect_box, merge_bounds
from wbc.constraints import JointLimitConstraint
from wbc.constraints.constraint import Bounds, Constraint, Rows
from wbc.errors import ConfigError
from wbc.qp import (
    FLOOR_ROOM,
    FLOOR_SHARE,
    QP,
    add_diagonal,
    add_least_squares,
    add_regulariser,
    clip_to_box,
    finite_data,
    row_violation,
    solver_box_and_floors,
    stack_rows,
)
from wbc.solvers import INF, SOLVERS, make_solver
from wbc.tasks import FrameTask, PostureTask
from wbc.tasks.task import Objective, Task

NV = 18


def random_problem(rng: np.random.Generator, m_in: int = 12, m_eq: int = 1):
    """A feasible QP of the controller's size and scale: steps ~1e-2, H from a few task rows + ε I; the
    backends' arguments (H, c, C, bu = [ub; h; b], bl = [lb; -INF; b], m_eq)."""
    J = rng.standard_normal((9, NV))
    H = J.T @ J + 1e-3 * np.eye(NV)
    c = 1e-2 * rng.standard_normal(NV)
    x0 = rng.uniform(-0.01, 0.01, NV)  # a feasible point
    lb, ub = x0 - rng.uniform(0, 0.02, NV), x0 + rng.uniform(0, 0.02, NV)
    lb[:2], ub[:2] = -INF, INF  # unbounded base slides
    G = rng.standard_normal((m_in, NV))
    h = G @ x0 + rng.uniform(0, 0.005, m_in)
    A = rng.standard_normal((m_eq, NV))
    b = A @ x0
    C = np.vstack([G, A])
    return H, c, C, np.r_[ub, h, b], np.r_[lb, np.full(m_in, -INF), b], m_eq


def violation(x, C, bu, bl):
    r = np.r_[x, C @ x]
    return max(0.0, np.max(r - bu), np.max(bl - r))


@pytest.mark.parametrize("solver", [s for s in SOLVERS if s != "daqp"])
def test_solvers_match_daqp_on_random_problems(solver):
    rng = np.random.default_rng(7)
    # accuracy, not speed: a time limit far above the default, as the machine running the tests may be loaded
    reference, backend = make_solver("daqp", NV), make_solver(solver, NV, time_limit=1.0)
    for trial in range(40):
        m_in = int(rng.integers(0, 30))
        problem = random_problem(rng, m_in=m_in)
        x_ref, status_ref = reference.solve(*problem)
        x, status = backend.solve(*problem)  # the same workspace, reused across sizes
        assert x_ref is not None, status_ref
        assert x is not None, f"trial {trial}: {status}"
        assert np.max(np.abs(x - x_ref)) < 1e-6, f"trial {trial}: {solver} differs from daqp"
        assert violation(x, *problem[2:5]) < 1e-6


def test_osqp_prints_nothing(capfd):
    """OSQP 1.1 printed "Polishing not needed" on stdout after a solve with no active constraint, verbose off;
    with polishing off it prints nothing (captured at the file descriptor: the C library's own output)."""
    H, c, C, bu, bl, m_eq = random_problem(np.random.default_rng(13), m_in=3, m_eq=0)
    bu[:], bl[:NV] = INF, -INF  # nothing binds at the optimum
    x, status = make_solver("osqp", NV, time_limit=1.0).solve(H, c, C, bu, bl, m_eq)
    assert x is not None, status
    assert capfd.readouterr().out == ""


def test_daqp_reuses_its_sense_vector_only_for_the_same_row_and_equality_counts():
    """One workspace across problems whose row count, equality count or both change (the same total with a
    different split too), each solved as by a fresh backend, bit for bit."""
    rng = np.random.default_rng(11)
    backend = make_solver("daqp", NV)
    for m_in, m_eq in ((12, 1), (12, 1), (11, 2), (13, 0), (13, 0), (3, 2), (20, 1), (12, 1)):
        problem = random_problem(rng, m_in=m_in, m_eq=m_eq)
        x, status = backend.solve(*problem)
        x_fresh, status_fresh = make_solver("daqp", NV).solve(*problem)
        assert x is not None and status == status_fresh
        np.testing.assert_array_equal(x, x_fresh)
        assert violation(x, *problem[2:5]) < 1e-6


def test_merge_bounds_prefers_lower_priorities_and_is_never_empty():
    velocity = Bounds(np.full(3, -0.01), np.full(3, 0.01), priority=0)
    position = Bounds(np.array([0.05, -0.005, -1.0]), np.array([0.2, 0.002, -0.5]), priority=2)
    lb, ub = merge_bounds([position, velocity], 3)
    np.testing.assert_array_equal(lb, [0.01, -0.005, -0.01])  # outside: collapse to the velocity edge
    np.testing.assert_array_equal(ub, [0.01, 0.002, -0.01])
    assert np.all(lb <= ub)


def test_merge_bounds_of_many_boxes_matches_the_box_by_box_rule():
    """Random boxes, some disjoint from the others (at any position in the priority order), against the rule
    applied one box at a time: intersect, or collapse to the nearest point of the intersection so far."""
    rng = np.random.default_rng(9)
    out = (np.empty(5), np.empty(5))
    for _ in range(200):
        boxes = []
        for priority in rng.permutation(int(rng.integers(1, 5))):
            centre, half = rng.uniform(-1, 1, 5), rng.uniform(0, 0.6, 5)
            boxes.append(Bounds(centre - half, centre + half, priority=int(priority)))
        lo, hi = None, None
        for b in sorted(boxes, key=lambda b: b.priority):
            if lo is None:
                lo, hi = b.lower.copy(), b.upper.copy()
                continue
            for i in range(5):
                if b.lower[i] > hi[i] or b.upper[i] < lo[i]:
                    lo[i] = hi[i] = hi[i] if b.lower[i] > hi[i] else lo[i]
                else:
                    lo[i], hi[i] = max(lo[i], b.lower[i]), min(hi[i], b.upper[i])
        lb, ub = merge_bounds(boxes, 5, out=out)
        np.testing.assert_array_equal(lb, lo)
        np.testing.assert_array_equal(ub, hi)


class Target(Task):
    """‖Δq − t‖²: a minimal task for the QP tests."""

    def __init__(self, target: np.ndarray) -> None:
        super().__init__()
        self.target = target

    def compute_error(self, robot):
        return -self.target

    def compute_jacobian(self, robot):
        return np.eye(self.target.size)

    def compute_qp_objective(self, robot) -> Objective:
        return Objective(np.eye(self.target.size), -self.target)


class Box(Constraint):
    def __init__(self, lower, upper, rows=None, relaxable=False):
        super().__init__()
        self.bounds, self.rows = Bounds(lower, upper, relaxable=relaxable), rows

    def compute_bounds(self, robot, dt):
        return self.bounds

    def compute_qp_inequalities(self, robot, dt):
        return self.rows


@pytest.mark.parametrize("solver", SOLVERS)
def test_build_and_solve_respect_bounds_rows_and_metric(solver):
    qp = QP(4, solver, regularization=1e-3)
    rows = Rows(np.array([[1.0, 1.0, 0.0, 0.0]]), np.array([0.01]), ("sum",))
    qp.build(None, [Target(np.array([0.02, 0.02, -0.5, 0.0]))], [Box(np.full(4, -0.1), np.full(4, 0.1), rows)], 0.01)
    result = qp.solve()
    assert result.ok and result.violation <= 1e-6
    np.testing.assert_allclose(result.x[:2], [0.005, 0.005], atol=1e-6)
    assert result.x[2] == pytest.approx(-0.1, abs=1e-9)  # at its bound
    assert set(qp.active(result.x, "abcd")) == {"c:lower", "sum"}


@pytest.mark.parametrize("solver", SOLVERS)
def test_infeasible_problem_is_reported_not_raised_and_hold_is_feasible(solver):
    qp = QP(2, solver)
    rows = Rows(np.array([[1.0, 0.0], [-1.0, 0.0]]), np.array([-0.05, -0.05]))  # x0 <= -0.05 and x0 >= 0.05
    box = Box(np.full(2, -0.1), np.full(2, 0.1), rows)
    qp.build(None, [Target(np.array([0.3, 0.02]))], [box], 0.01)
    result = qp.solve()
    assert not result.ok and np.all(result.x == 0.0)
    qp.build(None, [Target(np.array([0.3, 0.02]))], [box], 0.01, relax="acceleration")  # no relaxable box here
    assert not qp.solve().ok
    qp.build(None, [Target(np.array([0.3, 0.02]))], [box], 0.01, relax="hold")
    held = qp.solve()
    # the rows keep their sign (no approach) but accept Δq = 0; the free variable still follows its task
    assert held.ok and held.x[0] == pytest.approx(0.0, abs=1e-6) and held.x[1] == pytest.approx(0.02, abs=1e-4)
    assert np.all(rows.vector == -0.05)  # the constraint's own arrays are never written


@pytest.mark.parametrize("solver", SOLVERS)
def test_a_row_never_asks_more_than_the_box_delivers(solver):
    """x0 + x1 <= -0.5 is out of reach of the box [-0.1, 0.1]²: the row is floored at -0.2, the box's best, plus
    FLOOR_SHARE of its range over the box (0.4) and the room that keeps the feasible set from a single point."""
    qp = QP(2, solver)
    rows = Rows(np.array([[1.0, 1.0]]), np.array([-0.5]), ("brake",))
    qp.build(None, [Target(np.array([0.05, 0.0]))], [Box(np.full(2, -0.1), np.full(2, 0.1), rows)], 0.01)
    result = qp.solve()
    floor = -0.2 + FLOOR_SHARE * 0.4 + FLOOR_ROOM
    assert qp.floored == 1 and qp.h[0] == pytest.approx(floor, abs=1e-15)
    assert result.ok
    assert result.x.sum() == pytest.approx(floor, abs=1e-6)  # the row binds: braking as hard as it may
    qp.build(None, [Target(np.zeros(2))], [Box(np.full(2, -0.1), np.full(2, 0.1),
                                               Rows(np.array([[1.0, 1.0]]), np.array([-0.15])))], 0.01)
    assert qp.floored == 0 and qp.h[0] == -0.15  # within reach of the floor: unchanged
    qp.build(None, [Target(np.zeros(2))], [Box(np.full(2, -0.1), np.full(2, 0.1), rows)], 0.01, relax="hold")
    assert qp.h[0] == pytest.approx(FLOOR_ROOM, abs=1e-15)  # hold: no approach, and no share of room


@pytest.mark.parametrize("solver", SOLVERS)
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_data_fails_before_the_solver(solver, bad, monkeypatch):
    qp = QP(2, solver)
    qp.build(None, [Target(np.array([bad, 0.0]))], [Box(np.full(2, -0.1), np.full(2, 0.1))], 0.01)
    monkeypatch.setattr(qp._backend, "solve", lambda *args: pytest.fail("the solver saw non-finite data"))
    result = qp.solve()
    assert not result.ok and result.status == "non-finite QP data" and np.all(result.x == 0.0)


def test_unknown_relax_level_names_the_field():
    with pytest.raises(ConfigError, match="relax = 'rows'"):
        QP(2).build(None, [], [], 0.01, relax="rows")


class RowsOnly(Constraint):
    def __init__(self):
        super().__init__()
        self.ineq = self.eq = None

    def compute_qp_inequalities(self, robot, dt):
        return self.ineq

    def compute_qp_equalities(self, robot, dt):
        return self.eq


def test_row_bounds_follow_the_row_counts_across_builds():
    """The inequality rows' lower bounds are -INF and the equalities' l = u = b, whatever the past builds
    (row counts up and down, growth past the first buffers); each solve is that of a fresh QP, bit for bit."""
    qp, con = QP(2), RowsOnly()
    rng = np.random.default_rng(10)
    for m_in, m_eq in ((3, 1), (3, 1), (5, 0), (2, 2), (4, 0), (1, 0), (4, 1), (20, 3), (20, 3), (4, 0)):
        con.ineq = Rows(rng.standard_normal((m_in, 2)), np.full(m_in, 1e6))  # out of the floor's reach
        con.eq = Rows(rng.standard_normal((m_eq, 2)), rng.standard_normal(m_eq)) if m_eq else None
        box = Box(np.array([-5.0, -np.inf]), np.array([5.0, np.inf]))  # the second variable unbounded
        qp.build(None, [Target(np.full(2, 0.5))], [con, box], 0.01)
        lower = qp._bl[2:]  # the rows' lower bounds, after the box's
        np.testing.assert_array_equal(lower[:m_in], -INF)
        np.testing.assert_array_equal(lower[m_in:m_in + m_eq], qp.b)
        np.testing.assert_array_equal(qp.h, np.full(m_in, 1e6))
        fresh = QP(2)
        fresh.build(None, [Target(np.full(2, 0.5))], [con, box], 0.01)
        result, expected = qp.solve(), fresh.solve()
        assert (result.ok, result.status, result.violation) == (expected.ok, expected.status, expected.violation)
        np.testing.assert_array_equal(result.x, expected.x)
        assert qp.violation(result.x) == fresh.violation(result.x)
        k = 2 + m_in + m_eq  # what the solver read
        np.testing.assert_array_equal(qp._bl[:k], np.r_[-5.0, -INF, lower[:m_in + m_eq]])
        np.testing.assert_array_equal(qp._bu[:k], np.r_[5.0, INF, qp.h, qp.b])


def test_violation_is_the_largest_of_the_box_the_rows_and_both_signs_of_the_equalities():
    qp, con = QP(3), RowsOnly()
    rng = np.random.default_rng(12)
    box = Box(np.full(3, -0.1), np.full(3, 0.1))
    for m_in, m_eq in ((4, 2), (4, 2), (3, 0), (0, 2), (0, 0), (6, 1)):
        con.ineq = Rows(rng.standard_normal((m_in, 3)), rng.uniform(0, 0.1, m_in)) if m_in else None
        con.eq = Rows(rng.standard_normal((m_eq, 3)), rng.standard_normal(m_eq)) if m_eq else None
        qp.build(None, [Target(np.zeros(3))], [con, box], 0.01)
        for _ in range(20):
            x = rng.uniform(-0.2, 0.2, 3)
            G, h = (con.ineq.matrix, con.ineq.vector) if m_in else (np.zeros((0, 3)), np.zeros(0))
            A, b = (con.eq.matrix, con.eq.vector) if m_eq else (np.zeros((0, 3)), np.zeros(0))
            box_part = max(np.max(-0.1 - x), np.max(x - 0.1))
            rows = np.r_[G @ x - h, np.abs(A @ x - b), 0.0].max()
            assert qp.violation(x) == pytest.approx(max(box_part, rows), rel=1e-14, abs=1e-18)


class Metric(Constraint):
    def __init__(self, w):
        super().__init__()
        self.w = w

    def compute_metric(self, robot, dt):
        return self.w


def test_metric_weights_the_regulariser_and_resets_when_no_constraint_weights():
    qp = QP(2, regularization=1e-3, metric_cap=100.0)
    for constraints, metric in (([], [1.0, 1.0]), ([Metric(np.array([3.0, 1e3]))], [3.0, 100.0]), ([], [1.0, 1.0]),
                                ([Metric(np.array([2.0, 1.0])), Metric(np.array([2.0, 4.0]))], [4.0, 4.0]),
                                ([Metric(np.array([2.0, 30.0])), Metric(np.array([3.0, 1.0])),
                                  Metric(np.array([0.5, 10.0]))], [3.0, 100.0])):  # product, then the cap
        given = [con.w.copy() for con in constraints]
        qp.build(None, [Target(np.zeros(2))], constraints, 0.01)
        np.testing.assert_array_equal(qp.metric, metric)
        for con, w in zip(constraints, given, strict=True):  # the metrics are read, never written
            np.testing.assert_array_equal(con.w, w)
        np.testing.assert_allclose(np.diag(qp.H), 1.0 + 1e-3 * np.array(metric), rtol=1e-15)
    qp.regularization, qp.metric_cap = 2e-3, 10.0  # settings changed after construction take effect
    assert (qp.regularization, qp.metric_cap) == (2e-3, 10.0)
    for constraints, metric in (([Metric(np.array([3.0, 1e3]))], [3.0, 10.0]), ([], [1.0, 1.0])):
        qp.build(None, [Target(np.zeros(2))], constraints, 0.01)
        np.testing.assert_array_equal(np.diag(qp.H), 1.0 + 2e-3 * np.array(metric))


@pytest.mark.parametrize("relax", ["acceleration", "hold"])
def test_relax_drops_only_relaxable_boxes(relax):
    qp = QP(2)
    keep = Box(np.full(2, -0.1), np.full(2, 0.1))
    drop = Box(np.full(2, 0.05), np.full(2, 0.06), relaxable=True)
    qp.build(None, [Target(np.zeros(2))], [keep, drop], 0.01, relax=relax)
    np.testing.assert_array_equal(qp.lb, [-0.1, -0.1])
    qp.build(None, [Target(np.zeros(2))], [keep, drop], 0.01)
    np.testing.assert_array_equal(qp.lb, [0.05, 0.05])


def test_hold_opens_a_box_beyond_the_current_position_to_zero():
    qp = QP(2)
    qp.build(None, [Target(np.zeros(2))], [Box(np.array([0.01, -0.1]), np.array([0.02, -0.05]))], 0.01, relax="hold")
    np.testing.assert_array_equal(qp.lb, [0.0, -0.1])
    np.testing.assert_array_equal(qp.ub, [0.02, 0.0])


def test_unknown_solver_and_bad_settings_name_the_field():
    with pytest.raises(ConfigError, match="solver = 'quadprog'"):
        QP(3, "quadprog")
    with pytest.raises(ConfigError, match="regularization"):
        QP(3, regularization=0.0)


class Dense(Task):
    """Another task's term handed to the QP in the dense form, to check the factored forms' sums."""

    def __init__(self, task: Task) -> None:
        super().__init__(gain=task.gain, name=task.name)
        self.task = task
        self.rate_limited = task.rate_limited

    def compute_error(self, robot):
        return self.task.compute_error(robot)

    def compute_jacobian(self, robot):
        return self.task.compute_jacobian(robot)

    def compute_qp_objective(self, robot) -> Objective:
        term = self.task.compute_qp_objective(robot)
        return Objective(np.array(term.H), np.array(term.c))


@pytest.mark.parametrize("gain_cap", [None, 0.25])
@pytest.mark.parametrize("weighting", [False, True])
def test_build_sums_the_factored_terms_as_the_dense_ones(robot, gain_cap, weighting):
    """Least-squares terms, diagonal terms, a dense one; LM damping on some; the gain cap scaling the linear terms
    of the tasks above it."""
    rng = np.random.default_rng(80)
    robot.update(random_q(robot, rng))
    tasks = every_task(robot)
    set_targets(tasks, robot, np.array([0.0, 1.0, 0.0]))
    tasks[0].gain = 0.9  # above the cap
    tasks.append(Target(0.01 * rng.standard_normal(robot.nv)))
    constraints = [JointLimitConstraint(robot, weighting=weighting)]
    robot.update(random_q(robot, rng))
    factored, dense = QP(robot.nv, gain_cap=gain_cap), QP(robot.nv, gain_cap=gain_cap)
    dense.build(robot, [Dense(t) for t in tasks], constraints, 0.01)
    scale = np.abs(dense.H).max()
    for _ in range(2):  # a second build on the same QP starts afresh
        factored.build(robot, tasks, constraints, 0.01)
        assert np.abs(factored.H - dense.H).max() <= 1e-12 * scale
        assert np.abs(factored.c - dense.c).max() <= 1e-12 * np.abs(dense.c).max()
        assert np.array_equal(factored.H, factored.H.T)
        np.testing.assert_array_equal(factored.metric, dense.metric)
    assert weighting == bool((factored.metric > 1.0).any())


@pytest.mark.parametrize("gain_cap", [None, 0.25])
def test_the_gain_cap_scales_the_gain_part_never_the_feed_forward(robot, gain_cap):
    """c = Aᵀ(s·r − dt·rate) of a least-squares term and s·c − dt·rate of a diagonal one, s = cap/gain above the
    cap (else 1): a cap that scaled the feed-forward too would give s·Aᵀ(r − dt·rate), ~3x off here."""
    dt = 0.01
    robot.update(robot.q_home)
    hand = FrameTask(robot, "left", position_weight=[100.0, 50.0, 20.0], orientation_weight=2.0, gain=0.9)
    T = robot.placement(hand.frame)  # targets near the robot: the gain part no larger than the feed-forward
    hand.set_target(T.translation + 0.005, pin.exp3(np.full(3, 0.01)) @ T.rotation,
                    velocity=[1.0, -0.5, 0.8, 1.0, 0.0, -2.0])
    posture = PostureTask(robot, weight=0.5, gain=0.9)
    posture.set_target(robot.q_home + 0.01, velocity=np.full(robot.nv, 1.0))
    s = 1.0 if gain_cap is None else gain_cap / 0.9
    for task in (hand, posture):
        term = task.compute_qp_objective(robot)
        assert term.rate is not None and np.abs(term.rate).max() > 0.1
        if term.A is not None:
            expected, scaled = term.A.T @ (s * term.r - dt * term.rate), s * term.A.T @ (term.r - dt * term.rate)
        else:
            expected, scaled = s * term.c - dt * term.rate, s * (term.c - dt * term.rate)
        qp = QP(robot.nv, gain_cap=gain_cap)
        qp.build(robot, [task], [], dt)
        np.testing.assert_allclose(qp.c, expected, rtol=1e-12, atol=1e-14, err_msg=task.name)
        if gain_cap is not None:
            assert np.abs(qp.c - scaled).max() > 0.1 * np.abs(expected).max()


@pytest.mark.parametrize("solver", ["osqp", "proxqp"])
def test_a_failed_iterative_solve_is_retried_exactly(solver, monkeypatch):
    """An OSQP or ProxQP failure (time limit, iteration cap, a false infeasibility) on a problem with a solution
    is solved by daqp on the same data; an infeasible problem still fails."""
    qp = QP(3, solver)
    box = Box(np.full(3, -0.1), np.full(3, 0.1), Rows(np.array([[1.0, 1.0, 0.0]]), np.array([0.05])))
    qp.build(None, [Target(np.array([0.08, 0.08, 0.0]))], [box], 0.01)
    reference = qp.solve()
    monkeypatch.setattr(qp._backend, "solve", lambda *args: (None, f"{solver} made to fail"))
    retried = qp.solve()
    assert retried.ok and qp.fallbacks == 1 and "daqp fallback" in retried.status
    np.testing.assert_allclose(retried.x, reference.x, atol=1e-6)
    conflict = Rows(np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]]), np.array([-0.05, -0.05]))
    qp.build(None, [Target(np.zeros(3))], [Box(np.full(3, -0.1), np.full(3, 0.1), conflict)], 0.01)
    assert not qp.solve().ok and qp.fallbacks == 2


class WithEquality(Constraint):
    def __init__(self, lower, upper, ineq, eq):
        super().__init__()
        self.box, self.ineq, self.eq = Bounds(lower, upper), ineq, eq

    def compute_bounds(self, robot, dt):
        return self.box

    def compute_qp_inequalities(self, robot, dt):
        return self.ineq

    def compute_qp_equalities(self, robot, dt):
        return self.eq


def test_rows_are_floored_at_what_the_box_and_an_equality_deliver():
    """x0 + x1 <= -0.15 on the box [-0.1, 0.1]² with x0 - x1 = 0.1: the box alone reaches -0.2, the equality
    confines x0 + x1 to [-0.1, 0.1], so the row is floored at -0.1 (plus its share of room, 0.04) and the
    problem stays feasible."""
    qp = QP(2)
    con = WithEquality(np.full(2, -0.1), np.full(2, 0.1), Rows(np.array([[1.0, 1.0]]), np.array([-0.15])),
                       Rows(np.array([[1.0, -1.0]]), np.array([0.1])))
    qp.build(None, [Target(np.zeros(2))], [con], 0.01)
    assert qp.floored == 1 and qp.h[0] == pytest.approx(-0.1 + FLOOR_SHARE * 0.4 + FLOOR_ROOM, abs=1e-15)
    result = qp.solve()
    assert result.ok
    np.testing.assert_allclose(result.x, [0.02, -0.08], atol=1e-6)


def test_the_floor_with_an_equality_is_the_lp_minimum():
    """The dual formula of ``solver_box_and_floors`` against scipy's LP on random boxes, rows and one equality."""
    from scipy.optimize import linprog

    rng = np.random.default_rng(21)
    checked = 0
    for _ in range(200):
        n, m = int(rng.integers(2, 7)), int(rng.integers(1, 6))
        lower = -rng.uniform(0.01, 0.1, n)
        upper = rng.uniform(0.01, 0.1, n)
        G = rng.standard_normal((m, n)) * (rng.uniform(size=(m, n)) < 0.7)
        a = rng.standard_normal(n) * (rng.uniform(size=n) < 0.6)
        x0 = rng.uniform(lower, upper)
        con = WithEquality(lower, upper, Rows(G, np.full(m, -10.0)), Rows(a[None, :], np.array([a @ x0])))
        qp = QP(n)
        qp.build(None, [Target(np.zeros(n))], [con], 0.01)
        for i in range(m):
            lp = linprog(G[i], A_eq=a[None, :], b_eq=[a @ x0], bounds=list(zip(lower, upper, strict=True)),
                         method="highs")
            assert lp.status == 0
            share = FLOOR_SHARE * np.abs(G[i]) @ (upper - lower)
            assert qp.h[i] == pytest.approx(max(-10.0, lp.fun + share + FLOOR_ROOM), abs=1e-9)
            checked += 1
    assert checked > 300


def test_an_exact_solve_goes_to_daqp_at_once(monkeypatch):
    qp = QP(2, "osqp")
    qp.build(None, [Target(np.array([0.05, 0.0]))], [Box(np.full(2, -0.1), np.full(2, 0.1))], 0.01)
    monkeypatch.setattr(qp._backend, "solve", lambda *args: pytest.fail("the iterative solver was called"))
    result = qp.solve(exact=True)
    assert result.ok and result.status.startswith("daqp") and qp.fallbacks == 0


# -- the compiled kernels, against their own Python (``.py_func``, bit for bit) and the NumPy code they replaced --


def _same(a, b):
    """Bit for bit, NaN where NaN (and -0.0 equal to 0.0)."""
    np.testing.assert_array_equal(a, b)


def _kernel_inputs(rng, k):
    A = rng.standard_normal((k, NV)) * rng.uniform(0.1, 30.0)
    return A, rng.standard_normal(k), rng.standard_normal(k) if rng.uniform() < 0.5 else None


def test_add_least_squares_is_the_stacked_product_and_keeps_h_symmetric():
    """H += AᵀA, c += Aᵀ(s·r − dt·rate) term by term, against the former one product over all stacked rows."""
    rng = np.random.default_rng(30)
    for _ in range(50):
        terms = [(*_kernel_inputs(rng, int(rng.integers(1, 9))), float(rng.choice([1.0, rng.uniform(0.1, 1.0)])))
                 for _ in range(int(rng.integers(1, 4)))]
        dt = 0.01
        H, c, H_py, c_py = np.zeros((NV, NV)), np.zeros(NV), np.zeros((NV, NV)), np.zeros(NV)
        for A, r, rate, scale in terms:
            add_least_squares(H, c, A, r, rate, scale, dt)
            add_least_squares.py_func(H_py, c_py, A, r, rate, scale, dt)
        _same(H, H_py)
        _same(c, c_py)
        assert np.array_equal(H, H.T)
        rows = np.vstack([A for A, *_ in terms])  # the former assembly: one stack, one product each
        residual = np.concatenate([scale * r - (0.0 if rate is None else dt * rate) for _, r, rate, scale in terms])
        H_old, c_old = np.dot(rows.T, rows), np.dot(residual, rows)
        assert np.abs(H - H_old).max() <= 1e-12 * np.abs(H_old).max()
        assert np.abs(c - c_old).max() <= 1e-12 * max(1.0, np.abs(c_old).max())


def test_add_diagonal_and_the_regulariser_are_the_former_numpy_sums():
    rng = np.random.default_rng(31)
    for _ in range(50):
        H0 = rng.standard_normal((NV, NV))
        H0 = H0 + H0.T
        c0 = rng.standard_normal(NV)
        d, linear = rng.uniform(0, 2, NV), rng.standard_normal(NV) if rng.uniform() < 0.7 else None
        rate, scale, dt = rng.standard_normal(NV) if rng.uniform() < 0.5 else None, rng.uniform(0.1, 1.0), 0.01
        H, c, H_py, c_py = H0.copy(), c0.copy(), H0.copy(), c0.copy()
        add_diagonal(H, c, d, linear, rate, scale, dt)
        add_diagonal.py_func(H_py, c_py, d, linear, rate, scale, dt)
        H_old, c_old = H0.copy(), c0.copy()  # the former NumPy code
        np.add(np.diagonal(H_old), d, out=H_old.reshape(-1)[:: NV + 1])
        if linear is not None:
            c_old += scale * linear
        if rate is not None:
            c_old -= dt * rate
        for got in ((H, c), (H_py, c_py)):
            _same(got[0], H_old)
            _same(got[1], c_old)
        metric = rng.uniform(1.0, 3e4, NV)
        cap, eps, mu = 1e4, 1e-3, float(rng.choice([0.0, rng.uniform(0, 1e-2)]))
        W, W_py, H, H_py = metric.copy(), metric.copy(), H0.copy(), H0.copy()
        add_regulariser(H, W, cap, eps, mu)
        add_regulariser.py_func(H_py, W_py, cap, eps, mu)
        W_old, H_old = np.minimum(metric, cap), H0.copy()
        H_old.reshape(-1)[:: NV + 1] += W_old * eps + mu
        for got_H, got_W in ((H, W), (H_py, W_py)):
            _same(got_W, W_old)
            _same(got_H, H_old)


def test_stack_rows_writes_the_rows_and_their_bounds():
    rng = np.random.default_rng(32)
    C, bu, bl = np.zeros((8, NV)), np.zeros(NV + 8), np.zeros(NV + 8)
    C_py, bu_py, bl_py = C.copy(), bu.copy(), bl.copy()
    ineq = Rows(rng.standard_normal((3, NV)), rng.standard_normal(3))
    eq = Rows(rng.standard_normal((2, NV)), rng.standard_normal(2))
    for kernel, (C_, bu_, bl_) in ((stack_rows, (C, bu, bl)), (stack_rows.py_func, (C_py, bu_py, bl_py))):
        kernel(C_, bu_, bl_, 1, ineq.matrix, ineq.vector, False)
        kernel(C_, bu_, bl_, 4, eq.matrix, eq.vector, True)
        _same(C_[1:6], np.vstack([ineq.matrix, eq.matrix]))
        _same(bu_[NV + 1:NV + 6], np.r_[ineq.vector, eq.vector])
        _same(bl_[NV + 1:NV + 6], np.r_[np.full(3, -INF), eq.vector])
        _same(C_[[0, 6, 7]], 0.0)  # the other rows untouched
    with pytest.raises(ValueError, match="rows"):
        stack_rows(C, bu, bl, 0, np.zeros((2, NV - 1)), np.zeros(2), False)


def _floors_reference(G, h, A, b, lb, ub, hold):
    """The former NumPy flooring (``QP._floor_rows`` before the kernel), on the solver's box lb, ub: h floored in
    place; returns the number of raised rows."""
    reach = np.minimum(G * lb, G * ub).sum(axis=1)
    for a, beta in zip(A, b, strict=True):
        moves = a != 0.0
        lowest, highest = np.minimum(a * lb, a * ub).sum(), np.maximum(a * lb, a * ub).sum()
        if not moves.any() or not lowest <= beta <= highest:
            continue
        lam = -G[:, moves] / a[moves]
        coef = G[:, None, :] + lam[:, :, None] * a
        dual = np.minimum(coef * lb, coef * ub).sum(axis=2) - lam * beta
        np.maximum(reach, dual.max(axis=1), out=reach)
    if hold:
        np.maximum(reach, 0.0, out=reach)
    else:
        width = np.where((lb > -INF) & (ub < INF), ub - lb, 0.0)
        reach += FLOOR_SHARE * np.abs(G).dot(width)
    reach += FLOOR_ROOM
    floored = int(np.count_nonzero(reach > h))
    if floored:
        np.maximum(h, reach, out=h)
    return floored


def _random_floor_problem(rng, m_in, m_eq):
    lb, ub = -rng.uniform(0.0, 0.05, NV), rng.uniform(0.0, 0.05, NV)
    lb[rng.uniform(size=NV) < 0.05], ub[rng.uniform(size=NV) < 0.05] = -np.inf, np.inf
    G = rng.standard_normal((m_in, NV)) * (rng.uniform(size=(m_in, NV)) < 0.4)
    h = rng.uniform(-0.4, 0.05, m_in)
    A = np.zeros((m_eq, NV))
    for row in A:  # sparse equalities, as the base's lateral row
        cols = rng.choice(NV, int(rng.integers(1, 4)), replace=False)
        row[cols] = rng.standard_normal(cols.size)
    b = rng.uniform(-0.01, 0.01, m_eq) * (rng.uniform(size=m_eq) < 0.7)
    return lb, ub, G, h, A, b


@pytest.mark.parametrize("hold", [False, True])
@np.errstate(invalid="ignore", over="ignore")  # inf − inf in the trials with non-finite data, as intended
def test_solver_box_and_floors_is_the_former_flooring(hold):
    """Random boxes (some sides unbounded), rows and 0-2 equalities, some entries NaN: the solver's box and the
    floored h as the former NumPy code gave them (within 1e-12: the sums run in another order), the same rows
    raised, NaN in the same places; the compiled and the Python kernel bit for bit."""
    rng = np.random.default_rng(33 + hold)
    raised = by_equalities = 0  # rows raised, and raised higher for an equality
    for trial in range(300):
        m_in, m_eq = int(rng.integers(0, 12)), int(rng.integers(0, 3))
        lb, ub, G, h, A, b = _random_floor_problem(rng, m_in, m_eq)
        if trial % 10 == 9:  # non-finite data: the floors must not hide it from the finite check
            target = [lb, ub, G, h, A, b][int(rng.integers(0, 6))]
            if target.size:
                target.flat[int(rng.integers(0, target.size))] = rng.choice([np.nan, np.inf, -np.inf])
        m = m_in + m_eq
        C = np.zeros((m + 2, NV))
        C[:m_in], C[m_in:m] = G, A
        bu, bl = np.zeros(NV + m + 2), np.zeros(NV + m + 2)
        bu[NV:NV + m] = np.r_[h, b]
        results = []
        for kernel in (solver_box_and_floors, solver_box_and_floors.py_func):
            lb_, ub_, C_, bu_, bl_ = lb.copy(), ub.copy(), C.copy(), bu.copy(), bl.copy()
            n = kernel(lb_, ub_, C_, bu_, bl_, m_in, m_eq, hold, np.empty(m + 2))
            results.append((n, lb_, ub_, bu_, bl_))
        (n, lb_, ub_, bu_, bl_), python = results
        assert n == python[0]
        for got, want in zip((lb_, ub_, bu_, bl_), python[1:], strict=True):
            _same(got, want)
        lb_old, ub_old = (np.minimum(lb, 0.0), np.maximum(ub, 0.0)) if hold else (lb, ub)
        _same(lb_, lb_old)
        _same(ub_, ub_old)
        box_lb, box_ub = np.maximum(lb_old, -INF), np.minimum(ub_old, INF)
        _same(bl_[:NV], box_lb)
        _same(bu_[:NV], box_ub)
        h_old, h_box = h.copy(), h.copy()
        assert n == _floors_reference(G, h_old, A, b, box_lb, box_ub, hold)
        np.testing.assert_allclose(bu_[NV:NV + m_in], h_old, rtol=1e-12, atol=1e-15)
        _same(bu_[NV + m_in:NV + m], b)
        raised += n
        _floors_reference(G, h_box, A[:0], b[:0], box_lb, box_ub, hold)
        by_equalities += int(np.count_nonzero(h_box < h_old))
    assert raised > 400 and (hold or by_equalities > 50), (raised, by_equalities)  # hold: 0 dominates


@np.errstate(invalid="ignore", over="ignore")  # inf − inf in the trials with non-finite data, as intended
def test_finite_data_clip_and_row_violation_are_the_former_checks():
    """The data check (the finiteness of one sum), the clip of a solution into the box and the rows' largest
    violation, with NaN and inf placed at random, against the former NumPy code."""
    rng = np.random.default_rng(35)
    for trial in range(300):
        m_in, m_eq = int(rng.integers(0, 6)), int(rng.integers(0, 3))
        H, c, C, bu, bl, _ = random_problem(rng, m_in=m_in, m_eq=m_eq)
        x = rng.uniform(-0.03, 0.03, NV)
        if trial % 3 == 0:
            target = [H, c, C, bu, bl, x][int(rng.integers(0, 6))]
            if target.size:
                target.flat[int(rng.integers(0, target.size))] = rng.choice([np.nan, np.inf, -np.inf])
        old = math.isfinite(H.sum() + c.sum() + C.sum() + bu.sum() + bl.sum())
        assert finite_data(H, c, C, bu, bl) == finite_data.py_func(H, c, C, bu, bl) == old
        lb, ub = bl[:NV], bu[:NV]
        x_old, x_py = x.copy(), x.copy()
        finite = clip_to_box(x, lb, ub)
        assert finite == clip_to_box.py_func(x_py, lb, ub) == math.isfinite(np.dot(np.ones(NV), x_old))
        if finite:
            np.minimum(np.maximum(x_old, lb, out=x_old), ub, out=x_old)
        _same(x, x_old)
        _same(x_py, x_old)
        m = m_in + m_eq
        u = bu[NV:]
        excess = np.r_[C @ x - u, u[m_in:] - (C @ x)[m_in:]]  # the former: both signs of the equalities
        old_violation = max(0.0, float(np.maximum.reduce(excess))) if m else 0.0
        violation = row_violation(C, u, m_eq, x)
        assert violation == row_violation.py_func(C, u, m_eq, x)
        assert violation == pytest.approx(old_violation, rel=1e-12, abs=1e-15) or (
            np.isinf(violation) and violation == old_violation)


def test_a_term_or_row_of_the_wrong_shape_raises():
    """The kernels check their shapes (no bounds checks in compiled code): a malformed term, row or box raises
    ValueError, as the NumPy assembly did."""
    qp = QP(3)
    bad_terms = [Objective.least_squares(np.ones((2, 4)), np.ones(2)),
                 Objective.least_squares(np.ones((2, 3)), np.ones(3)),
                 Objective.least_squares(np.ones((2, 3)), np.ones(2), rate=np.ones(1)),
                 Objective.diagonal(np.ones(2)), Objective.diagonal(np.ones(3), np.ones(4))]
    for term in bad_terms:
        task = Target(np.zeros(3))
        task.compute_qp_objective = lambda robot, term=term: term
        with pytest.raises(ValueError):
            qp.build(None, [task], [], 0.01)
    for con in (RowsOnly(), Box(np.zeros(2), np.ones(2))):
        if isinstance(con, RowsOnly):
            con.ineq = Rows(np.ones((1, 2)), np.ones(1))
        with pytest.raises(ValueError):
            qp.build(None, [Target(np.zeros(3))], [con], 0.01)


@np.errstate(invalid="ignore")  # comparisons with NaN, as intended
def test_intersect_box_is_the_former_maximum_and_minimum():
    rng = np.random.default_rng(36)
    for _ in range(200):
        lb, ub = rng.uniform(-1, 0.2, 5), rng.uniform(-0.2, 1, 5)
        lower, upper = rng.uniform(-1, 0.2, 5), rng.uniform(-0.2, 1, 5)
        for a in (lb, ub, lower, upper):
            if rng.uniform() < 0.2:
                a[int(rng.integers(0, 5))] = rng.choice([np.nan, np.inf, -np.inf])
        lo, hi = np.maximum(lb, lower), np.minimum(ub, upper)
        for kernel in (intersect_box, intersect_box.py_func):
            lb_, ub_ = lb.copy(), ub.copy()
            assert kernel(lb_, ub_, lower, upper) == bool(np.count_nonzero(lo > hi))
            _same(lb_, lo)
            _same(ub_, hi)
