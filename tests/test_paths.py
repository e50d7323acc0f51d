"""Hand paths (wbc/paths.py): time scaling limits checked numerically on the samples, rounded corners, axes,
path files and their errors, the obstacle detour and the clearance and reachability checks."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from wbc.errors import ConfigError, InputError
from wbc.obstacles import Obstacle
from wbc.paths import (
    WORKSPACE,
    PathSamples,
    check_clearance,
    check_reachable,
    detour,
    load_path,
    polyline_path,
    random_path,
    save_path,
    spline_path,
)

WAYPOINTS = np.array([[0.40, 0.20, 1.00], [0.50, 0.25, 1.05], [0.45, 0.35, 1.10], [0.35, 0.30, 1.00]])
# Three 90-degree turns: forward, left, up, back.
TURNS = np.array([[0.35, 0.15, 1.0], [0.45, 0.15, 1.0], [0.45, 0.25, 1.0], [0.45, 0.25, 1.1], [0.35, 0.25, 1.1]])


def assert_time_scaling(p: PathSamples, waypoints: np.ndarray, speed: float, acceleration: float) -> None:
    """The limits of the module docstring, from the samples alone."""
    dt = p.dt
    assert np.allclose(np.diff(p.t), dt) and p.t[0] == 0.0
    assert np.allclose(p.position[[0, -1]], waypoints[[0, -1]], atol=1e-9)
    assert np.abs(p.velocity[[0, -1]]).max() < 1e-9  # from rest to rest
    speeds = np.linalg.norm(p.velocity, axis=1)
    assert speeds.max() <= speed * (1 + 1e-9)
    # the velocity is the derivative of the position: the step is the mean velocity (to |Δp̈|dt²/8)
    mean_velocity = 0.5 * (p.velocity[1:] + p.velocity[:-1])
    assert np.abs(np.diff(p.position, axis=0) / dt - mean_velocity).max() <= acceleration * dt / 2
    # tangential: the change of speed over a step is its mean tangential acceleration
    assert np.abs(np.diff(speeds) / dt).max() <= acceleration * (1 + 1e-6)
    moving = speeds > 1e-6
    tangent = p.velocity[moving] / speeds[moving, None]
    along = np.sum(p.acceleration[moving] * tangent, axis=1)
    assert np.abs(along).max() <= acceleration * (1 + 1e-6)
    centripetal = np.linalg.norm(p.acceleration[moving] - along[:, None] * tangent, axis=1)
    assert centripetal.max() <= acceleration * 1.01


@settings(max_examples=30, deadline=None)
@given(points=st.lists(st.tuples(st.floats(0.3, 0.5), st.floats(0.1, 0.3), st.floats(0.9, 1.1)),
                       min_size=2, max_size=5),
       speed=st.floats(0.05, 0.3), acceleration=st.floats(0.2, 1.0))
def test_spline_time_scaling_keeps_the_limits(points, speed, acceleration):
    waypoints = np.array(points)
    chords = np.diff(waypoints, axis=0)
    lengths = np.linalg.norm(chords, axis=1)
    assume(lengths.min() > 0.02)
    turns = np.sum(chords[1:] * chords[:-1], axis=1) / (lengths[1:] * lengths[:-1])
    assume(turns.size == 0 or turns.min() > -0.8)  # no near-reversal (its spline would have a cusp)
    p = spline_path(waypoints, speed=speed, acceleration=acceleration)
    assert_time_scaling(p, waypoints, speed, acceleration)
    # the spline passes every waypoint (within half a step of some sample)
    gaps = np.linalg.norm(p.position[None] - waypoints[:, None], axis=2).min(axis=1)
    assert gaps.max() <= speed * p.dt / 2 + 1e-9


@pytest.mark.parametrize("make", [lambda: spline_path(WAYPOINTS), lambda: polyline_path(WAYPOINTS, 0.02),
                                  lambda: spline_path(WAYPOINTS, speed=0.3, acceleration=0.3)])
def test_acceleration_is_the_derivative_of_the_velocity(make):
    p = make()
    mean_acceleration = 0.5 * (p.acceleration[1:] + p.acceleration[:-1])
    error = np.abs(np.diff(p.velocity, axis=0) / p.dt - mean_acceleration).max(axis=1)
    # exact but for the steps in which the acceleration jumps: the ends of the speed ramps, the arcs' ends
    assert np.count_nonzero(error > 1e-2) <= 2 + 2 * p.corners.size
    assert np.median(error) < 1e-4


def test_curvature_limits_the_speed():
    # a tight spline at a high cruise speed: the centripetal bound binds, the cruise speed is never reached
    p = spline_path(np.array([[0.4, 0.2, 1.0], [0.43, 0.23, 1.0], [0.4, 0.26, 1.0]]), speed=1.0, acceleration=0.2)
    assert_time_scaling(p, p.position[[0, -1]], 1.0, 0.2)
    speeds = np.linalg.norm(p.velocity, axis=1)
    assert speeds.max() < 0.5


def test_polyline_rounds_three_right_angle_turns():
    radius, speed = 0.02, 0.1
    p = polyline_path(TURNS, blend_radius=radius, speed=speed)
    assert_time_scaling(p, TURNS, speed, 0.5)
    assert p.corners.size == 3 and np.all(np.diff(p.corners) > 0)
    # the arc keeps the radius: its midpoint is r(1/cos 45° − 1) from the corner, the closest of any sample
    expected = radius * (math.sqrt(2.0) - 1.0)
    for k, t in enumerate(p.corners, start=1):
        # (``at`` interpolates linearly between samples: within |p̈|dt²/8)
        assert np.linalg.norm(p.at(t)[0] - TURNS[k]) == pytest.approx(expected, abs=0.5 * p.dt**2 / 8)
        closest = np.linalg.norm(p.position - TURNS[k], axis=1).min()
        assert expected - 1e-9 <= closest <= expected + speed * p.dt
    # the arcs are tangent to the segments: the direction of motion never jumps
    speeds = np.linalg.norm(p.velocity, axis=1)
    moving = speeds > 1e-6
    tangent = p.velocity[moving] / speeds[moving, None]
    turn = np.arccos(np.clip(np.sum(tangent[1:] * tangent[:-1], axis=1), -1.0, 1.0))
    assert turn.max() <= speed * p.dt / radius * 1.01
    # the default axis is the tangent
    assert np.allclose(np.abs(np.sum(p.axis[moving] * tangent, axis=1)), 1.0)


def test_blend_radius_that_does_not_fit_names_the_corner():
    with pytest.raises(InputError, match=r"blend_radius = 0.2: does not fit at corner 1 \(waypoints\[1\]"):
        polyline_path(TURNS, blend_radius=0.2)
    with pytest.raises(InputError, match=r"waypoints\[1\].*reverses"):
        polyline_path(np.array([[0.4, 0.2, 1.0], [0.5, 0.2, 1.0], [0.4, 0.2, 1.0]]))
    with pytest.raises(InputError, match=r"waypoints\[2\] = .*equals waypoints\[1\]"):
        spline_path(np.array([[0.4, 0.2, 1.0], [0.5, 0.2, 1.0], [0.5, 0.2, 1.0]]))


def test_axes_per_waypoint_are_interpolated_and_sign_continuous():
    axes = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [-2.0, 0.0, 0.0]])
    p = polyline_path(TURNS, axes=axes)
    assert np.allclose(np.linalg.norm(p.axis, axis=1), 1.0)
    assert np.sum(p.axis[1:] * p.axis[:-1], axis=1).min() > 0.99  # no sign flip between samples
    assert abs(p.axis[0] @ axes[0]) == pytest.approx(1.0)
    assert abs(p.axis[-1] @ axes[-1]) == pytest.approx(2.0)
    for k, t in enumerate(p.corners, start=1):  # an interior waypoint's axis sits at its arc's midpoint
        assert abs(p.at(t)[2] @ axes[k]) / np.linalg.norm(axes[k]) == pytest.approx(1.0, abs=1e-3)
    assert np.allclose(p.axis_rate, np.gradient(p.axis, p.dt, axis=0))
    axes[2] = 0.0
    with pytest.raises(InputError, match=r"axes\[2\] = \[0.0, 0.0, 0.0\]: a zero-length axis"):
        polyline_path(TURNS, axes=axes)
    with pytest.raises(InputError, match=r"axes: shape \(2, 3\)"):
        spline_path(WAYPOINTS, axes=axes[:2])


def test_at_interpolates_and_clamps():
    p = spline_path(WAYPOINTS)
    i = 37
    position, velocity, axis = p.at(p.t[i])
    assert np.allclose(position, p.position[i]) and np.allclose(velocity, p.velocity[i])
    assert np.allclose(axis, p.axis[i])
    middle = p.at(p.t[i] + p.dt / 2)[0]
    assert np.allclose(middle, 0.5 * (p.position[i] + p.position[i + 1]))
    position, velocity, axis = p.at(p.duration + 1.0)
    assert np.allclose(position, WAYPOINTS[-1]) and not velocity.any() and np.allclose(axis, p.axis[-1])
    assert np.allclose(p.at(-1.0)[0], WAYPOINTS[0])
    window = p.window(p.t[i], 0.05)
    assert window.shape == (5, 3) and np.allclose(window, p.axis[i + 1:i + 6])
    assert np.allclose(p.window(p.duration, 0.03), p.axis[-1])
    with pytest.raises(InputError, match="t = nan"):
        p.at(float("nan"))


# -- files ----------------------------------------------------------------------------------------------

@pytest.mark.parametrize("suffix", [".csv", ".json"])
def test_save_and_load_round_trip(tmp_path, suffix):
    p = polyline_path(TURNS, name="turns")
    file = tmp_path / f"turns{suffix}"
    save_path(p, file)
    q = load_path(file, dt=p.dt)
    assert q.name == "turns" and q.dt == p.dt
    assert np.array_equal(q.t, p.t)
    assert np.allclose(q.position, p.position, atol=1e-12)
    assert np.allclose(q.axis, p.axis, atol=1e-12)
    # velocities are the resampling spline's derivative: close to the time scaling's, not equal
    assert np.abs(q.velocity - p.velocity).max() < 5e-3


def test_load_resamples_dense_samples(tmp_path):
    # a circle of radius 5 cm at 1 rad/s, sampled at uneven times: velocity from the spline's derivative
    t = np.concatenate(([0.0], np.sort(np.random.default_rng(0).uniform(0.0, 3.0, 80)), [3.0]))
    circle = np.column_stack((0.4 + 0.05 * np.cos(t), 0.2 + 0.05 * np.sin(t), np.full_like(t, 1.0)))
    lines = ["t,x,y,z"] + [",".join(map(repr, row)) for row in np.column_stack((t, circle)).tolist()]
    file = tmp_path / "circle.csv"
    file.write_text("\n".join(lines) + "\n\n")
    p = load_path(file, dt=0.01)
    assert p.t.size == 301 and p.duration == pytest.approx(3.0)
    expected = 0.05 * np.column_stack((-np.sin(p.t), np.cos(p.t), np.zeros_like(p.t)))
    assert np.abs(p.velocity - expected)[5:-5].max() < 1e-4
    assert np.allclose(p.axis[5:-5], expected[5:-5] / 0.05, atol=1e-3)  # the tangent


def test_a_path_that_turns_back_keeps_the_axis_sign(tmp_path):
    # out along x and back: the tangent reverses, the axis (which has no sign) must not flip
    t = np.linspace(0.0, 2.0, 21)
    x = 0.4 + 0.05 * np.sin(np.pi * t)
    file = tmp_path / "back.json"
    file.write_text(json.dumps({"t": t.tolist(), "position": np.column_stack((x, 0.2 + 0 * t, 1 + 0 * t)).tolist()}))
    p = load_path(file)
    assert np.sum(p.velocity[1:] * p.velocity[:-1], axis=1).min() < 0.0  # the motion does turn back
    assert np.allclose(p.axis, p.axis[0]) and abs(p.axis[0][0]) == pytest.approx(1.0)
    assert np.abs(p.axis_rate).max() < 1e-9


def test_load_waypoint_json(tmp_path):
    file = tmp_path / "way.json"
    file.write_text(json.dumps({"waypoints": TURNS.tolist(), "speed": 0.08, "blend_radius": 0.03}))
    p, q = load_path(file), polyline_path(TURNS, blend_radius=0.03, speed=0.08)
    assert np.array_equal(p.position, q.position) and np.array_equal(p.corners, q.corners)
    file.write_text(json.dumps({"waypoints": TURNS.tolist()}))
    assert np.array_equal(load_path(file).position, spline_path(TURNS).position)


CSV_CASES = [
    ("", r"line 1: header ''"),
    ("x,y,z\n0,1,2,3\n", r"line 1: header 'x,y,z': expected exactly 't,x,y,z'"),
    ("t,x,y,z,ax\n", r"line 1: header 't,x,y,z,ax'"),
    ("t,x,y,z\n0,0,0,0\n0.1,0,0\n", r"line 3: 3 values '0.1,0,0', expected 4"),
    ("t,x,y,z\n0,0,0,0\n0.1,0,nan,0\n", r"line 3: y = 'nan': expected a finite number"),
    ("t,x,y,z\n0,0,0,0\n0.1,0,1e999,0\n", r"line 3: y = '1e999': expected a finite number"),
    ("t,x,y,z\n0,0,0,0\n0.1,zero,0,0\n", r"line 3: x = 'zero': expected a finite number"),
    ("t,x,y,z\n0,0,0,0\n0.2,0,0,1\n\n0.2,0,0,2\n", r"line 5: t = 0.2: not after line 3: t = 0.2"),
    ("t,x,y,z\n0.5,0,0,0\n1,0,0,1\n", r"line 2: t = 0.5: the first sample must be at t = 0"),
    ("t,x,y,z\n0,0,0,0\n", r"1 sample\(s\): a path needs at least 2"),
    ("t,x,y,z\n0,0,0,0\n1,0,0,0\n", r"the path never moves"),
    ("t,x,y,z,ax,ay,az\n0,0,0,0,1,0,0\n1,0,0,1,0,0,0\n", r"line 3: axis = \[0.0, 0.0, 0.0\]: a zero-length"),
]


@pytest.mark.parametrize(("text", "message"), CSV_CASES)
def test_malformed_csv_names_file_line_and_value(tmp_path, text, message):
    file = tmp_path / "bad.csv"
    file.write_text(text)
    with pytest.raises(ConfigError, match=re.escape(str(file)) + ": " + message):
        load_path(file)


JSON_CASES = [
    ("[1, 2]", r"top level = \[1, 2\]: expected a table"),
    ('{"t": [0, 1], "position": [[0, 0, 0], [0, 0, 1]], "speed": 1}', r"top level: unknown field\(s\) \['speed'\]"),
    ('{"t": [0, 1]}', r"missing field position"),
    ('{"t": [0, 1], "position": [[0, 0, 0], [0, 1]]}', r"position\[1\] = \[0, 1\]: expected 3 finite numbers"),
    ('{"t": [0, NaN], "position": [[0, 0, 0], [0, 0, 1]]}', r"t\[1\] = nan: expected a finite number"),
    ('{"t": [0, 1, 0.5], "position": [[0, 0, 0], [0, 0, 1], [0, 1, 1]]}', r"t\[2\] = 0.5: not after t\[1\] = 1.0"),
    ('{"t": [0, 1], "position": [[0, 0, 0]]}', r"position: 1 samples, expected 2"),
    ('{"t": 0, "position": [[0, 0, 0]]}', r"t = 0: expected a list of times"),
    ('{"t": [0, 1], "position": [[0, 0, 0], [0, 0, 1]], "axis": [[1, 0, 0], [0, 0, 0]]}',
     r"axis\[1\] = \[0.0, 0.0, 0.0\]: a zero-length axis"),
    ('{"waypoints": [[0, 0, 0], [0, 0, 1]], "speed": -1}', r"speed = -1: expected a finite number > 0"),
    ('{"waypoints": [[0, 0, 0], [0.1, 0, 0], [0.1, 0.1, 0]], "blend_radius": 0.5}',
     r"blend_radius = 0.5: does not fit at corner 1"),
    ('{"waypoints": [[0, 0, 0], [0, 0, 1]], "radius": 0.1}', r"top level: unknown field\(s\) \['radius'\]"),
    ('{"waypoints": [[0, 0, 0], [0, 0, 1]], "axes": [[1, 0, 0]]}', r"axes: shape \(1, 3\)"),
    ("{", r"not valid JSON"),
]


@pytest.mark.parametrize(("text", "message"), JSON_CASES)
def test_malformed_json_names_file_field_and_value(tmp_path, text, message):
    file = tmp_path / "bad.json"
    file.write_text(text)
    with pytest.raises(ConfigError, match=re.escape(str(file)) + ": " + message):
        load_path(file)


def test_unknown_path_file_type(tmp_path):
    with pytest.raises(ConfigError, match=r"unknown path file type '.toml'"):
        load_path(tmp_path / "path.toml")
    with pytest.raises(InputError, match=r"unknown path file type '.txt'"):
        save_path(spline_path(WAYPOINTS), tmp_path / "path.txt")


# -- obstacles ------------------------------------------------------------------------------------------

BLOCKED = np.array([[0.40, 0.30, 1.00], [0.40, 0.05, 1.00]])  # a straight line along −y


@pytest.mark.parametrize("shape", ["box", "capsule"])
def test_detour_bends_the_spline_around_a_blocking_obstacle(shape):
    size = np.array([0.05, 0.03, 0.04]) if shape == "box" else np.array([0.03, 0.05])
    obstacle = Obstacle("block", shape, np.array([0.41, 0.175, 1.0]), size)
    with pytest.raises(InputError, match=r"straight: sample \d+ .* from obstacle 'block'.*through an obstacle"):
        check_clearance(spline_path(BLOCKED, name="straight"), [obstacle], 0.05)
    waypoints = detour(BLOCKED, [obstacle], clearance=0.05)
    assert len(waypoints) > 2 and np.array_equal(waypoints[[0, -1]], BLOCKED)
    check_clearance(spline_path(waypoints), [obstacle], 0.05)
    check_clearance(polyline_path(BLOCKED), [], 0.05)  # no obstacle, nothing to keep clear of


@settings(max_examples=10, deadline=None)
@given(x=st.floats(0.36, 0.44), z=st.floats(0.96, 1.04), half=st.floats(0.01, 0.05))
def test_detour_keeps_the_clearance_of_any_box_on_the_line(x, z, half):
    obstacle = Obstacle("box", "box", np.array([x, 0.175, z]), np.array([half, 0.02, half]))
    check_clearance(spline_path(detour(BLOCKED, [obstacle], clearance=0.03)), [obstacle], 0.03)


def test_detour_fails_when_an_end_is_inside():
    obstacle = Obstacle("ball", "sphere", np.array([0.40, 0.05, 1.0]), np.array([0.02]))
    with pytest.raises(InputError, match=r"waypoints\[1\] = .* from obstacle 'ball'.*no detour"):
        detour(BLOCKED, [obstacle], clearance=0.03)


def test_check_clearance_names_the_first_sample_inside():
    centre, radius, clearance = np.array([0.40, 0.175, 1.03]), 0.02, 0.02
    path = spline_path(BLOCKED, name="line")
    distance = np.linalg.norm(path.position - centre, axis=1) - radius  # a sphere: the reference by hand
    first = int(np.flatnonzero(distance < clearance)[0])
    with pytest.raises(InputError, match=rf"line: sample {first} \(t = {path.t[first]:.3f} s"):
        check_clearance(path, [Obstacle("ball", "sphere", centre, np.array([radius]))], clearance)
    check_clearance(path, [Obstacle("ball", "sphere", centre, np.array([radius]))], 0.9 * distance.min())


# -- reachability ---------------------------------------------------------------------------------------

def test_check_reachable_returns_configurations_and_names_the_unreachable_sample(robot):
    near = spline_path(np.array([[0.41, 0.20, 1.00], [0.45, 0.22, 1.05]]))
    reach = check_reachable(near, robot, "left", stride=10)
    assert reach.index[0] == 0 and reach.index[-1] == near.t.size - 1
    frame = robot.hand_frame("left")
    for i, q in zip(reach.index, reach.q, strict=True):
        robot.update(q)
        assert np.linalg.norm(robot.position(frame) - near.position[i]) <= 1e-3
    far = spline_path(np.array([[0.41, 0.20, 1.00], [1.20, 0.20, 1.00]]), name="far")
    with pytest.raises(InputError, match=r"far: sample (\d+) \(t = [\d.]+ s, position .*best IK error") as info:
        check_reachable(far, robot, "left", stride=20)
    i = int(re.search(r"sample (\d+)", str(info.value)).group(1))
    assert i % 20 == 0 and 0.9 < far.position[i][0] < 1.2


def test_random_paths_are_deterministic_reachable_and_in_the_workspace(robot):
    p, reach = random_path(robot, "left", seed=3, n_waypoints=3)
    again, _ = random_path(robot, "left", seed=3, n_waypoints=3)
    assert np.array_equal(p.position, again.position)
    other, _ = random_path(robot, "right", seed=4, n_waypoints=3)
    assert not np.allclose(other.position[0], p.position[0])
    for path in (p, other):
        start = path.position[0] * np.array([1.0, 1.0 if path is p else -1.0, 1.0])
        assert np.all((np.array(WORKSPACE)[:, 0] <= start) & (start <= np.array(WORKSPACE)[:, 1]))
    assert np.all(other.position[:, 1] < 0.05) and np.all(p.position[:, 1] > -0.05)
    frame = robot.hand_frame("left")
    for i, q in zip(reach.index, reach.q, strict=True):
        robot.update(q)
        assert np.linalg.norm(robot.position(frame) - p.position[i]) <= 1e-3
    robot.update(robot.q_home)


def test_random_path_with_a_scene_keeps_the_clearance(robot, table_scene):
    p, reach = random_path(robot, "left", seed=0, n_waypoints=3, scene=table_scene, d_min=0.02)
    assert min(table_scene.pair_distances(q).min() for q in reach.q) >= 0.02
    assert reach.index[-1] == p.t.size - 1
    robot.update(robot.q_home)
