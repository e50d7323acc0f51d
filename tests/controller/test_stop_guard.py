"""The obstacle stop guard (``Controller._stop_guard``, ``ObstacleConstraint.stop_pairs`` / ``stop_check``): its box
kernel against its Python code and a NumPy statement of its bounds, the pair levers against measured distances,
and whole runs against the former guard (every pair sampled whenever the former box failed; kept here as the
reference), command for command."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest

from wbc.constraints.obstacles import (
    CURVATURE_LENGTH,
    SAMPLING_MARGIN,
    STOP_TOLERANCE,
    ObstacleConstraint,
    pair_levers,
    stop_box_unclear,
)
from wbc.controller import Controller
from wbc.controller_config import ControllerConfig, standard_constraints
from wbc.obstacles import load_obstacles
from wbc.scene import Scene
from wbc.state import RobotState
from wbc.tasks import FrameTask, PostureTask

DT = 0.01
TABLE = Path(__file__).resolve().parents[2] / "scenarios" / "obstacles" / "table.toml"
FORMER_LEVER_LENGTH = 1.5  # the former guard's one lever for every joint (m)


@pytest.fixture(scope="module")
def table_scene(robot):
    return Scene(robot, load_obstacles(TABLE))


def reference_unclear(con: ObstacleConstraint, query, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """The box stage's bounds as the module docstring states them, in NumPy."""
    levers = pair_levers(con.scene)
    ext = np.maximum(np.abs(low), np.abs(high))
    motion = levers @ ext
    moving = levers > 0
    allowance = 0.5 * CURVATURE_LENGTH * (moving @ ext) ** 2
    floor = con.d_s + SAMPLING_MARGIN
    unclear = con._selected & ~(con.scene.cutoff - motion >= floor - STOP_TOLERANCE)
    for r, p in enumerate(query.active):
        if not con._selected[p]:
            continue
        d, jac = query.active_distance[r], query.active_jacobian[r]
        keep = min(d, floor) - STOP_TOLERANCE
        linear = d + np.minimum(jac * low, jac * high).sum() - allowance[p]
        unclear[p] = not (linear >= keep or d - motion[p] >= keep)
    return unclear


def former_surely_clear(con: ObstacleConstraint, query, low: np.ndarray, high: np.ndarray) -> bool:
    """The former ``surely_clear``: one lever for every joint, the curvature over every joint."""
    excursion = float(np.maximum(np.abs(low), np.abs(high)).sum())
    if excursion * FORMER_LEVER_LENGTH >= con.scene.cutoff - con.d_s - SAMPLING_MARGIN:
        return False
    mine = con._selected[query.active]
    dist, jac = query.active_distance[mine], query.active_jacobian[mine]
    worst = dist + np.minimum(jac * low, jac * high).sum(axis=1) - 0.5 * CURVATURE_LENGTH * excursion**2
    return bool(np.all(worst >= con._stop_floor(dist)))


def test_box_kernel_matches_its_python_code_and_the_stated_bounds(robot, table_scene):
    con = ObstacleConstraint(table_scene)
    rng = np.random.default_rng(2)
    seen = {"clear": 0, "unclear": 0, "former_clear_kept": 0}
    for _ in range(60):
        q = robot.q_home.copy()
        q[3:] += rng.uniform(-0.3, 0.3, robot.nv - 3)
        q[3:] = np.clip(q[3:], robot.limits.q_min[3:], robot.limits.q_max[3:])
        robot.update(q)
        query = con.distances(robot)
        width = 10.0 ** rng.uniform(-4, -0.5)
        low, high = -width * rng.uniform(0, 1, robot.nv), width * rng.uniform(0, 1, robot.nv)
        args = (query.active, query.active_distance, query.active_jacobian, con._selected, con._lever_rows,
                con._lever_of_pair, low, high, table_scene.cutoff, con.d_s + SAMPLING_MARGIN, STOP_TOLERANCE,
                CURVATURE_LENGTH)
        scratch = con._lever_rows.shape[0]
        compiled = stop_box_unclear(*args, np.empty(scratch), np.empty(scratch), np.empty(len(table_scene.pairs), bool))
        python = stop_box_unclear.py_func(*args, np.empty(scratch), np.empty(scratch),
                                          np.empty(len(table_scene.pairs), bool))
        np.testing.assert_array_equal(compiled, python)
        np.testing.assert_array_equal(compiled, reference_unclear(con, query, low, high))
        np.testing.assert_array_equal(np.flatnonzero(compiled), con.stop_pairs(robot, low, high))
        seen["unclear" if compiled.any() else "clear"] += 1
        # what the former box cleared within the cutoff, the new one clears too (its curvature counts fewer
        # joints); beyond the cutoff the levers are the model's, not one constant
        if former_surely_clear(con, query, low, high):
            moved = np.zeros(len(table_scene.pairs), bool)
            moved[query.active] = True
            assert not (compiled & moved).any()
            seen["former_clear_kept"] += 1
    assert min(seen.values()) > 0, seen
    nan = np.full(robot.nv, np.nan)
    assert con.stop_pairs(robot, nan, nan).size == con.pairs.size  # a NaN box clears nothing


def test_levers_bound_how_far_each_pair_can_close(robot, table_scene):
    """|d(q + δ) − d(q)| ≤ Σ_i lever_i·|δ_i| for every pair, measured with ``mj_geomDistance`` at random
    configurations and displacements, joints moving both geoms of a self pair having lever 0."""
    levers = pair_levers(table_scene)
    m = table_scene.model
    data = mujoco.MjData(m)
    ids = [(m.geom(a).id, m.geom(b).id) for a, b in table_scene.pairs]

    def distances(q):
        data.qpos[:] = q
        mujoco.mj_kinematics(m, data)
        return np.array([mujoco.mj_geomDistance(m, data, a, b, 10.0, None) for a, b in ids])

    rng = np.random.default_rng(5)
    tight = 0.0
    for _ in range(80):
        q = robot.q_home.copy()
        q[:3] += rng.uniform(-1, 1, 3)
        q[3:] += rng.uniform(-0.5, 0.5, robot.nv - 3)
        delta = rng.normal(size=robot.nv) * 10.0 ** rng.uniform(-3, -0.5)
        change = np.abs(distances(q + delta) - distances(q))
        bound = levers @ np.abs(delta)
        assert np.all(change <= bound + 1e-9), np.max(change - bound)
        tight = max(tight, float(np.max(change / np.maximum(bound, 1e-12))))
    assert tight > 0.3  # the levers are bounds, not vastly loose ones
    shared = table_scene.pairs.index(("left_hand", "torso"))
    assert np.all(levers[shared, :6] == 0.0) and levers[shared, 13:].min() > 0  # base and hip move both


def former_stop_guard(self: Controller, smoother, start: np.ndarray):
    """The former ``Controller._stop_guard``: the ``stop_reach`` box, one lever for every joint, every pair
    measured at every sample (``Scene.pair_distances``) as soon as a pair is not cleared."""
    start = start.copy()
    q = self.robot.q
    start[self._offset:] = q[self._joints]
    reach = smoother.stop_reach()
    step = smoother.position - start
    low, high = self.coordinates.joint_ranges(q, step - reach, step + reach)
    guards = self._guards
    if all(former_surely_clear(con, con.distances(self.robot), low, high) for con in guards):
        return None
    path = q + self.coordinates.joint_path(q, smoother.stop_path() - start)
    joints = None
    for con in guards:
        query = con.distances(self.robot)
        floor = con._stop_floor(query.distance)
        ahead = np.min([con.scene.pair_distances(c) for c in path], axis=0)
        failing = con._selected & (ahead < floor)
        if not failing.any():
            continue
        rows = np.flatnonzero(failing)
        active = np.flatnonzero(np.isin(query.active, rows))
        mask = (np.ones(self.robot.nv, dtype=bool) if active.size < rows.size
                else np.any(query.active_jacobian[active] != 0.0, axis=0))
        joints = mask if joints is None else joints | mask
    if joints is None:
        return None
    self.guarded += 1
    brake = np.zeros(smoother.n, dtype=bool)
    brake[self.coordinates.dof_of_joint[joints]] = True
    return brake


def push_run(robot, scene, seed: int, former: bool, ticks: int = 150) -> tuple[np.ndarray, int]:
    """Both hands' targets pushed forward and down through the table (``test_controller``'s push), from a
    perturbed home; the commands (ticks, 2 nv) and the guard's braking count."""
    rng = np.random.default_rng(seed)
    q0 = robot.q_home.copy()
    q0[3:] += rng.uniform(-0.1, 0.1, robot.nv - 3)
    robot.update(q0)
    tasks = [PostureTask(robot, weight=1e-2, gain=0.05)]
    for side in ("left", "right"):
        hand = FrameTask(robot, side, position_weight=100.0, orientation_weight=1.0, gain=0.05)
        hand.set_target_from_configuration(robot)
        hand.set_target(hand.p_world_target + np.array([rng.uniform(0.0, 0.3), 0.0, -0.4]))
        tasks.append(hand)
    config = ControllerConfig(dt=DT)
    ctl = Controller(robot, tasks, standard_constraints(robot, config, scene), config=config)
    if former:
        ctl._stop_guard = former_stop_guard.__get__(ctl)
    q, dq, out = q0.copy(), np.zeros(robot.nv), []
    for k in range(ticks):
        cmd = ctl.tick(RobotState(t=k * DT, q=q, dq=dq))
        q, dq = cmd.q, cmd.dq
        out.append(np.r_[q, dq])
    return np.array(out), ctl.guarded


def test_runs_command_what_the_former_guard_commanded(robot, table_scene):
    """The box stage only skips samples that could not fail, so pushes through the table give the same commands
    as with the former guard, including the ticks on which the guard brakes."""
    guarded = 0
    for seed in range(3):
        ours, braked = push_run(robot, table_scene, seed, former=False)
        theirs, braked_before = push_run(robot, table_scene, seed, former=True)
        np.testing.assert_array_equal(ours, theirs)
        assert braked == braked_before
        guarded += braked
    assert guarded > 0
