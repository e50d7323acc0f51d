"""Benchmark of the full control tick, against mink's ``solve_ik`` (and Pink's) on the closest equivalent problems.

Usage: python tools/bench_tick.py [--ticks N] [--solvers daqp,osqp,proxqp] [--dt 0.01] [--relative] [--json FILE]
                                  [--breakdown [--problem cup-pick|mink|equal-work|placo]]

Problems (same MJCF, the hands' targets moving every tick, a perfect plant q_next = command.q), one builder
function each:
- ``cup-pick`` (``cup_pick``): our full tick (kinematics, tasks, QP, Ruckig) with two FrameTasks (or
  ``--relative``: the left FrameTask and a RelativeFrameTask), the ellipsoid alignment task, posture and
  damping, joint limits with the Chan–Dubey metric, velocity and acceleration limits, obstacle and
  self-collision dampers against the table and the non-holonomic base. Its ratio is over mink's
  mink-equivalent tick.
- ``mink-equivalent`` (``mink_equivalent``): two FrameTasks, posture, position limits, velocity limits and a
  hands-vs-table collision limit, in both libraries (mink: ``ConfigurationLimit``, ``VelocityLimit``,
  ``CollisionAvoidanceLimit``; mink's time is ``Configuration.update`` + ``solve_ik`` + ``integrate_inplace``,
  ours is ``Controller.tick``). Ours queries every robot geom against the table out to the scene's 0.3 m cutoff,
  and has the base's no-sideways row (``placo_problem`` says why).
- ``equal-work`` (``equal_work``): the mink-equivalent problem with our scene cut down to mink's work: the
  collision pairs of mink's limit (``MINK_PAIRS``: the hands and forearms against the table) and its detection
  distance as both our scene's cutoff and our influence distance, its minimum distance as our stop distance.
  Our Controller cannot run without Ruckig, so the Ruckig stage (``Smoother.follow``) and the obstacle stop
  guard it calls are timed inside the same ticks and subtracted from each tick; they are reported apart. The
  timing wrapper's own clock reads stay partly in the tick, and the plant still follows the Ruckig output.
- ``placo-problem`` (``placo_problem``): two FrameTasks, posture, position and velocity limits (ours: and the
  base's no-sideways row); no collision, no smoothing (Ruckig subtracted as above), no alignment; in ours,
  mink and Pink (``solve_ik`` with the same solver, Pink's time is ``update`` + ``solve_ik`` +
  ``integrate_inplace`` like mink's), with the same costs and gains. Each library's mean hand position error
  over the run (after each tick, against that tick's target) shows that the three track alike. placo itself
  cannot be installed here (it pins Pinocchio 3.8), so its ratio is a constant note from elsewhere
  (``PLACO_NOTE``), not a measurement. Each problem's hand error is in the JSON.
- ``margin``: the left hand's target is pushed 0.3 m down through the table with a 10 mm margin in ours and
  mink's mink-equivalent problems; prints the smallest hand-table distance each one reaches.
- obstacle scaling (``obstacle_scaling``, first solver only): the cup-pick tick with 0, 1, 10 or 100 small
  balls (``arm_obstacles``) instead of the table, each within the scene's cutoff of an arm geom and clear of
  the dampers' influence distance at home; self-collision off, so that the 0-ball tick has no pair inside the
  cutoff and the first pair's cost shows. Prints median and p99 per count, the ratio to the 1-ball tick, the
  mean number of pairs inside the cutoff, and a linear estimate of the first pair's cost (the 0 -> 1 ball step
  less the per-pair slope for its pairs beyond the first) and of each further pair's (the 1 -> 100 ball slope).

All the runs of a solver alternate in blocks of 50 ticks, so a change of machine load (these machines are
shared) hits every library and problem alike and the ratios stay meaningful. Prints median, p95 and p99 of the
tick in microseconds and each row's ratio to mink's tick of its problem, and the floor of our tick on the
mink-equivalent problem: the medians of its three stages that no Python-level work can remove (Pinocchio
kinematics, the daqp call on the assembled QP, the Ruckig update), timed inside the same ticks, with their
ratio to mink's tick. ``--json FILE`` writes all of it as one JSON object (every ratio under a key containing
``ratio``). Timing only: no assertions.
``--breakdown``: instead, the median wall-clock time of each stage of our tick (on ``--problem``) per solver
(kinematics update, each task's objective, each constraint hook, the rest of the QP assembly, the backend
solve, the violation check, Ruckig, the obstacle stop guard the smoother calls, the rest of the command, the
rest of the tick), timed with ``perf_counter`` wrappers around the stages' methods; the wrappers' own clock
reads make the stages sum to a bit more than the unwrapped tick.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import tempfile
import time
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import mink
import mujoco
import numpy as np
import pink
import pinocchio as pin

from wbc.constraints import Constraint, JointLimitConstraint, NonHolonomicBase, ObstacleConstraint, VelocityLimit
from wbc.controller import Controller
from wbc.controller_config import ControllerConfig, standard_constraints
from wbc.obstacles import Obstacle, load_obstacles
from wbc.robot import RobotModel
from wbc.scene import Scene
from wbc.state import RobotState
from wbc.tasks import DampingTask, EllipsoidAlignmentTask, FrameTask, PostureTask, RelativeFrameTask, Task

TABLE = Path(__file__).resolve().parents[1] / "scenarios" / "obstacles" / "table.toml"
HAND_GEOMS = ["left_hand", "left_forearm", "right_hand", "right_forearm"]
# mink's CollisionAvoidanceLimit in the mink-equivalent problem; the equal-work problem gives ours the same.
MINK_PAIRS = [(HAND_GEOMS, ["table"])]
MINK_DETECTION_DISTANCE = 0.1  # m, mink's collision_detection_distance: our cutoff and influence distance
MINK_MIN_DISTANCE = 0.01  # m, mink's minimum_distance_from_collisions: our stop distance
PLACO_NOTE = "placo 0.10: 0.095x mink, measured elsewhere"
OBSTACLE_COUNTS = (0, 1, 10, 100)
WARM = 100  # ticks left out of the statistics (caches, first-use compilation)


def stats(samples_s: Sequence[float]) -> dict[str, float]:
    """Median, p95, p99 (us) of tick times in seconds, and p99 over the median."""
    us = 1e6 * np.asarray(samples_s)
    median, p95, p99 = float(np.median(us)), float(np.percentile(us, 95)), float(np.percentile(us, 99))
    out = {"median_us": median, "p95_us": p95, "p99_us": p99}
    return out | {"p99_over_median_ratio": p99 / median} if median > 0 else out  # a stage never run: no ratio


def targets(start_l: np.ndarray, start_r: np.ndarray, k: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Hand targets moving every tick: a slow 5 cm circle ahead of each hand."""
    t = k * dt
    offset = 0.05 * np.array([np.sin(t), np.cos(t) - 1.0, 0.5 * np.sin(2 * t)])
    return start_l + offset, start_r + offset * np.array([1.0, -1.0, 1.0])


class HandError:
    """Mean distance (m) of both hand tips from their targets at a configuration, on a Pinocchio data of its
    own (the same measure for every library: their q share the MJCF's joint order)."""

    def __init__(self, robot: RobotModel) -> None:
        self.model, self.data = robot.model, robot.model.createData()
        self.frames = [robot.frame_id(robot.hand_frame(side)) for side in ("left", "right")]

    def __call__(self, q: np.ndarray, goal_l: np.ndarray, goal_r: np.ndarray) -> float:
        pin.framesForwardKinematics(self.model, self.data, q)
        left, right = (self.data.oMf[f].translation for f in self.frames)
        return 0.5 * float(np.linalg.norm(left - goal_l) + np.linalg.norm(right - goal_r))


class Stages:
    """Per-tick wall-clock sums of timed methods, by label (``--breakdown``)."""

    def __init__(self) -> None:
        self.tick: dict[str, float] = {}
        self.ticks: list[dict[str, float]] = []

    def wrap(self, obj: object, method: str, label: str) -> None:
        """Time ``obj.method`` under ``label`` (an instance attribute shadowing the bound method)."""
        inner = getattr(obj, method)
        tick, clock = self.tick, time.perf_counter

        def timed(*args, **kwargs):
            begin = clock()
            try:
                return inner(*args, **kwargs)
            finally:
                tick[label] = tick.get(label, 0.0) + clock() - begin

        setattr(obj, method, timed)

    def instrument(self, ctl: Controller) -> None:
        for task in ctl.tasks:
            self.wrap(task, "compute_qp_objective", f"task {task.name}")
        for con in ctl.constraints:
            name = type(con).__name__
            for hook in ("compute_qp_objective", "compute_metric", "compute_bounds", "compute_qp_inequalities",
                         "compute_qp_equalities", "observe"):
                self.wrap(con, hook, f"{name}.{hook.removeprefix('compute_')}")
        self.wrap(ctl.robot, "update_checked", "update")
        self.wrap(ctl.qp, "build", "QP build")
        self.wrap(ctl.qp, "solve", "QP solve")
        self.wrap(ctl.qp._backend, "solve", "backend solve")
        self.wrap(ctl.qp, "_row_violation", "violation check")
        self.wrap(ctl.smoother, "follow", "Ruckig")
        self.wrap(ctl, "_stop_guard", "obstacle stop guard")  # called inside follow: its own row
        self.wrap(ctl, "_command", "command")

    def smoothing(self, ctl: Controller) -> None:
        """Time the Ruckig stage and, inside it, the obstacle stop guard (``record`` splits them)."""
        self.wrap(ctl.smoother, "follow", "Ruckig")
        self.wrap(ctl, "_stop_guard", "obstacle stop guard")

    def end_tick(self, total: float) -> None:
        t = dict(self.tick)
        self.tick.clear()
        hooks = sum(v for k, v in t.items() if k.startswith("task ") or k.split(".")[-1] in
                    ("qp_objective", "metric", "bounds", "qp_inequalities", "qp_equalities"))
        observe = sum(v for k, v in t.items() if k.endswith(".observe"))
        t["QP assembly (rest)"] = t.pop("QP build") - hooks
        t["QP solve (rest)"] = t.pop("QP solve") - t["backend solve"] - t["violation check"]
        t["command (rest)"] = t["command"] - t["Ruckig"] - observe
        t["Ruckig"] -= t.get("obstacle stop guard", 0.0)
        t["tick (rest)"] = total - t["update"] - t["command"] - hooks - t["QP assembly (rest)"] - t[
            "backend solve"] - t["violation check"] - t["QP solve (rest)"]
        del t["command"]
        t["tick"] = total
        self.ticks.append(t)

    def record(self) -> None:
        """End a tick, keeping the stage times as they are (the stop guard's out of Ruckig's)."""
        t = dict(self.tick)
        t["Ruckig"] = t.get("Ruckig", 0.0) - t.get("obstacle stop guard", 0.0)
        self.ticks.append(t)
        self.tick.clear()

    def medians(self, warm: int) -> dict[str, float]:
        ticks = self.ticks[warm:]
        return {k: float(np.median([1e6 * t.get(k, 0.0) for t in ticks])) for k in ticks[0]}

    def stats(self, label: str, warm: int) -> dict[str, float]:
        return stats([t.get(label, 0.0) for t in self.ticks[warm:]])


# -- our problems, one builder each ------------------------------------------------------------------------------


class Problem(NamedTuple):
    """Our controller's inputs for one problem; ``left``, ``right``: the hand tasks the runner moves."""

    tasks: list[Task]
    constraints: list[Constraint]
    config: ControllerConfig
    left: FrameTask
    right: FrameTask
    scene: Scene | None


def hand_tasks(robot: RobotModel) -> tuple[FrameTask, FrameTask, PostureTask]:
    """Both hands' pose tasks held at home and the posture task, as in every problem (weights: mink's and
    Pink's costs squared, the same gains)."""
    robot.update(robot.q_home)
    left = FrameTask(robot, "left", position_weight=100.0, orientation_weight=1.0, gain=0.05)
    right = FrameTask(robot, "right", position_weight=100.0, orientation_weight=1.0, gain=0.05)
    for task in (left, right):
        task.set_target_from_configuration(robot)
    return left, right, PostureTask(robot, weight=1e-2, gain=0.05)


def cup_pick(robot: RobotModel, scene: Scene, solver: str, dt: float, relative: bool = False) -> Problem:
    """The cup-pick task set with the standard constraints against ``scene``."""
    left, right, posture = hand_tasks(robot)
    config = ControllerConfig(dt=dt, solver=solver, diagnostics_every=0)
    align = EllipsoidAlignmentTask(robot, "left", axis_weight=1.0, elongation_weight=1.0, gain=0.05)
    align.set_direction(np.array([0.0, 1.0, 0.0]))
    second = right
    if relative:
        second = RelativeFrameTask(robot, position_weight=100.0, orientation_weight=1.0, gain=0.05)
        second.set_target_from_configuration(robot)
    tasks = [left, second, align, posture, DampingTask(robot, 0.3)]
    return Problem(tasks, standard_constraints(robot, config, scene), config, left, right, scene)


def placo_problem(robot: RobotModel, solver: str, dt: float) -> Problem:
    """Two hand tasks, posture, position and velocity limits, and the base's no-sideways row: our smoother moves
    the base as the differential drive it is, so without the row it drops the QP's lateral base steps and the
    hands drift off their targets (mean error 11 -> 100 mm over 20 s), while mink and Pink move it sideways."""
    left, right, posture = hand_tasks(robot)
    config = ControllerConfig(dt=dt, solver=solver, diagnostics_every=0)
    constraints = [VelocityLimit(robot), JointLimitConstraint(robot, weighting=False),
                   NonHolonomicBase(robot, wheel_limits=False)]
    return Problem([left, right, posture], constraints, config, left, right, None)


def mink_like(robot: RobotModel, scene: Scene, solver: str, dt: float, influence_distance: float,
              stop_distance: float) -> Problem:
    """Two hand tasks, posture, velocity and position limits (``placo_problem``), and a damper on ``scene``'s
    robot-obstacle pairs."""
    problem = placo_problem(robot, solver, dt)
    config = ControllerConfig.from_dict({"dt": dt, "solver": solver, "diagnostics_every": 0, "obstacles": {
        "influence_distance": influence_distance, "stop_distance": stop_distance}})
    ob = config.obstacles
    constraints = [*problem.constraints,
                   ObstacleConstraint(scene, ob.influence_distance, ob.stop_distance, ob.gain, self_collision=False,
                                      weighting=False, lag_margin=ob.lag_margin, deceleration=ob.deceleration,
                                      jerk=ob.jerk)]
    return problem._replace(constraints=constraints, config=config, scene=scene)


def mink_equivalent(robot: RobotModel, scene: Scene, solver: str, dt: float) -> Problem:
    """``mink_like`` on the table scene as it is (every robot geom, the scene's cutoff), mink's margin."""
    return mink_like(robot, scene, solver, dt, MINK_DETECTION_DISTANCE, MINK_MIN_DISTANCE)


def mink_pairs_scene(robot: RobotModel) -> Scene:
    """The table scene with mink's collision pairs alone and mink's detection distance as the cutoff: the
    scene's robot geoms are every geom on a moving body, so it is built on a copy of the MJCF that keeps only
    ``HAND_GEOMS`` there (the inertias are explicit in the MJCF, so the kinematics are unchanged)."""
    full = robot.description
    spec = mujoco.MjSpec.from_file(str(full.mjcf_path))
    for geom in [g for g in spec.geoms if g.parent.name != "world" and g.name not in HAND_GEOMS]:
        spec.delete(geom)
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / full.mjcf_path.name
        path.write_text(spec.to_xml())
        robot.description = dataclasses.replace(full, mjcf_path=path)  # read by Scene.__init__ alone
        try:
            scene = Scene(robot, load_obstacles(TABLE), cutoff=MINK_DETECTION_DISTANCE, self_collision=False)
        finally:
            robot.description = full
    if set(scene.pairs) != {(a, b) for group_a, group_b in MINK_PAIRS for a in group_a for b in group_b}:
        raise RuntimeError(f"the scene's pairs {scene.pairs} are not mink's {MINK_PAIRS}")
    return scene


def equal_work(robot: RobotModel, solver: str, dt: float) -> Problem:
    """The mink-equivalent problem doing mink's collision work: mink's pairs, its detection distance as our
    cutoff and influence distance, its minimum distance as our stop distance (``MINK_*``)."""
    return mink_like(robot, mink_pairs_scene(robot), solver, dt, MINK_DETECTION_DISTANCE, MINK_MIN_DISTANCE)


def arm_obstacles(robot: RobotModel, count: int, radius: float = 0.02, seed: int = 0) -> list[Obstacle]:
    """``count`` balls near the arms at home: first one 0.2 m ahead of the left hand tip (inside the cutoff of
    the left hand alone), then random ones 0.12-0.28 m from the nearest arm geom and at least 0.12 m from every
    robot geom (inside the 0.3 m cutoff, clear of the dampers' 0.1 m influence distance)."""
    robot.update(robot.q_home)
    ahead = robot.position(robot.hand_frame("left")) + np.array([0.2, 0.0, 0.0])
    first = Obstacle("ball0", "sphere", ahead, np.array([radius]))
    if count <= 1:
        return [first][:count]
    rng = np.random.default_rng(seed)
    model = mujoco.MjModel.from_xml_path(str(robot.description.mjcf_path))
    data = mujoco.MjData(model)
    data.qpos[:] = robot.q_home
    mujoco.mj_kinematics(model, data)
    arms = [f"{side}_{link}" for side in ("left", "right") for link in ("upper_arm", "forearm", "hand")]
    centres = np.array([data.geom(name).xpos for name in rng.choice(arms, 6 * count)])
    directions = rng.normal(size=centres.shape)
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    points = centres + directions * rng.uniform(0.1, 0.4, size=(len(centres), 1))
    candidates = [Obstacle(f"ball{i + 1}", "sphere", p, np.array([radius])) for i, p in enumerate(points)]
    scene = Scene(robot, candidates, self_collision=False)
    distance = dict(zip(scene.pairs, scene.pair_distances(robot.q_home), strict=True))  # +inf beyond the cutoff
    robot_geoms = {a for a, _ in scene.pairs}
    kept = [ob for ob in candidates if min(distance[g, ob.name] for g in robot_geoms) >= 0.12
            and min(distance[g, ob.name] for g in arms) <= 0.28]
    if len(kept) < count - 1:
        raise RuntimeError(f"only {len(kept)} of {count - 1} balls placed")
    return [first, *kept[: count - 1]]


def obstacle_scaling(robot: RobotModel, obstacles: Sequence[Obstacle], solver: str, dt: float) -> Problem:
    """``cup_pick`` with ``obstacles`` for the table and no self-collision pairs."""
    return cup_pick(robot, Scene(robot, obstacles, self_collision=False), solver, dt)


# -- runners: one tick per ``step`` --------------------------------------------------------------------------------


class Ours:
    """Our controller on one problem, one tick per ``step`` (the runner owns ``robot`` and the problem's scene:
    they keep this run's kinematics between its ticks); ``closest``: the smallest hand-table distance (m) after
    a tick, when ``push``; ``stages`` times every stage of each tick; ``floor`` times the kinematics, backend
    solve and Ruckig stages only (into ``floor.ticks``); ``apart``: ``step`` returns the tick less its Ruckig
    stage (and the stop guard within), which ``apart.ticks`` keeps, the whole ticks going to ``whole``.
    ``error``: the mean hand position error after each tick (m)."""

    def __init__(self, robot: RobotModel, problem: Problem, dt: float, push: float = 0.0,
                 stages: Stages | None = None, floor: Stages | None = None, apart: bool = False) -> None:
        self.ctl = Controller(robot, problem.tasks, problem.constraints, config=problem.config)
        if stages is not None:
            stages.instrument(self.ctl)
        if floor is not None:
            floor.wrap(robot, "update_checked", "kinematics")
            floor.wrap(self.ctl.qp._backend, "solve", "QP backend")
            floor.smoothing(self.ctl)
        self.apart = Stages() if apart else None
        if self.apart is not None:
            self.apart.smoothing(self.ctl)
        self.left, self.right, self.scene = problem.left, problem.right, problem.scene
        self.start_l, self.start_r = self.left.p_world_target.copy(), self.right.p_world_target.copy()
        self.robot, self.dt, self.push, self.stages, self.floor = robot, dt, push, stages, floor
        self.obstacles = next((c for c in problem.constraints if isinstance(c, ObstacleConstraint)), None)
        if push:
            self.hands = [i for i, (a, b) in enumerate(self.scene.pairs)
                          if b == "table" and a in ("left_hand", "right_hand")]
        self.q, self.dq, self.closest = robot.q_home.copy(), np.zeros(robot.nv), np.inf
        self.whole: list[float] = []
        self.error: list[float] = []
        self.pairs: list[int] = []  # pairs inside the scene's cutoff, per tick
        self.hand_error = HandError(robot)

    def step(self, k: int) -> float:
        """Tick k; returns its wall-clock time (s), less the Ruckig stage if ``apart``."""
        goal_l, goal_r = targets(self.start_l, self.start_r, k, self.dt)
        if self.push:
            goal_l = self.start_l + np.array([0.1, 0.0, -self.push * min(1.0, k / 200)])
        self.left.set_target(goal_l)
        self.right.set_target(goal_r)
        begin = time.perf_counter()
        cmd = self.ctl.tick(RobotState(t=k * self.dt, q=self.q, dq=self.dq))
        elapsed = time.perf_counter() - begin
        if self.stages is not None:
            self.stages.end_tick(elapsed)
        if self.floor is not None:
            self.floor.record()
        self.whole.append(elapsed)
        if self.apart is not None:
            self.apart.record()
            smoothing = self.apart.ticks[-1]
            elapsed -= smoothing["Ruckig"] + smoothing.get("obstacle stop guard", 0.0)
        if self.obstacles is not None:  # this tick's cached query: no new distance query
            self.pairs.append(int(self.obstacles.distances(self.robot).active.size))
        self.q, self.dq = cmd.q, cmd.dq
        self.error.append(self.hand_error(self.q, goal_l, goal_r))
        if self.push:
            query = self.scene.query(self.q)
            self.closest = min(self.closest, float(np.min(query.distance[self.hands])))
        return elapsed


class Theirs:
    """mink's solve_ik on ``model`` (the MJCF with the table), one tick per ``step``; ``collision``: with the
    hands-vs-table ``CollisionAvoidanceLimit``; ``closest`` (needs ``scene``) and ``error`` as in ``Ours``."""

    def __init__(self, robot: RobotModel, model: mujoco.MjModel, solver: str, dt: float, collision: bool = True,
                 scene: Scene | None = None, push: float = 0.0) -> None:
        self.configuration = mink.Configuration(model, q=robot.q_home.copy())
        self.frames = robot.hand_frame("left"), robot.hand_frame("right")
        self.left, self.right = (mink.FrameTask(f, "site", position_cost=10.0, orientation_cost=1.0, gain=0.05)
                                 for f in self.frames)
        self.posture = mink.PostureTask(model, cost=0.1, gain=0.05)
        self.posture.set_target(robot.q_home)
        for task in (self.left, self.right):
            task.set_target_from_configuration(self.configuration)
        self.start_l, self.start_r = (self.configuration.get_transform_frame_to_world(f, "site") for f in self.frames)
        names = robot.joint_names
        self.limits = [
            mink.ConfigurationLimit(model, min_distance_from_limits=0.01),
            mink.VelocityLimit(model, {n: float(v) for n, v in zip(names, robot.limits.velocity, strict=True)}),
        ]
        if collision:
            self.limits.append(mink.CollisionAvoidanceLimit(
                model, MINK_PAIRS, minimum_distance_from_collisions=MINK_MIN_DISTANCE,
                collision_detection_distance=MINK_DETECTION_DISTANCE))
        self.scene, self.solver, self.dt, self.push = scene, solver, dt, push
        if push:
            self.hands = [i for i, (a, b) in enumerate(scene.pairs)
                          if b == "table" and a in ("left_hand", "right_hand")]
        self.closest, self.failures = np.inf, 0
        self.error: list[float] = []
        self.hand_error = HandError(robot)

    def step(self, k: int) -> float:
        goal_l, goal_r = targets(self.start_l.translation(), self.start_r.translation(), k, self.dt)
        if self.push:
            goal_l = self.start_l.translation() + np.array([0.1, 0.0, -self.push * min(1.0, k / 200)])
        self.left.set_target(mink.SE3.from_rotation_and_translation(self.start_l.rotation(), goal_l))
        self.right.set_target(mink.SE3.from_rotation_and_translation(self.start_r.rotation(), goal_r))
        configuration = self.configuration
        begin = time.perf_counter()
        configuration.update()
        try:
            v = mink.solve_ik(configuration, [self.left, self.right, self.posture], self.dt, self.solver,
                              damping=1e-3, limits=self.limits)
        except mink.NoSolutionFound:  # proxqp calls some feasible problems infeasible (pitfalls.md)
            self.failures += 1
            v = np.zeros(configuration.model.nv)
        configuration.integrate_inplace(v, self.dt)
        elapsed = time.perf_counter() - begin
        self.error.append(self.hand_error(configuration.q, goal_l, goal_r))
        if self.push:
            query = self.scene.query(configuration.q.copy())
            self.closest = min(self.closest, float(np.min(query.distance[self.hands])))
        return elapsed


class Pink:
    """Pink's solve_ik on the placo problem (its own Pinocchio model of the MJCF), one tick per ``step``; costs,
    gains and damping as mink's; ``error`` as in ``Ours``."""

    def __init__(self, robot: RobotModel, solver: str, dt: float) -> None:
        model = robot.model  # the runner's own robot: Pink keeps its limits on the model object
        self.configuration = pink.Configuration(model, model.createData(), robot.q_home.copy())
        self.frames = robot.hand_frame("left"), robot.hand_frame("right")
        self.left, self.right = (pink.tasks.FrameTask(f, position_cost=10.0, orientation_cost=1.0, gain=0.05)
                                 for f in self.frames)
        self.posture = pink.tasks.PostureTask(cost=0.1, gain=0.05)
        self.posture.set_target(robot.q_home)
        for task in (self.left, self.right):
            task.set_target_from_configuration(self.configuration)
        self.start_l, self.start_r = (self.configuration.get_transform_frame_to_world(f) for f in self.frames)
        self.limits = [pink.limits.ConfigurationLimit(model), pink.limits.VelocityLimit(model, robot.limits.velocity)]
        self.solver, self.dt, self.failures = solver, dt, 0
        self.error: list[float] = []
        self.hand_error = HandError(robot)

    def step(self, k: int) -> float:
        goal_l, goal_r = targets(self.start_l.translation, self.start_r.translation, k, self.dt)
        self.left.set_target(pin.SE3(self.start_l.rotation, goal_l))
        self.right.set_target(pin.SE3(self.start_r.rotation, goal_r))
        configuration = self.configuration
        begin = time.perf_counter()
        configuration.update()
        try:
            v = pink.solve_ik(configuration, [self.left, self.right, self.posture], self.dt, self.solver,
                              damping=1e-3, limits=self.limits, safety_break=False)
        except pink.exceptions.NoSolutionFound:
            self.failures += 1
            v = np.zeros(configuration.model.nv)
        configuration.integrate_inplace(v, self.dt)
        elapsed = time.perf_counter() - begin
        self.error.append(self.hand_error(configuration.q, goal_l, goal_r))
        return elapsed


def interleaved(runners: Sequence[Any], ticks: int, block: int = 50) -> list[list[float]]:
    """Tick times (s) of each runner, the runners taking ``block`` ticks each in turn: the load of the shared
    machine drifts over seconds, which hits every runner alike, while each block keeps its own caches warm
    (one tick each in turn evicts the others' data and code and slows both libraries by ~1.5x)."""
    times: list[list[float]] = [[] for _ in runners]
    for start in range(0, ticks, block):
        for runner, out in zip(runners, times, strict=True):
            out.extend(runner.step(k) for k in range(start, min(start + block, ticks)))
    return times


# -- the runs --------------------------------------------------------------------------------------------------


def our_problem(name: str, robot: RobotModel, solver: str, args: argparse.Namespace) -> Problem:
    """The problem ``--problem`` names, on ``robot``."""
    if name == "cup-pick":
        return cup_pick(robot, Scene(robot, load_obstacles(TABLE)), solver, args.dt, args.relative)
    if name == "mink":
        return mink_equivalent(robot, Scene(robot, load_obstacles(TABLE), self_collision=False), solver, args.dt)
    if name == "equal-work":
        return equal_work(robot, solver, args.dt)
    return placo_problem(robot, solver, args.dt)


def breakdown(args: argparse.Namespace, warm: int) -> None:
    """Print the median time (us) of each stage of our tick on ``args.problem``, one column per solver."""
    solvers = args.solvers.split(",")
    columns = []
    for solver in solvers:
        stages = Stages()
        robot = RobotModel()
        interleaved([Ours(robot, our_problem(args.problem, robot, solver, args), args.dt, stages=stages)],
                    args.ticks)
        columns.append(stages.medians(warm))
    labels = [k for k in columns[0] if k != "tick"] + ["tick"]
    print(f"{'stage (median us)':<52}" + "".join(f"{s:>10}" for s in solvers))
    for label in labels:
        print(f"{label:<52}" + "".join(f"{c.get(label, 0.0):>10.1f}" for c in columns))


def solver_runs(solver: str, args: argparse.Namespace, warm: int) -> dict[str, Any]:
    """Every row of one solver, all runners interleaved; the measurements as a JSON-ready dict."""
    table_scene = Scene(RobotModel(), load_obstacles(TABLE), self_collision=False)  # mink's model, with the table
    robots = {name: RobotModel() for name in ("cup", "equivalent", "equal", "placo", "pink", "probe")}
    floor = Stages()
    cup = Ours(robots["cup"], cup_pick(robots["cup"], Scene(robots["cup"], load_obstacles(TABLE)), solver, args.dt,
                                       args.relative), args.dt)
    equivalent_scene = Scene(robots["equivalent"], load_obstacles(TABLE), self_collision=False)
    equivalent = Ours(robots["equivalent"], mink_equivalent(robots["equivalent"], equivalent_scene, solver, args.dt),
                      args.dt, floor=floor)
    equal = Ours(robots["equal"], equal_work(robots["equal"], solver, args.dt), args.dt, apart=True)
    placo = Ours(robots["placo"], placo_problem(robots["placo"], solver, args.dt), args.dt, apart=True)
    probe = robots["probe"]  # limits and frames only
    mink_eq = Theirs(probe, table_scene.model, solver, args.dt)
    mink_placo = Theirs(probe, mujoco.MjModel.from_xml_path(str(probe.description.mjcf_path)), solver, args.dt,
                        collision=False)
    pink_placo = Pink(robots["pink"], solver, args.dt)
    runners = [cup, equivalent, equal, mink_eq, placo, mink_placo, pink_placo]
    t_cup, t_equivalent, t_equal, t_mink, t_placo, t_mink_placo, t_pink = (
        stats(t[warm:]) for t in interleaved(runners, args.ticks))
    mink_median, placo_median = t_mink["median_us"], t_mink_placo["median_us"]
    parts = floor.medians(warm)
    floor_total = parts["kinematics"] + parts["QP backend"] + parts["Ruckig"]
    def errors(**runners: Ours | Theirs | Pink) -> dict[str, float]:
        return {name: 1e3 * float(np.mean(r.error)) for name, r in runners.items()}

    return {
        "cup_pick": {"ours": t_cup},
        "cup_pick_ratio": t_cup["median_us"] / mink_median,
        "mink_equivalent": {"ours": t_equivalent, "mink": t_mink, "mink_failures": mink_eq.failures,
                            "hand_error_mm": errors(ours=equivalent, mink=mink_eq)},
        "mink_equivalent_ratio": t_equivalent["median_us"] / mink_median,
        "equal_work": {"ours": t_equal, "ours_whole_tick": stats(equal.whole[warm:]),
                       "ruckig": equal.apart.stats("Ruckig", warm),
                       "stop_guard": equal.apart.stats("obstacle stop guard", warm),
                       "pairs": [f"{a}|{b}" for a, b in equal.scene.pairs], "cutoff_m": equal.scene.cutoff,
                       "hand_error_mm": errors(ours=equal)},
        "equal_work_ratio": t_equal["median_us"] / mink_median,
        "placo_problem": {"ours": t_placo, "mink": t_mink_placo, "pink": t_pink,
                          "ours_whole_tick": stats(placo.whole[warm:]), "ruckig": placo.apart.stats("Ruckig", warm),
                          "hand_error_mm": errors(ours=placo, mink=mink_placo, pink=pink_placo),
                          "failures": {"mink": mink_placo.failures, "pink": pink_placo.failures}},
        "placo_problem_ratio": t_placo["median_us"] / placo_median,
        "placo_problem_pink_ratio": t_pink["median_us"] / placo_median,
        "floor": {"kinematics_us": parts["kinematics"], "qp_backend_us": parts["QP backend"],
                  "ruckig_us": parts["Ruckig"], "stop_guard_us": parts.get("obstacle stop guard", 0.0),
                  "total_us": floor_total, "floor_over_mink_ratio": floor_total / mink_median},
    }


def scaling_runs(solver: str, args: argparse.Namespace, warm: int) -> dict[str, Any]:
    """The obstacle-scaling curve (``obstacle_scaling`` per count in ``OBSTACLE_COUNTS``), interleaved."""
    balls = arm_obstacles(RobotModel(), max(OBSTACLE_COUNTS))
    runners = []
    for count in OBSTACLE_COUNTS:
        robot = RobotModel()
        runners.append(Ours(robot, obstacle_scaling(robot, balls[:count], solver, args.dt), args.dt))
    counts: dict[str, dict[str, float]] = {}
    for count, runner, times in zip(OBSTACLE_COUNTS, runners, interleaved(runners, args.ticks), strict=True):
        counts[str(count)] = stats(times[warm:]) | {"pairs_in_cutoff": float(np.mean(runner.pairs[warm:]))}
    one = counts["1"]
    for row in counts.values():
        row["over_1_ratio"] = row["median_us"] / one["median_us"]
    top = counts[str(max(OBSTACLE_COUNTS))]
    per_pair = (top["median_us"] - one["median_us"]) / max(top["pairs_in_cutoff"] - one["pairs_in_cutoff"], 1e-9)
    first = one["median_us"] - counts["0"]["median_us"] - per_pair * (one["pairs_in_cutoff"] - 1.0)
    return {"solver": solver, "counts": counts, "ball_radius_m": 0.02,
            "obstacles_100_over_1_ratio": top["median_us"] / one["median_us"],
            "first_pair_us": first, "per_pair_us": per_pair}


def margin_run(args: argparse.Namespace) -> dict[str, float]:
    """The left hand pushed 0.3 m into the table in ours and mink's mink-equivalent problems."""
    robot, mink_robot = RobotModel(), RobotModel()
    scene = Scene(robot, load_obstacles(TABLE), self_collision=False)
    mink_scene = Scene(mink_robot, load_obstacles(TABLE), self_collision=False)
    push = [Ours(robot, mink_equivalent(robot, scene, "daqp", args.dt), args.dt, push=0.3),
            Theirs(mink_robot, mink_scene.model, "daqp", args.dt, scene=mink_scene, push=0.3)]
    interleaved(push, min(400, args.ticks))
    return {"ours_closest_mm": 1e3 * push[0].closest, "mink_closest_mm": 1e3 * push[1].closest}


def row(label: str, solver: str, s: dict[str, float], ratio: float | None = None) -> None:
    tail = f"{ratio:>9.2f}" if ratio is not None else f"{'':>9}"
    print(f"{label:<34}{solver:<8}{s['median_us']:>11.1f}{s['p95_us']:>10.1f}{s['p99_us']:>10.1f}{tail}"
          f"{s['p99_over_median_ratio']:>9.2f}")


def report(solver: str, r: dict[str, Any]) -> None:
    """Print one solver's rows (``solver_runs``)."""
    row("cup-pick (ours)", solver, r["cup_pick"]["ours"], r["cup_pick_ratio"])
    eq = r["mink_equivalent"]
    row("mink-equivalent (ours)", solver, eq["ours"], r["mink_equivalent_ratio"])
    row("mink-equivalent (mink)", solver, eq["mink"])
    print(f"  mink-equivalent mean hand position error: ours {eq['hand_error_mm']['ours']:.2f} mm, mink "
          f"{eq['hand_error_mm']['mink']:.2f} mm; equal-work ours {r['equal_work']['hand_error_mm']['ours']:.2f} mm")
    if eq["mink_failures"]:
        print(f"  (mink with {solver}: {eq['mink_failures']} solves failed)")
    ew = r["equal_work"]
    row("equal-work (ours, less Ruckig)", solver, ew["ours"], r["equal_work_ratio"])
    print(f"  equal-work apart (medians): Ruckig {ew['ruckig']['median_us']:.1f} us, obstacle stop guard "
          f"{ew['stop_guard']['median_us']:.1f} us; the whole tick {ew['ours_whole_tick']['median_us']:.1f} us")
    pp = r["placo_problem"]
    row("placo-problem (ours, less Ruckig)", solver, pp["ours"], r["placo_problem_ratio"])
    row("placo-problem (mink)", solver, pp["mink"])
    row("placo-problem (pink)", solver, pp["pink"], r["placo_problem_pink_ratio"])
    err = pp["hand_error_mm"]
    print(f"  placo-problem mean hand position error: ours {err['ours']:.2f} mm, mink {err['mink']:.2f} mm, "
          f"pink {err['pink']:.2f} mm; ours' Ruckig (left out) {pp['ruckig']['median_us']:.1f} us")
    if any(pp["failures"].values()):
        print(f"  (placo-problem failed solves: {pp['failures']})")
    print(f"  {PLACO_NOTE} (a constant: placo pins Pinocchio 3.8 and is not installed here)")
    f = r["floor"]
    print(f"  floor of ours on mink-equivalent: kinematics {f['kinematics_us']:.1f} + {solver} "
          f"{f['qp_backend_us']:.1f} + Ruckig {f['ruckig_us']:.1f} = {f['total_us']:.1f} us = "
          f"{f['floor_over_mink_ratio']:.2f} x mink's median; besides, the obstacle stop guard "
          f"{f['stop_guard_us']:.1f} us")


def report_scaling(s: dict[str, Any]) -> None:
    print(f"obstacle scaling (cup-pick tick, {s['solver']}, balls near the arms, no self-collision):")
    print(f"{'balls':>7}{'median us':>11}{'p95 us':>10}{'p99 us':>10}{'pairs':>8}{'x 1 ball':>10}")
    for count, c in s["counts"].items():
        print(f"{count:>7}{c['median_us']:>11.1f}{c['p95_us']:>10.1f}{c['p99_us']:>10.1f}"
              f"{c['pairs_in_cutoff']:>8.1f}{c['over_1_ratio']:>10.2f}")
    print(f"  estimate: the first pair inside the cutoff {s['first_pair_us']:.1f} us, each further pair "
          f"{s['per_pair_us']:.2f} us (medians; 'pairs': mean pairs inside the cutoff per tick)")


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=2000)
    parser.add_argument("--solvers", default="daqp,osqp,proxqp")
    parser.add_argument("--dt", type=float, default=0.01)
    parser.add_argument("--relative", action="store_true", help="cup-pick with a RelativeFrameTask")
    parser.add_argument("--breakdown", action="store_true", help="median time of each stage of our tick")
    parser.add_argument("--problem", choices=("cup-pick", "mink", "equal-work", "placo"), default="cup-pick",
                        help="the problem of --breakdown (mink: mink-equivalent)")
    parser.add_argument("--json", type=Path, help="write every measurement to this file as one JSON object")
    args = parser.parse_args(argv)
    warnings.filterwarnings("ignore", module="qpsolvers")  # mink's OSQP path converts dense matrices each call
    logging.disable(logging.WARNING)  # Pink logs every tick that ends 1e-5 rad past a limit: not in its tick time
    warm = min(WARM, args.ticks // 2)
    if args.breakdown:
        breakdown(args, warm)
        return
    solvers = args.solvers.split(",")
    result: dict[str, Any] = {"ticks": args.ticks, "warm_ticks": warm, "dt": args.dt, "relative": args.relative,
                              "placo_note": PLACO_NOTE, "solvers": {}}
    print(f"{'problem':<34}{'solver':<8}{'median us':>11}{'p95 us':>10}{'p99 us':>10}{'x mink':>9}{'p99/med':>9}")
    for solver in solvers:
        result["solvers"][solver] = runs = solver_runs(solver, args, warm)
        report(solver, runs)
    result["obstacles"] = scaling = scaling_runs(solvers[0], args, warm)
    report_scaling(scaling)
    result["margin"] = margin = margin_run(args)
    print(f"margin 10 mm, hand pushed 0.3 m into the table: closest hand-table distance ours "
          f"{margin['ours_closest_mm']:.1f} mm, mink {margin['mink_closest_mm']:.1f} mm")
    if args.json is not None:
        args.json.write_text(json.dumps(result, indent=1, allow_nan=False) + "\n")
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
