"""Combined hazards (issue 9): the table scene together with far, unreachable and huge targets, target and weight
jumps, a free base and rejected setters, in the same run. Invariants on every command, with a perfect plant:
no exception, finite, position / velocity / acceleration limits, no lateral base velocity, wheel speeds within
``max_wheel_speed``, and obstacle and self-collision distances >= the stop distance from a clear start, the
distances re-measured with ``mj_geomDistance`` (not the controller's ``mj_collision`` query).

A lean, self-contained version of ``tools/fuzz_tick.py``'s episodes and checks (tests do not import tools/).
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import mujoco
import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, example, given, settings
from hypothesis import strategies as st

from wbc.controller import Controller
from wbc.controller_config import ControllerConfig, standard_constraints
from wbc.differential_drive import base_speed_limits, lateral_row
from wbc.errors import InputError
from wbc.obstacles import load_obstacles
from wbc.robot import RobotModel
from wbc.scene import Scene
from wbc.state import RobotState
from wbc.tasks import DampingTask, FrameTask, PostureTask
from wbc.tasks.ellipsoid_alignment import EllipsoidAlignmentTask
from wbc.tasks.mobile_base import BaseTask

DT = 0.01
TABLE = Path(__file__).resolve().parents[2] / "scenarios" / "obstacles" / "table.toml"
STOP = ControllerConfig().obstacles.stop_distance
FIXTURES = [HealthCheck.function_scoped_fixture]
# No shrinking: a failing run costs up to ~1 s and shrinking one took minutes; the explicit examples are the
# minimal cases hypothesis found with shrinking on (issue 9's baseline).
PHASES = [Phase.explicit, Phase.generate]


@pytest.fixture(scope="module")
def table_scene(robot: RobotModel) -> Scene:
    return Scene(robot, load_obstacles(TABLE))


class Checker:
    """Per-command invariants of one run from q0 (see the module docstring)."""

    def __init__(self, robot: RobotModel, scene: Scene, q0: np.ndarray) -> None:
        lim, g = robot.limits, robot.description.base
        self.robot, self.scene, self.geometry = robot, scene, g
        # Ruckig's DoFs as the controller maps the base: [forward path, yaw, joints], the base's two limits scaled
        # together so that forward and turning at once keep the wheels in theirs
        self.v_max = np.r_[base_speed_limits(lim.velocity[0], lim.velocity[2], g), lim.velocity[3:]]
        self.a_max = np.r_[lim.acceleration[0], lim.acceleration[2], lim.acceleration[3:]]
        self.data = mujoco.MjData(scene.model)  # the scene's simulation model, not its query model
        ids = [(scene.model.geom(a).id, scene.model.geom(b).id) for a, b in scene.pairs]
        self.groups = {"obstacle": [ids[i] for i in scene.obstacle_pairs], "self": [ids[i] for i in scene.self_pairs]}
        start = self.nearest(q0)
        self.clear = {kind: d >= STOP for kind, (d, _) in start.items()}
        self.v_prev = self.velocity(q0, np.zeros(robot.nv))

    def velocity(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        return np.r_[math.cos(q[2]) * dq[0] + math.sin(q[2]) * dq[1], dq[2], dq[3:]]

    def nearest(self, q: np.ndarray) -> dict[str, tuple[float, str]]:
        m, d = self.scene.model, self.data
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        out = {}
        for kind, pairs in self.groups.items():
            dist = [mujoco.mj_geomDistance(m, d, a, b, 0.1, None) for a, b in pairs]
            k = int(np.argmin(dist))
            out[kind] = (float(dist[k]), f"{m.geom(pairs[k][0]).name}|{m.geom(pairs[k][1]).name}")
        return out

    def __call__(self, k: int, q: np.ndarray, cmd) -> None:
        lim = self.robot.limits
        where = f"tick {k} (flags {cmd.diagnostics['flags']})"
        assert np.all(np.isfinite(cmd.q)) and np.all(np.isfinite(cmd.dq)) and np.all(np.isfinite(cmd.wheel_speeds))
        # never further beyond a limit than the measured q already is
        lo, hi = np.minimum(lim.q_min, q), np.maximum(lim.q_max, q)
        assert np.all(cmd.q >= lo - 1e-9) and np.all(cmd.q <= hi + 1e-9), f"{where}: position limit crossed"
        v = self.velocity(cmd.q, cmd.dq)
        assert np.all(np.abs(v) <= self.v_max * (1 + 1e-9)), f"{where}: velocity limit exceeded"
        assert np.all(np.abs(v - self.v_prev) <= self.a_max * DT * (1 + 1e-9)), f"{where}: acceleration exceeded"
        self.v_prev = v
        assert abs(lateral_row(cmd.q[2]) @ cmd.dq[:3]) <= 1e-9, f"{where}: the base moved sideways"
        wheel = float(np.max(np.abs(cmd.wheel_speeds)))
        assert wheel <= self.geometry.max_wheel_speed + 1e-9, f"{where}: wheel speed {wheel:.3f} rad/s"
        for kind, (d, pair) in self.nearest(cmd.q).items():
            if self.clear[kind]:
                assert d >= STOP - 1e-4, f"{where}: {kind} pair {pair} at {1e3 * d:.1f} mm < {1e3 * STOP:g} mm"


def controller_for(robot: RobotModel, scene: Scene, tasks: list, solver: str = "daqp") -> Controller:
    config = ControllerConfig(dt=DT, solver=solver)
    return Controller(robot, tasks, standard_constraints(robot, config, scene), config=config)


def run(robot: RobotModel, scene: Scene, controller: Controller, q0: np.ndarray, ticks: int, events=None) -> None:
    """A perfect-plant run from rest at q0, every command checked; ``events(k)`` runs before tick k."""
    check = Checker(robot, scene, q0)
    q, dq = q0.copy(), np.zeros(robot.nv)
    for k in range(ticks):
        if events is not None:
            events(k)
        cmd = controller.tick(RobotState(t=k * DT, q=q, dq=dq))  # must not raise
        check(k, q, cmd)
        q, dq = cmd.q, cmd.dq


def hand(robot: RobotModel, side: str, position_only: bool, weight: float = 100.0, gain: float = 0.05) -> FrameTask:
    task = FrameTask(robot, side, position_weight=weight, orientation_weight=1.0,
                     mode="position" if position_only else "pose", gain=gain)
    task.set_target_from_configuration(robot)
    return task


def offset(kind: str, direction: np.ndarray, size: float) -> np.ndarray:
    """A target offset (m) from the hand: 'unreachable' 1-2 m, 'far' 2-20 m, 'huge' 1e3-1e15 m, 'through_table'
    forward and 0.2-0.6 m down (``size`` in [0, 1] picks within the range)."""
    u = direction / np.linalg.norm(direction)
    if kind == "through_table":
        return np.array([0.3 * size, 0.0, -0.2 - 0.4 * size])
    scale = {"unreachable": 1.0 + size, "far": 2.0 + 18.0 * size, "huge": 10.0 ** (3.0 + 12.0 * size)}[kind]
    return scale * u


kinds = st.sampled_from(["unreachable", "far", "huge", "through_table"])
directions = st.tuples(*[st.floats(-1.0, 1.0)] * 3).map(np.array).filter(lambda v: np.linalg.norm(v) > 0.1)


@settings(derandomize=True, deadline=None, max_examples=10, suppress_health_check=FIXTURES, phases=PHASES)
@example(first="unreachable", second="unreachable", direction=np.array([-0.75, -0.5, 0.0]), size=0.0, jump_at=20,
         factor=1e-3, weighted="left", weight_at=10, position_only=False, alignment=False, base_far=False, noise=0)
@example(first="unreachable", second="unreachable", direction=np.array([-1.0, 0.0, 0.0]), size=0.0, jump_at=20,
         factor=1e-3, weighted="left", weight_at=10, position_only=False, alignment=False, base_far=False, noise=1)
@given(first=kinds, second=kinds, direction=directions, size=st.floats(0.0, 1.0), jump_at=st.integers(20, 80),
       factor=st.sampled_from([1e-3, 1e-1, 10.0, 1e3]), weighted=st.sampled_from(["left", "right", "posture"]),
       weight_at=st.integers(10, 100), position_only=st.booleans(), alignment=st.booleans(),
       base_far=st.booleans(), noise=st.integers(0, 2**16))
def test_table_with_far_unreachable_huge_targets_and_weight_jumps(robot, table_scene, first, second, direction, size,
                                                                   jump_at, factor, weighted, weight_at,
                                                                   position_only, alignment, base_far, noise):
    """Both hands' targets of one hazard class, the left one jumping to another class mid-run, a task's weight
    multiplied by 1e-3..1e3, optionally the alignment task and a base target 20 m away: 120 ticks."""
    q0 = robot.q_home.copy()
    q0[3:] += np.random.default_rng(noise).uniform(-0.05, 0.05, robot.nv - 3)
    robot.update(q0)
    left, right = hand(robot, "left", position_only), hand(robot, "right", position_only)
    start_left, start_right = left.p_world_target.copy(), right.p_world_target.copy()
    left.set_target(start_left + offset(first, direction, size))
    right.set_target(start_right + offset(first, direction * [1.0, -1.0, 1.0], size))
    posture = PostureTask(robot, weight=1e-2, gain=0.05)
    tasks = {"left": left, "right": right, "posture": posture}
    if alignment:
        tasks["alignment"] = EllipsoidAlignmentTask(robot, "left", gain=0.05)
        tasks["alignment"].set_direction([0.0, 1.0, 0.0])
    if base_far:
        tasks["base"] = BaseTask(robot, weight=10.0, gain=0.1)
        tasks["base"].set_target([20.0, 0.0, 0.0])
    controller = controller_for(robot, table_scene, [*tasks.values(), DampingTask(robot, 0.3)])

    def events(k: int) -> None:
        if k == jump_at:
            left.set_target(start_left + offset(second, direction[::-1], 1.0 - size))
        if k == weight_at:
            tasks[weighted].weight = np.asarray(tasks[weighted].weight) * factor

    run(robot, table_scene, controller, q0, 120, events)


@pytest.mark.parametrize("case", ["position_only_into_table", "hand_1000m_ahead", "jump_to_1000m_with_alignment"])
def test_minimal_cases_of_issue_9(robot, table_scene, case):
    """The issue's minimal cases, from home: a position-only left FrameTask (weight 96.5, gain 0.05) to
    [1.65, -0.7745, -0.2724] (the issue: -0.116 m at tick 77), a left target 1000 m ahead (the base column at
    -0.040 m), a left target jumping to 1000 m with the alignment task on (the right upper arm 18.3 mm from the
    right hand)."""
    q0 = robot.q_home.copy()
    robot.update(q0)
    left = hand(robot, "left", position_only=case == "position_only_into_table",
                weight=96.5 if case == "position_only_into_table" else 100.0)
    right = hand(robot, "right", position_only=False)
    tasks = [left, right, PostureTask(robot, weight=1e-2, gain=0.05), DampingTask(robot, 0.3)]
    start = left.p_world_target.copy()
    events = None
    if case == "position_only_into_table":
        left.set_target([1.65, -0.7745, -0.2724])
    elif case == "hand_1000m_ahead":
        left.set_target(start + np.array([1000.0, 0.0, 0.0]))
    else:
        align = EllipsoidAlignmentTask(robot, "left", gain=0.05)
        align.set_direction([0.0, 1.0, 0.0])
        tasks.append(align)
        left.set_target(start + np.array([0.05, 0.0, 0.05]))

        def events(k: int) -> None:
            if k == 50:
                left.set_target(start + np.array([1000.0, 0.0, 0.0]))

    run(robot, table_scene, controller_for(robot, table_scene, tasks), q0, 250, events)


@settings(derandomize=True, deadline=None, max_examples=8, suppress_health_check=FIXTURES, phases=PHASES)
@given(what=st.sampled_from(["target", "posture", "weight", "direction"]),
       bad=st.sampled_from([math.nan, math.inf, -math.inf]), every=st.booleans())
def test_rejected_setters_leave_the_controller_safe(robot, table_scene, what, bad, every):
    """A non-finite value through a setter raises ``InputError``, leaves the task as it was, and the run goes on
    within every invariant and without braking, the left hand reaching towards the table."""
    q0 = robot.q_home.copy()
    robot.update(q0)
    left, right = hand(robot, "left", False), hand(robot, "right", False)
    left.set_target(left.p_world_target + np.array([0.1, 0.0, -0.1]))
    posture = PostureTask(robot, weight=1e-2, gain=0.05)
    align = EllipsoidAlignmentTask(robot, "left", gain=0.05)
    align.set_direction([0.0, 1.0, 0.0])
    controller = controller_for(robot, table_scene, [left, right, posture, align, DampingTask(robot, 0.3)])
    value = np.zeros(robot.nv if what == "posture" else 3)
    if every:
        value[:] = bad
    else:
        value[-1] = bad
    setter, state = {"target": (left.set_target, lambda: left.p_world_target),
                     "posture": (posture.set_target, lambda: posture.q_target),
                     "weight": (lambda v: setattr(left, "weight", v[0]), lambda: left.weight),
                     "direction": (align.set_direction, lambda: align.direction)}[what]
    def events(k: int) -> None:
        if k == 30:
            before = np.array(state(), dtype=float)
            with pytest.raises(InputError):
                setter(value)
            np.testing.assert_array_equal(np.array(state(), dtype=float), before)

    run(robot, table_scene, controller, q0, 100, events)
    assert controller.failures == 0, "the controller braked"


@pytest.mark.parametrize("solver", ["daqp", "osqp", "proxqp"])
def test_huge_target_next_to_the_table_is_solved_quickly(robot, table_scene, solver):
    """A huge but finite target is a legal input ('the QP makes the best step it can'): every solver must solve
    it without relaxing or braking, and fast (issue 9: < 20 ms on a quiet machine; 100 ms here against load)."""
    q0 = robot.q_home.copy()
    robot.update(q0)
    left, right = hand(robot, "left", False), hand(robot, "right", False)
    left.set_target(left.p_world_target + np.array([1e12, 3e11, 1e12]))
    controller = controller_for(robot, table_scene, [left, right, PostureTask(robot, weight=1e-2, gain=0.05),
                                                     DampingTask(robot, 0.3)], solver)
    check = Checker(robot, table_scene, q0)
    q, dq = q0.copy(), np.zeros(robot.nv)
    for k in range(5):
        t0 = time.perf_counter()
        cmd = controller.tick(RobotState(t=k * DT, q=q, dq=dq))
        elapsed = time.perf_counter() - t0
        check(k, q, cmd)
        assert not cmd.braking and controller.relaxed == 0, f"tick {k}: {cmd.diagnostics}"
        assert elapsed < 0.1, f"tick {k} took {1e3 * elapsed:.0f} ms"
        q, dq = cmd.q, cmd.dq
