"""ObstacleConstraint: damper rows from the scene's distance Jacobians, the obstacle metric, validation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from wbc.analysis.penalties import PenaltyParameters, motion_obstacle_weights, obstacle_potential_gradient
from wbc.constraints.obstacles import ObstacleConstraint, pair_levers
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
