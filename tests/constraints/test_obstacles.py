"""ObstacleConstraint: damper rows from the scene's distance Jacobians, the obstacle metric, validation."""

from __future__ import annotations

import numpy as np
import pytest

from wbc.analysis.penalties import motion_obstacle_weights, obstacle_potential_gradient
from wbc.constraints.obstacles import ObstacleConstraint
from wbc.errors import ConfigError
from wbc.obstacles import Obstacle, Scene

DT = 0.01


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


def test_metric_is_the_motion_based_obstacle_weight(robot, scene):
    con = ObstacleConstraint(scene, self_collision=False)
    robot.update(robot.q_home)
    step = np.random.default_rng(0).normal(size=robot.nv)
    con.observe(step)
    query = scene.query(robot.q_home)
    active = np.intersect1d(query.active, scene.obstacle_pairs)
    grad = obstacle_potential_gradient(query.distance[active], query.jacobian[active])
    np.testing.assert_allclose(con.compute_metric(robot, DT), motion_obstacle_weights(grad, step))
    assert con.minimum_distance(robot) == pytest.approx(query.distance[active].min())


def test_bad_distances_name_the_field(scene):
    with pytest.raises(ConfigError, match="stop_distance"):
        ObstacleConstraint(scene, influence_distance=0.05, stop_distance=0.1)
    with pytest.raises(ConfigError, match="cutoff"):
        ObstacleConstraint(scene, influence_distance=10.0)
    with pytest.raises(ConfigError, match="gain"):
        ObstacleConstraint(scene, gain=0.0)
