"""ObstacleConstraint: damper rows from the scene's distance Jacobians, the obstacle metric, validation."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wbc.analysis.penalties import (
    PenaltyParameters,
    motion_obstacle_weights,
    motion_weights_from_gradient,
    obstacle_gradient,
    obstacle_potential_gradient,
)
from wbc.constraints.obstacles import RECOVERY_WEIGHT, ObstacleConstraint, damper_terms, pair_levers
from wbc.errors import ConfigError
from wbc.obstacles import Obstacle, load_obstacles
from wbc.scene import Scene

DT = 0.01
TABLE = Path(__file__).resolve().parents[2] / "scenarios" / "obstacles" / "table.toml"


@pytest.fixture(scope="module")
def scene(robot):
    robot.update(robot.q_home)
    p = robot.position(robot.hand_frame("left"))
    return Scene(robot, [Obstacle("ball", "sphere", p + np.array([0.0, 0.0, -0.09]), np.array([0.03]))])


def test_rows_are_the_damper_on_the_distance_jacobian(robot, scene):
    con = ObstacleConstraint(scene, influence_distance=0.1, stop_distance=0.02, gain=0.5, lag_margin=0.0,
                             deceleration=1e6, jerk=1e9)  # braking cap out of the way: the pure damper
    robot.update(robot.q_home)
    rows = con.compute_qp_inequalities(robot, DT)
    query = scene.query(robot.q_home)
    k = scene.pairs.index(("left_hand", "ball"))
    i = rows.labels.index("left_hand|ball")
    d = query.distance[k]
    assert 0.02 < d < 0.1
    np.testing.assert_allclose(rows.matrix[i], -query.jacobian[k])
    assert rows.vector[i] == pytest.approx(0.5 * DT * (d - 0.02) / (0.1 - 0.02))


def test_brake_cap_and_lag_margin_only_tighten(robot, scene):
    robot.update(robot.q_home)
    loose = ObstacleConstraint(scene, lag_margin=0.0, deceleration=1e6, jerk=1e9).compute_qp_inequalities(robot, DT)
    tight = ObstacleConstraint(scene).compute_qp_inequalities(robot, DT)
    common = [lab for lab in loose.labels if lab in tight.labels]
    assert common
    for lab in common:
        assert tight.vector[tight.labels.index(lab)] <= loose.vector[loose.labels.index(lab)] + 1e-15


@pytest.mark.parametrize("penalty", [PenaltyParameters(), PenaltyParameters(rho=3.0, d_min=0.01),
                                     PenaltyParameters(alpha=10.0, beta=2.0)])
def test_metric_is_the_motion_based_obstacle_weight(robot, scene, penalty):
    con = ObstacleConstraint(scene, self_collision=False, penalty=penalty)
    robot.update(robot.q_home)
    step = np.random.default_rng(0).normal(size=robot.nv)
    con.observe(step)
    query = scene.query(robot.q_home)
    active = np.intersect1d(query.active, scene.obstacle_pairs)
    grad = obstacle_potential_gradient(query.distance[active], query.jacobian[active], penalty.rho, penalty.alpha,
                                       penalty.beta, penalty.d_min)
    np.testing.assert_allclose(con.compute_metric(robot, DT), motion_obstacle_weights(grad, step), rtol=1e-12)
    assert con.minimum_distance(robot) == pytest.approx(query.distance[active].min())


def test_a_resting_joint_keeps_its_obstacle_weight_through_round_off_steps(robot, scene):
    """A step that lowers the potential drops each weighted joint's weight to 1 only when it is more than
    round-off (the smoother's ~1e-20 of a resting joint keeps the weight, as a zero step does)."""
    con = ObstacleConstraint(scene, self_collision=False)
    robot.update(robot.q_home)
    query = scene.query(robot.q_home)
    active = np.intersect1d(query.active, scene.obstacle_pairs)
    p = con.penalty
    grad = obstacle_potential_gradient(query.distance[active], query.jacobian[active], p.rho, p.alpha, p.beta,
                                       p.d_min)
    con.observe(np.zeros(robot.nv))
    at_rest = con.compute_metric(robot, DT).copy()
    weighted = at_rest > 1.0 + 1e-9
    assert weighted.any()
    lowering = -np.sign(grad)  # a step along it lowers the potential
    con.observe(1e-20 * lowering)
    np.testing.assert_array_equal(con.compute_metric(robot, DT), at_rest)
    con.observe(1e-3 * lowering)
    assert np.all(con.compute_metric(robot, DT)[weighted] == 1.0)


def docstring_rows(con: ObstacleConstraint, dist: np.ndarray, jac: np.ndarray, dt: float):
    """The module docstring's damper and brake cap written out directly (h = min(brake, damper) inside d_i,
    the brake outside; 0 below d_stop): the kept rows' mask and their h."""
    lim = con.scene.robot.limits
    d_stop, gap_i = con.d_s + con.lag_margin, con.d_i - con.d_s - con.lag_margin
    speed = np.abs(jac)
    a = np.minimum(speed @ (con.capacity_share * lim.acceleration), con.deceleration) * dt**2
    xi = np.minimum(np.sqrt(np.maximum(a, 1e-12) * gap_i), con.gain * dt)
    a_b = xi**2 / (2 * gap_i)
    gap = np.maximum(dist - d_stop, 0.0)
    B = 1 + a_b / (2 * con.jerk * dt**3)
    brake = 2 * gap / (B + np.sqrt(B**2 + 2 * gap / a_b))  # u²/(2a_b) + B·u = gap
    inside = dist < con.d_i
    h = np.where(inside, np.minimum(brake, xi * np.maximum(dist - d_stop, 0.0) / gap_i), brake)  # no approach
    keep = (h < speed @ (lim.velocity * dt)) & (inside | (h < con.max_approach_speed * dt))
    return keep, h


@pytest.mark.parametrize("params", [{}, {"lag_margin": 0.0, "gain": 3.0, "capacity_share": 1.0},
                                    {"influence_distance": 0.25, "stop_distance": 0.0, "gain": 0.05},
                                    {"deceleration": 1e-4, "max_approach_speed": 0.05, "jerk": 0.5},
                                    {"deceleration": 1e6, "jerk": 1e9, "gain": 3.0}])  # ξ·dt > max step
def test_rows_follow_the_docstring_inside_and_outside_the_influence_distance(robot, params):
    scene = Scene(robot, load_obstacles(TABLE))
    con = ObstacleConstraint(scene, **params)
    rng = np.random.default_rng(4)
    q, outside = robot.q_home.copy(), 0
    for _ in range(60):
        q = np.clip(q + 0.05 * rng.standard_normal(q.size), robot.limits.q_min, robot.limits.q_max)
        q[:3] = np.clip(q[:3], -0.2, 0.2)
        robot.update(q)
        rows = con.compute_qp_inequalities(robot, DT)
        query = scene.query(q)
        keep, h = docstring_rows(con, query.active_distance, query.active_jacobian, DT)
        labels = [f"{a}|{b}" for a, b in (scene.pairs[k] for k in query.active[keep])]
        assert (rows.labels if rows else ()) == tuple(labels)
        if rows:
            np.testing.assert_allclose(rows.vector, h[keep], rtol=1e-12, atol=1e-18)
            np.testing.assert_array_equal(rows.matrix, -query.active_jacobian[keep])
            outside += int(np.count_nonzero(query.active_distance[keep] >= con.d_i))
    assert outside > 0  # the brake-only rows were exercised


def test_bad_distances_name_the_field(scene):
    with pytest.raises(ConfigError, match="stop_distance"):
        ObstacleConstraint(scene, influence_distance=0.05, stop_distance=0.1)
    with pytest.raises(ConfigError, match="cutoff"):
        ObstacleConstraint(scene, influence_distance=10.0)
    with pytest.raises(ConfigError, match="gain"):
        ObstacleConstraint(scene, gain=0.0)


def test_pairs_inside_the_stop_distance_get_a_recovery_cost_not_a_row(robot):
    """Below d_s a pair's row asks for no approach (h = 0) and its recovery is the cost of the module docstring:
    minimised alone, the cost moves the pair apart at the damper's rate."""
    scene = Scene(robot, load_obstacles(TABLE))
    con = ObstacleConstraint(scene)
    rng = np.random.default_rng(9)
    seen = 0
    for _ in range(400):
        q = np.clip(robot.q_home + 0.4 * rng.standard_normal(robot.nv), robot.limits.q_min, robot.limits.q_max)
        q[:3] = 0.0
        robot.update(q)
        query = scene.query(q)
        inside = query.active_distance < con.d_s
        term = con.compute_qp_objective(robot, DT)
        if not inside.any():
            assert term is None
            continue
        seen += 1
        rows = con.compute_qp_inequalities(robot, DT)
        labels = [f"{a}|{b}" for a, b in (scene.pairs[k] for k in query.active[inside])]
        for label in labels:
            if rows is not None and label in rows.labels:
                assert rows.vector[rows.labels.index(label)] == 0.0
        jac = query.active_jacobian[inside]
        gap_i = con.d_i - con.d_s - con.lag_margin
        a = np.minimum(np.abs(jac) @ (con.capacity_share * robot.limits.acceleration), con.deceleration) * DT**2
        rate = np.sqrt(np.maximum(a, 1e-12) * gap_i) / gap_i
        np.testing.assert_allclose(term.A, 1e3 * jac, rtol=1e-12)
        np.testing.assert_allclose(term.r, -1e3 * (con.d_s - query.active_distance[inside]) * rate, rtol=1e-12)
        step = np.linalg.lstsq(term.A, -term.r, rcond=None)[0]
        assert np.all(jac @ step > 0)  # every pair inside separates
    assert seen > 5


def test_the_cheap_stop_test_never_clears_a_stop_that_could_reach_past_the_cutoff(robot):
    """A pair beyond the scene's cutoff is not in the query: the box clears it only if its levers (``pair_levers``)
    cannot bring it from the cutoff to within d_s."""
    far = Obstacle("far_ball", "sphere", np.array([1.5, 0.0, 1.0]), np.array([0.05]))
    con = ObstacleConstraint(Scene(robot, [far], self_collision=False), self_collision=False)
    robot.update(robot.q_home)
    assert con.distances(robot).active.size == 0
    small = np.full(robot.nv, 1e-4)
    assert con.stop_pairs(robot, -small, small).size == 0
    big = np.zeros(robot.nv)
    lever = pair_levers(con.scene)[:, 3].max()
    big[3] = (con.scene.cutoff - con.d_s) / lever  # one hip joint, far enough to cross the cutoff
    assert con.stop_pairs(robot, -big, big).size > 0


def former_terms(con: ObstacleConstraint, active, dist, jac, dt: float, last_step):
    """The former NumPy hooks (before ``damper_terms``) on a query's rows active (K,), dist (K,), jac (K, nv):
    (rows as (G, h, pairs) or None, recovery as (A, r) or None, metric o or None)."""
    mine = con._selected[active]
    active, dist, jac = active[mine], dist[mine], jac[mine]
    if dist.size == 0:
        return None, None, None
    gap_i = con.d_i - con.d_s - con.lag_margin
    inv_gap, d_stop, d_i0 = np.array(1.0 / gap_i), np.array(con.d_s + con.lag_margin), np.array(con.d_i)
    a_v_dt = np.stack((con._a_max * (con.capacity_share * dt * dt), con._v_max * dt), axis=1)
    xi_cap = min(math.sqrt(max(con.deceleration * dt * dt, 1e-12) * gap_i), con.gain * dt)
    w_cap, jerk_eighth = np.array(xi_cap * xi_cap / gap_i), np.array(0.125 / (con.jerk * dt**3))
    max_step, zero = np.array(con.max_approach_speed * dt), np.array(0.0)
    cap_every_row = bool((d_i0 - d_stop) * np.sqrt(w_cap * inv_gap) < max_step)

    def brake_share(a):
        np.maximum(a, np.array(1e-12), out=a)
        np.minimum(a, w_cap, out=a)
        return a

    a_fastest = np.abs(jac).dot(a_v_dt)
    w = brake_share(a_fastest[:, 0])
    g = dist - d_stop
    damper = w * inv_gap
    np.sqrt(damper, out=damper)
    damper *= np.maximum(g, zero)
    np.maximum(g, zero, out=g)
    half_b = w * jerk_eighth
    half_b += np.array(0.5)
    root = g / w
    np.sqrt(root, out=root)
    np.hypot(half_b, root, out=root)
    root += half_b
    h = np.minimum(np.divide(g, root, out=root), damper)
    fastest = a_fastest[:, 1]
    if cap_every_row:
        np.minimum(fastest, max_step, out=fastest)
        keep = (h < fastest).nonzero()[0]
    else:
        keep = ((h < fastest) & ((dist < d_i0) | (h < max_step))).nonzero()[0]
    rows = (-jac.take(keep, axis=0), h.take(keep), active.take(keep)) if keep.size else None
    inside = dist < con.d_s
    recovery = None
    if inside.any():
        rate = np.sqrt(brake_share(np.abs(jac[inside]).dot(a_v_dt[:, 0])) * inv_gap)
        root_w = math.sqrt(RECOVERY_WEIGHT)
        recovery = (root_w * jac[inside], -root_w * (con.d_s - dist[inside]) * rate)
    metric = None
    if con.weighting:
        p = con.penalty
        grad = obstacle_gradient(dist, jac, p.rho, p.alpha, p.beta, p.d_min, np.empty(jac.shape[1]))
        moving = last_step is not None
        metric = motion_weights_from_gradient(grad, last_step if moving else grad, moving, np.empty(jac.shape[1]))
    return rows, recovery, metric


def close(a: np.ndarray, b: np.ndarray) -> None:
    """Within 1e-12 relative to max(|x|, 1e-12): the sums' order may differ; NaN where the former has NaN."""
    np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
    np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-24)


def assert_terms_equal(con: ObstacleConstraint, robot, dt: float, former) -> None:
    rows, recovery, metric = former
    ours = con.compute_qp_inequalities(robot, dt)
    assert (ours is None) == (rows is None)
    if rows is not None:
        np.testing.assert_array_equal(ours.matrix, rows[0])
        close(ours.vector, rows[1])
        assert ours.labels == tuple(f"{a}|{b}" for a, b in (con.scene.pairs[k] for k in rows[2]))
    term = con.compute_qp_objective(robot, dt)
    assert (term is None) == (recovery is None)
    if recovery is not None:
        np.testing.assert_array_equal(term.A, recovery[0])
        close(term.r, recovery[1])
    weights = con.compute_metric(robot, dt)
    assert (weights is None) == (metric is None)
    if metric is not None:
        close(weights, metric)


@pytest.mark.parametrize("params", [{}, {"self_collision": False, "weighting": False},
                                    {"deceleration": 1e6, "jerk": 1e9, "gain": 3.0},  # ξ·dt > max step
                                    {"influence_distance": 0.25, "stop_distance": 0.0, "gain": 0.05}])
def test_the_hooks_are_the_former_numpy_code(robot, params):
    """Along random walks by the table (pairs outside and inside d_i, below d_s), with and without an observed
    step: the rows, the recovery cost and the metric of the fused kernel are the former NumPy code's (rows and
    labels identical, values within 1e-12)."""
    scene = Scene(robot, load_obstacles(TABLE))
    con = ObstacleConstraint(scene, **params)
    rng = np.random.default_rng(12)
    q, seen = robot.q_home.copy(), {"rows": 0, "recovery": 0}
    for i in range(120):
        scale = 0.4 if i % 20 == 0 else 0.05
        q = np.clip(q + scale * rng.standard_normal(q.size), robot.limits.q_min, robot.limits.q_max)
        q[:3] = np.clip(q[:3], -0.2, 0.2)
        robot.update(q)
        if i % 3:
            con.observe(rng.choice([0.0, 1e-20, 1e-3], robot.nv) * rng.choice([-1.0, 1.0], robot.nv))
        query = scene.query(q)
        former = former_terms(con, query.active, query.active_distance, query.active_jacobian, DT, con._last_step)
        assert_terms_equal(con, robot, DT, former)
        assert_terms_equal(con, robot, DT, former)  # asked again (a fallback solve): the same
        seen["rows"] += former[0] is not None
        seen["recovery"] += former[1] is not None
    assert seen["rows"] > 20 and seen["recovery"] > 0


@settings(max_examples=150, deadline=None)
@given(st.integers(0, 2**32 - 1), st.booleans(), st.sampled_from([{}, {"deceleration": 1e6, "jerk": 1e9,
                                                                       "gain": 3.0}]))
def test_the_damper_kernel_is_its_python_code_and_the_former_numpy_code(scene, seed, observed, params):
    """On synthetic query rows (distances below d_s, between d_stop and d_i, beyond it, NaN and infinite;
    Jacobians with zero, tiny, NaN and infinite entries; a constraint without the self-collision pairs),
    ``damper_terms`` compiled equals its Python code to the last bits and the former NumPy code within 1e-12."""
    rng = np.random.default_rng(seed)
    con = ObstacleConstraint(scene, self_collision=bool(rng.integers(2)), **params)
    P, nv = len(scene.pairs), scene.robot.nv
    active = np.sort(rng.choice(P, rng.integers(0, P + 1), replace=False))
    K = active.size
    dist = rng.choice([-0.01, 0.0, 0.01, 0.03, 0.06, 0.12, 0.25, np.nan, np.inf], K) * rng.uniform(0.5, 1.5, K)
    jac = rng.normal(size=(K, nv)) * rng.choice([0.0, 1e-9, 1.0, 1.0, 1.0], (K, nv))
    jac[rng.random((K, nv)) < 0.01] = rng.choice([np.nan, np.inf])
    jac[rng.random(K) < 0.1] = 0.0  # a pair no joint moves
    step = rng.choice([-1.0, 1.0], nv) * rng.choice([0.0, 1e-20, 1e-3], nv) if observed else None
    con._set_dt(DT)
    p = con.penalty

    def run(kernel):
        buffers = [np.full(P, np.nan), np.full((P, nv), np.nan), np.full(P, -1, dtype=np.int64),
                   np.full((P, nv), np.nan), np.full(P, np.nan), np.full((P, nv), np.nan), np.full(P, np.nan),
                   np.full(nv, np.nan), np.full(nv, np.nan)]
        counts = kernel(active, dist, jac, con._selected, con._every_pair, con._a_share, con._v_step,
                        con._inv_gap, con._d_stop, con.d_i, con.d_s, con._w_cap, con._jerk_eighth, con._max_step,
                        True, p.rho, p.alpha, p.beta, p.d_min, step if observed else np.zeros(nv), observed,
                        *buffers)
        m, k, mine = counts
        _, _, pairs, G, h, A, r, _, weight = buffers
        return (G[:m], h[:m], pairs[:m]), (A[:k], r[:k]), weight if mine else None

    with np.errstate(all="ignore"):  # NumPy scalars warn on inf − inf and the like, compiled code does not
        ours, python = run(damper_terms), run(damper_terms.py_func)
        former = former_terms(con, active, dist, jac, DT, step)
    for a, b in zip((*ours[0], *ours[1]), (*python[0], *python[1]), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-15, atol=0)  # LLVM may fuse multiply-adds
    if ours[2] is not None:
        np.testing.assert_allclose(ours[2], python[2], rtol=1e-14, atol=0)
    rows, recovery, metric = former
    if rows is None:
        assert ours[0][1].size == 0
    else:
        np.testing.assert_array_equal(ours[0][0], rows[0])
        close(ours[0][1], rows[1])
        np.testing.assert_array_equal(ours[0][2], rows[2])
    if recovery is None:
        assert ours[1][1].size == 0
    else:
        np.testing.assert_array_equal(ours[1][0], recovery[0])
        close(ours[1][1], recovery[1])
    assert (ours[2] is None) == (metric is None)
    if metric is not None:
        close(ours[2], metric)
