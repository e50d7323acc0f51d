"""Plan-then-track and the reactive tracker (wbc/tracking.py) on a short path of the left hand near home, on a
perfect plant and on the MuJoCo backend."""

from __future__ import annotations

import numpy as np
import pytest

from wbc.backends.mujoco_sim import MujocoBackend
from wbc.errors import InputError
from wbc.paths import check_reachable, polyline_path, spline_path
from wbc.planner import PlannerConfig, plan_path
from wbc.tracking import PathTracker, TrackingConfig, track

HOME_HAND = np.array([0.412, 0.196, 1.006])  # the left hand at home, m


@pytest.fixture(scope="module")
def planned(robot):
    """(path, plan): 1.4 s at 0.1 m/s up and forward from the hand's home position, planned without obstacles."""
    path = spline_path(HOME_HAND + np.array([[0.0, 0.0, 0.0], [0.03, 0.03, 0.04], [0.06, 0.0, 0.08]]), speed=0.1)
    return path, plan_path(robot, "left", path, robot.q_home, None, PlannerConfig(random_starts=2, restart_every=5))


def test_plan_then_track_follows_the_path_and_keeps_the_plans_similarity(robot, planned):
    path, plan = planned
    record = track(PathTracker(robot, "left", path, plan))
    m = record.metrics()
    assert m["tracking_p95_m"] < 2e-3 and m["tracking_max_m"] < 5e-3, m
    assert m["s_index_p05"] >= np.percentile(plan.s_index, 5) - 0.05, m
    assert m["qp_failures"] == 0 and m["braking_ticks"] == 0 and m["relaxed_ticks"] == 0
    assert record.t[-1] == pytest.approx(path.duration)


def test_reactive_tracker_runs_the_same_path_without_a_plan(robot, planned):
    path, _ = planned
    start = check_reachable(path, robot, "left", stride=path.t.size).q[0]
    tracker = PathTracker(robot, "left", path, q_start=start)
    assert tracker.mode == "reactive" and tracker.reference is None
    m = track(tracker).metrics()
    assert m["tracking_max_m"] < 5e-3 and m["qp_failures"] == 0, m


@pytest.mark.parametrize("feedforward", [True, False], ids=["servo-feedforward", "position-only"])
def test_plan_then_track_on_the_mujoco_backend(robot, planned, feedforward):
    """After 0.5 s of settling (gravity sag), with the servos taking the velocity too, the hand follows as on the
    perfect plant (1.0 mm p95 measured); position-only servos lag by kv/kp (20-38 ms) of the motion, 2.6 mm p95
    at 0.1 m/s, which the feedback closes only in part."""
    path, plan = planned
    tracker = PathTracker(robot, "left", path, plan)
    with MujocoBackend(robot, velocity_feedforward=feedforward) as backend:
        backend.place(plan.q[0])
        backend.enable()
        m = track(tracker, backend, settle=0.5).metrics()
    p95, worst = (2e-3, 5e-3) if feedforward else (4e-3, 6e-3)
    assert m["tracking_p95_m"] < p95 and m["tracking_max_m"] < worst, m
    assert m["qp_failures"] == 0 and m["braking_ticks"] == 0, m


def test_corner_similarity_is_measured_near_each_corner(robot):
    path = polyline_path(HOME_HAND + np.array([[0.0, 0.0, 0.0], [0.0, 0.04, 0.0], [0.0, 0.04, 0.04]]),
                         blend_radius=0.02)
    start = check_reachable(path, robot, "left", stride=path.t.size).q[0]
    record = track(PathTracker(robot, "left", path, q_start=start))
    m = record.metrics(path.corners)
    (corner,) = path.corners
    near = np.abs(record.t - corner) <= 0.15
    assert m["corner_s_min"] == pytest.approx(record.s_index[near].min())
    assert track(PathTracker(robot, "left", path, q_start=start)).metrics()["corner_s_min"] is None


def test_bad_tracker_inputs_name_the_field(robot, planned):
    path, plan = planned
    with pytest.raises(InputError, match="correction_share"):
        TrackingConfig(correction_share=2.0)
    with pytest.raises(InputError, match="preview"):
        TrackingConfig(preview=-1)
    with pytest.raises(InputError, match=r"plan\.side"):
        PathTracker(robot, "right", path, plan)
