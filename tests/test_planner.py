"""The planner (method.md 14) on two short paths of the left hand near its home position: free, and down
toward the table of ``table_scene``; plan files and the planner's configuration."""

from __future__ import annotations

import json
from dataclasses import fields

import numpy as np
import pytest

from wbc.controller_config import ObstacleConfig
from wbc.errors import ConfigError
from wbc.ik import HandProblem
from wbc.paths import spline_path
from wbc.planner import PlannerConfig, load_plan, plan_path, repair_sequence, step_budget

CONFIG = PlannerConfig(random_starts=2, restart_every=5)
HOME_HAND = np.array([0.412, 0.196, 1.006])  # the left hand at home, m
# the waypoints' offsets from HOME_HAND, m
PATHS = {"free": [[0.0, 0.0, 0.0], [0.03, 0.03, 0.04], [0.06, 0.0, 0.08]],
         "table": [[0.0, 0.0, 0.0], [0.03, -0.02, -0.03], [0.06, 0.0, -0.06]]}


@pytest.fixture(scope="module")
def plans(robot, table_scene):
    """name -> (path, plan, scene): each path 1.2-1.4 s at 0.1 m/s; the table path with the table scene."""
    out = {}
    for name, offsets in PATHS.items():
        path = spline_path(HOME_HAND + np.array(offsets), speed=0.1, name=name)
        scene = table_scene if name == "table" else None
        out[name] = (path, plan_path(robot, "left", path, robot.q_home, scene, CONFIG), scene)
    return out


@pytest.mark.parametrize("name", PATHS)
def test_plan_holds_the_hand_on_the_path_within_the_joint_limits(robot, plans, name):
    path, plan, _ = plans[name]
    np.testing.assert_array_equal(plan.t, path.t)
    assert np.linalg.norm(plan.hand_position - path.position, axis=1).max() < 2e-3
    lim = robot.limits
    assert np.all((lim.q_min <= plan.q) & (plan.q <= lim.q_max))
    assert np.all(np.abs(plan.dq) <= lim.velocity)
    # the acceleration from the samples themselves, not from the planner's spline
    assert np.all(np.abs(np.gradient(plan.dq, plan.t, axis=0)) <= lim.acceleration)
    assert plan.info["max_velocity_ratio"] <= 1.0
    assert plan.info["max_acceleration_ratio"] <= 1.0


def test_plan_starts_and_ends_at_rest(plans):
    _, plan, _ = plans["free"]
    np.testing.assert_allclose(plan.dq[[0, -1]], 0.0, atol=1e-3)


def test_plan_keeps_the_stop_distance_from_the_table_and_itself(plans, table_scene):
    _, plan, _ = plans["table"]
    nearest = min(float(np.min(table_scene.pair_distances(q))) for q in plan.q)
    assert nearest >= ObstacleConfig().stop_distance
    # the knots keep the planner's clearance exactly; the smoothed samples between them within a few mm of it
    table = min(float(np.min(table_scene.pair_distances(q)[table_scene.obstacle_pairs])) for q in plan.q)
    assert table >= CONFIG.clearance - 5e-3
    assert plan.info["min_clearance_m"] == pytest.approx(nearest)


@pytest.mark.parametrize("name", [
    "free",
    pytest.param("table", marks=pytest.mark.xfail(strict=True, reason=(
        "measured S p05 0.61 against S* p05 0.82: the plan starts at S 0.61 and climbs to 0.83, while S* is "
        "0.82-0.87 on branches beyond the joints' reach from rest (method.md 14)"))),
])
def test_plan_similarity_comes_close_to_the_ceiling(plans, name):
    _, plan, _ = plans[name]
    assert np.percentile(plan.s_index, 5) >= np.percentile(plan.s_ceiling, 5) - 0.05


def test_plan_file_round_trips(plans, tmp_path):
    _, plan, _ = plans["free"]
    plan.save(tmp_path / "plan.json")
    back = load_plan(tmp_path / "plan.json")
    for f in fields(plan):
        a, b = getattr(plan, f.name), getattr(back, f.name)
        if isinstance(a, np.ndarray):
            np.testing.assert_array_equal(a, b, err_msg=f.name)
        else:
            assert a == b, f.name


@pytest.mark.parametrize(("edit", "fragment"), [
    (lambda d: d.pop("q"), "missing key(s) ['q']"),
    (lambda d: d.update(s_index=d["s_index"][:-1]), "s_index: shape"),
    (lambda d: d.update(hand_position=[row[:2] for row in d["hand_position"]]), "hand_position: shape"),
    (lambda d: d["dq"][3].__setitem__(2, float("nan")), "dq[3, 2] = nan: not finite"),
    (lambda d: d.update(t_ceiling="soon"), "t_ceiling: not an array"),
    (lambda d: d.update(planning_time_s="long"), "planning_time_s = 'long'"),
    (lambda d: d.update(info=[1]), "info = [1]"),
])
def test_malformed_plan_file_is_a_config_error_naming_the_key(plans, tmp_path, edit, fragment):
    data = plans["free"][1].to_json()
    edit(data)
    file = tmp_path / "plan.json"
    file.write_text(json.dumps(data))
    with pytest.raises(ConfigError) as exc:
        load_plan(file)
    assert str(file) in str(exc.value) and fragment in str(exc.value)


@pytest.mark.parametrize(("field", "value"), [
    ("knot_spacing", 0.0), ("min_knot_spacing", 0.5), ("velocity_share", 1.5), ("acceleration_share", 0.0),
    ("clearance", -0.01), ("limit_margin", float("nan")), ("random_starts", -1), ("keep", 0), ("tracks", 2.0),
])
def test_planner_config_rejects_values_out_of_range(field, value):
    with pytest.raises(ConfigError, match=f"^{field} = "):
        PlannerConfig(**{field: value})


def test_step_budget_ramps_from_and_to_rest():
    t = np.linspace(0.0, 1.0, 11)
    speed, accel = np.array([1.0, 2.0]), np.array([4.0, 4.0])
    budget = step_budget(t, speed, accel)
    h = 0.1
    np.testing.assert_allclose(budget[0], np.minimum(speed, accel * h / 2) * h)
    np.testing.assert_allclose(budget[-1], budget[0])
    np.testing.assert_allclose(budget[5], np.minimum(speed, accel * 0.45) * h)  # the middle step: the speed cap
    assert np.all(budget <= speed * h + 1e-12)


def test_repair_puts_every_step_within_reach_and_on_the_path(robot, plans):
    """A sequence with one knot moved 0.5 rad off (a jump no joint can make in a step) is repaired: every step
    within its reach, every knot's hand on the path."""
    path, plan, _ = plans["free"]
    problem = HandProblem(robot, "left", robot.q_home)
    knots = np.arange(0, path.t.size, 10)
    xs = plan.q[knots][:, problem.columns].copy()
    xs[len(knots) // 2] += 0.5
    budget = step_budget(path.t[knots], 0.6 * robot.limits.velocity[problem.columns],
                         0.3 * robot.limits.acceleration[problem.columns])
    repaired, left = repair_sequence(problem, path.position[knots], path.axis[knots], xs, budget)
    assert left == 0
    assert np.all(np.abs(np.diff(repaired, axis=0)) <= budget * (1 + 1e-6))
    for x, p in zip(repaired, path.position[knots], strict=True):
        assert np.linalg.norm(problem.evaluate(x).position - p) < 1e-4


def test_a_path_that_starts_moving_is_planned_moving(robot, tmp_path):
    """Samples of a hand already moving at t = 0 (a file's path): the plan starts moving with it, within the
    acceleration limits (a plan held at rest at its start would need a jump of acceleration there)."""
    from wbc.paths import load_path

    file = tmp_path / "moving.csv"
    file.write_text("t,x,y,z\n0,0.412,0.196,1.006\n0.5,0.43,0.21,1.03\n1.0,0.45,0.22,1.06\n")
    path = load_path(file)
    assert np.linalg.norm(path.velocity[0]) > 0.01
    plan = plan_path(robot, "left", path, robot.q_home, None, CONFIG)
    assert plan.info["max_acceleration_ratio"] <= 1.0
    assert np.linalg.norm(plan.dq[0]) > 0.0
