"""Controller invariants with a perfect plant (q_next = command.q): limits, non-holonomy, obstacles, failures,
convergence, the dual-arm hold, config loading and deterministic reset."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.conftest import random_q
from wbc.controller import Controller
from wbc.controller_config import ControllerConfig, standard_constraints
from wbc.differential_drive import base_speed_limits, lateral_row, wheel_speeds
from wbc.errors import ConfigError
from wbc.robot import RobotModel
from wbc.scene import Scene
from wbc.state import RobotState
from wbc.tasks import FrameTask, PostureTask, RelativeFrameTask

DT = 0.01
TOL = 1e-9


def rollout(ctl: Controller, q0: np.ndarray, ticks: int, on_tick=None) -> list:
    """Run ``ticks`` ticks from rest at q0 with a perfect plant; returns the commands."""
    q, dq, out = q0.copy(), np.zeros_like(q0), []
    for k in range(ticks):
        if on_tick is not None:
            on_tick(k)
        cmd = ctl.tick(RobotState(t=k * DT, q=q, dq=dq))
        out.append(cmd)
        q, dq = cmd.q, cmd.dq
    return out


def smoother_velocity(robot: RobotModel, cmd) -> np.ndarray:
    """[forward speed, yaw rate, joint velocities] of a command: the coordinates Ruckig limits."""
    yaw = cmd.q[2]
    forward = np.cos(yaw) * cmd.dq[0] + np.sin(yaw) * cmd.dq[1]
    return np.r_[forward, cmd.dq[2], cmd.dq[3:]]


def hand_tasks(robot: RobotModel, gain: float = 0.05):
    left = FrameTask(robot, "left", position_weight=100.0, orientation_weight=0.0, gain=gain)
    right = FrameTask(robot, "right", position_weight=100.0, orientation_weight=0.0, gain=gain)
    posture = PostureTask(robot, weight=1e-2, gain=gain)
    left.set_target_from_configuration(robot)
    right.set_target_from_configuration(robot)
    return left, right, posture


def check_invariants(robot: RobotModel, q0: np.ndarray, commands: list, scene=None, d_stop=None) -> None:
    lim = robot.limits
    # the base's forward and yaw limits scaled as the controller scales them to keep the wheels in theirs
    v_max = np.r_[base_speed_limits(lim.velocity[0], lim.velocity[2], robot.description.base), lim.velocity[3:]]
    a_max = np.r_[lim.acceleration[0], lim.acceleration[2], lim.acceleration[3:]]
    lo, hi = np.minimum(lim.q_min, q0), np.maximum(lim.q_max, q0)
    prev = np.zeros(a_max.size)
    d0 = None if scene is None else _min_distance(scene, q0)
    for k, cmd in enumerate(commands):
        assert np.all(np.isfinite(cmd.q)) and np.all(np.isfinite(cmd.dq))
        assert np.all(cmd.q >= lo - TOL) and np.all(cmd.q <= hi + TOL), "a position limit was crossed"
        v = smoother_velocity(robot, cmd)
        assert np.all(np.abs(v) <= v_max + 1e-9), "a velocity limit was exceeded"
        bad = np.flatnonzero(np.abs(v - prev) > a_max * DT + 1e-9)
        assert bad.size == 0, f"tick {k}: acceleration limit exceeded at smoother DoF {bad}: {cmd.diagnostics}"
        prev = v
        assert abs(lateral_row(cmd.q[2]) @ cmd.dq[:3]) <= 1e-12, "the base moved sideways"
        np.testing.assert_allclose(cmd.wheel_speeds, wheel_speeds(v[0], v[1], robot.description.base), atol=1e-12)
        assert np.all(np.abs(cmd.wheel_speeds) <= robot.description.base.max_wheel_speed + 1e-6)
        if scene is not None and d0 >= d_stop:
            d = _min_distance(scene, cmd.q)
            assert d >= d_stop - 1e-4, f"tick {k}: distance {d} below the stop distance, {cmd.diagnostics}"


def _min_distance(scene: Scene, q: np.ndarray) -> float:
    query = scene.query(q)
    return float(query.distance[query.active].min()) if query.active.size else np.inf


target_kinds = st.sampled_from(["reachable", "unreachable", "far", "nan"])


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**31 - 1), kind=target_kinds, outside=st.booleans())
def test_invariants_hold_from_random_starts_and_targets(robot, seed, kind, outside):
    rng = np.random.default_rng(seed)
    q0 = random_q(robot, rng, margin=0.05)
    if outside:  # start beyond a limit: the QP must stay feasible and move back
        j = rng.integers(3, robot.nv)
        q0[j] = robot.limits.q_max[j] + 0.05 if rng.random() < 0.5 else robot.limits.q_min[j] - 0.05
    robot.update(q0)
    left, right, posture = hand_tasks(robot)
    p = robot.position(robot.hand_frame("left"))
    offset = {"reachable": rng.uniform(-0.1, 0.1, 3), "unreachable": rng.uniform(-1, 1, 3) * 2.0,
              "far": np.array([1e3, -1e3, 1e3]), "nan": np.zeros(3)}[kind]
    left.set_target(p + offset)
    ctl = Controller(robot, [left, right, posture], standard_constraints(robot), dt=DT)

    def poison(k):
        if kind == "nan" and k == 10:  # a NaN target mid-run: the set_target guard or the tick must catch it
            left.p_world_target = np.full(3, np.nan)

    commands = rollout(ctl, q0, 60, poison)
    check_invariants(robot, q0, commands)
    if outside:
        back = np.clip(commands[-1].q[j], robot.limits.q_min[j], robot.limits.q_max[j])
        assert abs(commands[-1].q[j] - back) < abs(q0[j] - np.clip(q0[j], robot.limits.q_min[j],
                                                                    robot.limits.q_max[j]))
    if kind == "nan":
        assert any(c.braking for c in commands[10:]) and ctl.failures > 0
        assert all("error" in c.diagnostics for c in commands[10:] if c.braking)


def _push_through_table(robot, table_scene, seed):
    """The left hand's target 0.4 m below its start, through the table: the dampers must hold d_s."""
    rng = np.random.default_rng(seed)
    q0 = robot.q_home.copy()
    q0[3:] += rng.uniform(-0.1, 0.1, robot.nv - 3)
    robot.update(q0)
    left, right, posture = hand_tasks(robot)
    p = robot.position(robot.hand_frame("left"))
    left.set_target(p + np.array([rng.uniform(0.0, 0.2), rng.uniform(-0.1, 0.1), -0.4]))  # through the table
    config = ControllerConfig(dt=DT)
    ctl = Controller(robot, [left, right, posture], standard_constraints(robot, config, table_scene), config=config)
    commands = rollout(ctl, q0, 150)
    check_invariants(robot, q0, commands, table_scene, config.obstacles.stop_distance)
    assert all(not c.braking for c in commands)


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**31 - 1))
def test_obstacle_distance_stays_above_stop_distance(robot, table_scene, seed):
    _push_through_table(robot, table_scene, seed)


def test_self_collision_pair_with_little_braking_authority_holds_the_stop_distance(robot, table_scene):
    """Seed 430: the torso nears the table while the left hand folds towards its own upper arm, a pair the whole
    acceleration box brakes at only ~0.4 m/s². The rows count on what the box delivers along ∂d/∂q and the brake
    cap meets the damper at d_i, so the closest pair stays ~24 mm apart (18.5 mm, below the 20 mm stop distance,
    when every row assumed 0.5 m/s² and the cap stepped down by ~30 % at d_i)."""
    _push_through_table(robot, table_scene, 430)


def test_reachable_target_is_reached(robot):
    q0 = robot.q_home.copy()
    robot.update(q0)
    left, right, posture = hand_tasks(robot, gain=0.05)
    goal = robot.position(left.frame) + np.array([0.08, 0.05, 0.06])
    left.set_target(goal)
    ctl = Controller(robot, [left, right, posture], standard_constraints(robot), dt=DT)
    commands = rollout(ctl, q0, 250)
    robot.update(commands[-1].q)
    assert np.linalg.norm(robot.position(left.frame) - goal) < 1e-3
    check_invariants(robot, q0, commands)


def test_far_target_drives_the_base_at_its_forward_limit(robot):
    """A target 5 m ahead: the base's forward speed reaches the bound check_invariants holds it to, so that bound is
    the controller's own (a looser one would be reached by nobody, a tighter one exceeded)."""
    q0 = robot.q_home.copy()
    robot.update(q0)
    left, right, posture = hand_tasks(robot)
    right.weight = np.zeros(6)
    left.set_target(robot.position(left.frame) + np.array([5.0, 0.0, 0.0]))
    ctl = Controller(robot, [left, right, posture], standard_constraints(robot), dt=DT)
    commands = rollout(ctl, q0, 150)
    check_invariants(robot, q0, commands)
    lim = robot.limits
    bound = base_speed_limits(lim.velocity[0], lim.velocity[2], robot.description.base)[0]
    assert max(smoother_velocity(robot, cmd)[0] for cmd in commands) == pytest.approx(bound, rel=1e-9)


def test_dual_arm_hold_keeps_relative_pose(robot):
    q0 = robot.q_home.copy()
    q0[robot.indices(["left_elbow_pitch", "right_elbow_pitch"])] = -0.9
    q0[robot.indices(["left_shoulder_pitch", "right_shoulder_pitch"])] = -0.6
    robot.update(q0)
    left, _, posture = hand_tasks(robot)
    hold = RelativeFrameTask(robot, position_weight=1e3, orientation_weight=10.0, gain=0.2)
    hold.set_target_from_configuration(robot)
    T0 = robot.placement(hold.root).actInv(robot.placement(hold.frame))
    start = robot.position(left.frame)
    goal = start + np.array([0.0, 0.0, 0.2])
    ctl = Controller(robot, [left, hold, posture], standard_constraints(robot), dt=DT)

    def move(k):  # the left hand's target slides 0.2 m up over 2 s
        left.set_target(start + (goal - start) * min(1.0, k / 200))

    drift = []
    q = q0.copy()
    dq = np.zeros_like(q)
    for k in range(300):
        move(k)
        cmd = ctl.tick(RobotState(t=k * DT, q=q, dq=dq))
        q, dq = cmd.q, cmd.dq
        robot.update(q)
        T = robot.placement(hold.root).actInv(robot.placement(hold.frame))
        drift.append(np.linalg.norm(T.translation - T0.translation))
    assert np.linalg.norm(robot.position(left.frame) - goal) < 0.01
    assert max(drift) < 2e-3


def test_tasks_and_weights_change_between_ticks(robot):
    q0 = robot.q_home.copy()
    robot.update(q0)
    left, right, posture = hand_tasks(robot)
    goal = robot.position(left.frame) + np.array([0.05, 0.0, 0.0])
    left.set_target(goal)
    ctl = Controller(robot, [left, posture], standard_constraints(robot), config=ControllerConfig(dt=DT,
                                                                                                 diagnostics_every=1))
    rollout(ctl, q0, 20)
    left.weight = np.zeros(6)  # switch the left hand off ...
    ctl.tasks.append(right)  # ... and the right hand on
    commands = rollout(ctl, q0, 20)
    assert all(not c.braking for c in commands)
    assert set(commands[0].diagnostics["task_errors"]) == {left.name, posture.name, right.name}


def test_reset_reruns_deterministically(robot):
    q0 = robot.q_home.copy()
    robot.update(q0)
    left, right, posture = hand_tasks(robot)
    left.set_target(robot.position(left.frame) + np.array([0.1, 0.0, 0.05]))
    ctl = Controller(robot, [left, right, posture], standard_constraints(robot), dt=DT)
    first = rollout(ctl, q0, 40)
    ctl.reset()
    second = rollout(ctl, q0, 40)
    for a, b in zip(first, second, strict=True):
        np.testing.assert_array_equal(a.q, b.q)
        np.testing.assert_array_equal(a.wheel_speeds, b.wheel_speeds)


def test_bad_state_and_failing_task_brake_without_raising(robot):
    robot.update(robot.q_home)
    left, right, posture = hand_tasks(robot)
    ctl = Controller(robot, [left, right, posture], standard_constraints(robot), dt=DT)
    q = robot.q_home.copy()
    bad = q.copy()
    bad[5] = np.nan
    cmd = ctl.tick(RobotState(t=0.0, q=bad, dq=np.zeros_like(q)))
    assert cmd.braking and "braking" in cmd.diagnostics["flags"] and ctl.failures == 1
    assert np.all(np.isfinite(cmd.q))

    class Broken(PostureTask):
        def compute_qp_objective(self, robot):
            raise RuntimeError("boom")

    ctl.tasks.append(Broken(robot))
    cmd = ctl.tick(RobotState(t=0.0, q=q, dq=np.zeros_like(q)))
    assert cmd.braking and "boom" in cmd.diagnostics["error"] and ctl.failures == 2
    ctl.tasks.pop()
    cmd = ctl.tick(RobotState(t=0.0, q=q, dq=np.zeros_like(q)))
    assert not cmd.braking


def test_command_fields_hold_what_they_name(robot):
    """The command is built positionally: each field carries its own quantity, on normal and braking ticks. On a
    perfect plant q is the integral of dq (the trapezoid of a jerk-bounded velocity, error <= jerk·dt³/12)."""
    q0 = robot.q_home.copy()  # all zeros, as dq at rest is: a base pose of its own tells them apart
    q0[:3] = (0.3, -0.2, 0.4)
    robot.update(q0)
    left, right, posture = hand_tasks(robot, gain=0.2)
    left.set_target(robot.position(left.frame) + np.array([0.4, 0.1, 0.05]))  # the base and the joints move
    ctl = Controller(robot, [left, right, posture], standard_constraints(robot), dt=DT)
    # 1e-7: the base's x and y integrate along the heading at the step's midpoint
    atol = robot.limits.jerk * DT**3 / 12 * (1 + 1e-9) + np.r_[1e-7, 1e-7, np.zeros(robot.nv - 2)]

    def check_step(prev_q, prev_dq, cmd, rows=slice(None)):
        step = cmd.q - prev_q - 0.5 * DT * (prev_dq + cmd.dq)
        assert np.all(np.abs(step[rows]) <= atol[rows]), f"q is not the integral of dq: {step}"

    commands = rollout(ctl, q0, 30)
    check_invariants(robot, q0, commands)  # the wheel speeds are dq's base twist's
    prev_q, prev_dq = q0, np.zeros(robot.nv)
    for k, cmd in enumerate(commands):
        assert cmd.t == pytest.approx(k * DT + DT) and cmd.braking is False
        check_step(prev_q, prev_dq, cmd)
        prev_q, prev_dq = cmd.q, cmd.dq
    forward = smoother_velocity(robot, commands[-1])[0]
    assert forward > 0.05 and np.abs(commands[-1].dq[3:]).max() > 0.5  # not a rest where q and dq cannot differ

    class Broken(PostureTask):
        def compute_qp_objective(self, robot):
            raise RuntimeError("boom")

    ctl.tasks.append(Broken(robot))  # a failed solve on a good state: brakes from the measured q
    brake = ctl.tick(RobotState(t=1.0, q=prev_q, dq=prev_dq))
    assert brake.t == 1.0 + DT and brake.braking is True
    check_step(prev_q, prev_dq, brake)
    v = smoother_velocity(robot, brake)
    np.testing.assert_allclose(brake.wheel_speeds, wheel_speeds(v[0], v[1], robot.description.base), atol=1e-12)
    ctl.tasks.pop()
    bad = ctl.tick(RobotState(t=2.0, q=np.full(robot.nq, np.nan), dq=brake.dq))  # no q: from the last command
    assert bad.t == 2.0 + DT and bad.braking is True
    # x and y go on from the model's base pose, the last measured one: a tick behind the last command's here
    check_step(brake.q, brake.dq, bad, rows=slice(2, None))


def test_base_speed_box_is_the_largest_inside_the_wheel_limit(robot):
    """``base_speed_limits`` against ``wheel_speeds``: no corner of the box turns a wheel past ``max_wheel_speed``,
    and limits that had to be scaled keep their ratio with the fastest corner exactly at the wheel limit."""
    lim, base = robot.limits, robot.description.base
    for forward, yaw_rate in ((lim.velocity[0], lim.velocity[2]), (0.1, 0.2), (2.0, 0.1), (0.1, 5.0)):
        v, w = base_speed_limits(forward, yaw_rate, base)
        fastest = max(np.abs(wheel_speeds(sv * v, sw * w, base)).max() for sv in (-1, 1) for sw in (-1, 1))
        assert fastest <= base.max_wheel_speed * (1 + 1e-12)
        if (v, w) != (forward, yaw_rate):
            assert v < forward and v / w == pytest.approx(forward / yaw_rate)
            assert fastest == pytest.approx(base.max_wheel_speed)


def test_smoother_filter_holds_a_joint_the_qp_drives_into_its_limit(robot):
    """Without the joint-limit constraint the QP drives a joint toward a target past its limit: the smoother's
    position filter brakes it, the braked joint-ticks are counted in ``held`` and reported."""
    from wbc.constraints import NonHolonomicBase, VelocityLimit

    j = robot.joint_names.index("left_elbow_pitch")
    target = robot.q_home.copy()
    target[j] = robot.limits.q_max[j] + 0.5
    robot.update(robot.q_home)
    ctl = Controller(robot, [PostureTask(robot, weight=1.0, gain=0.5, target=target)],
                     [VelocityLimit(robot), NonHolonomicBase(robot)], dt=DT)
    commands = rollout(ctl, robot.q_home, 300)
    assert ctl.held > 0 and commands[-1].diagnostics["held"] == ctl.held
    assert max(cmd.q[j] for cmd in commands) <= robot.limits.q_max[j] + TOL
    assert commands[-1].q[j] == pytest.approx(robot.limits.q_max[j], abs=2e-3)


def test_diagnostics_report_manipulability_and_timing(robot, table_scene):
    robot.update(robot.q_home)
    left, right, posture = hand_tasks(robot)
    config = ControllerConfig(dt=DT, diagnostics_every=5)
    ctl = Controller(robot, [left, right, posture], standard_constraints(robot, config, table_scene), config=config)
    commands = rollout(ctl, robot.q_home, 6)
    d = commands[5].diagnostics
    for side in ("left", "right"):
        assert d["manipulability"][side]["conventional"] >= d["manipulability"][side]["extended"] > 0
    assert set(d["task_errors"]) == {t.name for t in ctl.tasks}
    assert d["solve_time_us"] > 0 and d["tick_time_us"] >= d["solve_time_us"]
    assert "manipulability" not in commands[4].diagnostics  # the expensive part runs every N ticks only


def test_config_from_dict_and_toml(tmp_path):
    config = ControllerConfig.from_dict({"dt": 0.005, "solver": "osqp", "joint_limits": {"margin": 0.02}})
    assert config.dt == 0.005 and config.joint_limits.margin == 0.02
    with pytest.raises(ConfigError, match=r"controller: joint_limits: unknown field\(s\) \['margn'\]"):
        ControllerConfig.from_dict({"joint_limits": {"margn": 0.02}})
    with pytest.raises(ConfigError, match=r"controller: dt = 'fast'"):
        ControllerConfig.from_dict({"dt": "fast"})
    with pytest.raises(ConfigError, match=r"controller: solver = 'cvxopt'"):
        ControllerConfig.from_dict({"solver": "cvxopt"})
    with pytest.raises(ConfigError, match=r"obstacles\.stop_distance"):
        ControllerConfig.from_dict({"obstacles": {"stop_distance": 0.5}})
    path = tmp_path / "controller.toml"
    path.write_text('dt = 0.002\nsolver = "proxqp"\n[obstacles]\ngain = 0.3\n')
    loaded = ControllerConfig.from_toml(path)
    assert (loaded.dt, loaded.solver, loaded.obstacles.gain) == (0.002, "proxqp", 0.3)


@pytest.mark.parametrize("solver", ["osqp", "proxqp"])
def test_every_solver_drives_the_same_motion(robot, solver):
    q0 = robot.q_home.copy()
    runs = []
    for name in ("daqp", solver):
        robot.update(q0)
        left, right, posture = hand_tasks(robot)
        left.set_target(robot.position(left.frame) + np.array([0.05, 0.05, 0.0]))
        ctl = Controller(robot, [left, right, posture], standard_constraints(robot), dt=DT, solver=name)
        runs.append(rollout(ctl, q0, 30))
    # Per-tick differences (< 1e-6, tests/test_qp.py) compound through the closed loop.
    np.testing.assert_allclose(runs[0][-1].q, runs[1][-1].q, atol=1e-4)


def test_a_failing_diagnostic_never_brakes(robot):
    """Diagnostics run after the command is made: one that raises is reported, the command stands."""
    q0 = robot.q_home.copy()
    robot.update(q0)
    left, right, _ = hand_tasks(robot)
    left.set_target(robot.position(left.frame) + np.array([0.05, 0.0, 0.0]))

    class Broken(PostureTask):
        def compute_error(self, robot):
            raise RuntimeError("diagnostic failure")

    broken = Broken(robot, weight=1e-2, gain=0.05)
    ctl = Controller(robot, [left, right, broken], standard_constraints(robot), config=ControllerConfig(
        dt=DT, diagnostics_every=1))
    commands = rollout(ctl, q0, 20)
    assert all(not c.braking for c in commands) and ctl.failures == 0
    assert "diagnostic failure" in commands[0].diagnostics["diagnostics_error"]
    check_invariants(robot, q0, commands)


def test_a_wheeled_base_without_the_non_holonomic_row_is_a_config_error(robot):
    """The smoother moves the base along its heading only, so without ``NonHolonomicBase`` the QP's sideways base
    steps would be dropped silently: the Controller refuses to be built, naming the missing constraint."""
    from wbc.constraints import NonHolonomicBase, VelocityLimit

    robot.update(robot.q_home)
    tasks = [PostureTask(robot, weight=1.0, gain=0.5)]
    with pytest.raises(ConfigError, match="NonHolonomicBase"):
        Controller(robot, tasks, [VelocityLimit(robot)], dt=DT)
    Controller(robot, tasks, [VelocityLimit(robot), NonHolonomicBase(robot, wheel_limits=False)], dt=DT)
