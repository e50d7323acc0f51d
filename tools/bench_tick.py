"""Benchmark of the full control tick, against mink's ``solve_ik`` on the closest equivalent problem.

Usage: python tools/bench_tick.py [--ticks N] [--solvers daqp,osqp,proxqp] [--dt 0.01] [--relative]
                                  [--breakdown [--problem cup-pick|mink]]

Problems (same MJCF, same table, the hands' targets moving every tick, a perfect plant q_next = command.q):
- ``cup-pick``: our full tick (kinematics, tasks, QP, Ruckig) with two FrameTasks (or ``--relative``: the left
  FrameTask and a RelativeFrameTask), the ellipsoid alignment task, posture and damping, joint limits with the
  Chan–Dubey metric, velocity and acceleration limits, obstacle and self-collision dampers against the table
  and the non-holonomic base.
- ``mink-equivalent``: two FrameTasks, posture, position limits, velocity limits and a hands-vs-table collision
  limit, in both libraries (mink: ``ConfigurationLimit``, ``VelocityLimit``, ``CollisionAvoidanceLimit``;
  mink's time is ``Configuration.update`` + ``solve_ik`` + ``integrate_inplace``, ours is ``Controller.tick``).
- ``margin``: the left hand's target is pushed 0.3 m down through the table with a 10 mm margin in both
  libraries; prints the smallest hand-table distance each one reaches.

The runs alternate in blocks of 50 ticks, so a change of machine load (these machines are shared) hits both
libraries alike and the ratio stays meaningful. Prints median, p95 and p99 of the tick in microseconds, the
our/mink ratio, and the floor of our tick on the mink-equivalent problem: the medians of its three stages
that no Python-level work can remove (Pinocchio kinematics, the daqp call on the assembled QP, the Ruckig
update), timed inside the same ticks, with their ratio to mink's tick. Timing only: no assertions.
``--breakdown``: instead, the median wall-clock time of each stage of our tick (cup-pick, or mink-equivalent
with ``--problem mink``) per solver (kinematics
update, each task's objective, each constraint hook, the rest of the QP assembly, the backend solve, the
violation check, Ruckig, the obstacle stop guard the smoother calls, the rest of the command, the rest of the
tick), timed with ``perf_counter`` wrappers
around the stages' methods; the wrappers add ~0.2 us per timed call, so the stages sum to a bit more than the
unwrapped tick.
"""

from __future__ import annotations

import argparse
import time
import warnings
from pathlib import Path

import mink
import numpy as np

from wbc.constraints import JointLimitConstraint, VelocityLimit
from wbc.constraints.obstacles import ObstacleConstraint
from wbc.controller import Controller, ControllerConfig, standard_constraints
from wbc.obstacles import load_obstacles
from wbc.robot import RobotModel
from wbc.scene import Scene
from wbc.state import RobotState
from wbc.tasks import DampingTask, FrameTask, PostureTask, RelativeFrameTask
from wbc.tasks.ellipsoid_alignment import EllipsoidAlignmentTask

TABLE = Path(__file__).resolve().parents[1] / "scenarios" / "obstacles" / "table.toml"
HAND_GEOMS = ["left_hand", "left_forearm", "right_hand", "right_forearm"]


def stats(samples_s: list[float]) -> tuple[float, float, float]:
    us = 1e6 * np.asarray(samples_s)
    return float(np.median(us)), float(np.percentile(us, 95)), float(np.percentile(us, 99))


def targets(start_l: np.ndarray, start_r: np.ndarray, k: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Hand targets moving every tick: a slow 5 cm circle ahead of each hand."""
    t = k * dt
    offset = 0.05 * np.array([np.sin(t), np.cos(t) - 1.0, 0.5 * np.sin(2 * t)])
    return start_l + offset, start_r + offset * np.array([1.0, -1.0, 1.0])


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
            for hook in ("compute_metric", "compute_bounds", "compute_qp_inequalities", "compute_qp_equalities",
                         "observe"):
                self.wrap(con, hook, f"{name}.{hook.removeprefix('compute_')}")
        self.wrap(ctl.robot, "update_checked", "update")
        self.wrap(ctl.qp, "build", "QP build")
        self.wrap(ctl.qp, "solve", "QP solve")
        self.wrap(ctl.qp._backend, "solve", "backend solve")
        self.wrap(ctl.qp, "_row_violation", "violation check")
        self.wrap(ctl.smoother, "follow", "Ruckig")
        self.wrap(ctl, "_stop_guard", "obstacle stop guard")  # called inside follow: its own row
        self.wrap(ctl, "_command", "command")

    def end_tick(self, total: float) -> None:
        t = dict(self.tick)
        self.tick.clear()
        hooks = sum(v for k, v in t.items() if k.startswith("task ") or k.split(".")[-1] in
                    ("metric", "bounds", "qp_inequalities", "qp_equalities"))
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


class Ours:
    """Our controller on one problem, one tick per ``step`` (the runner owns ``robot`` and ``scene``: they
    keep this run's kinematics between its ticks); ``closest``: the smallest hand-table distance (m)
    after a tick, when ``push``; ``stages`` times every stage of each tick; ``floor`` times the kinematics,
    backend solve and Ruckig stages only (into ``floor.ticks``)."""

    def __init__(self, robot: RobotModel, scene: Scene, solver: str, dt: float, problem: str,
                 relative: bool = False, push: float = 0.0, stages: Stages | None = None,
                 floor: Stages | None = None) -> None:
        robot.update(robot.q_home)
        left = FrameTask(robot, "left", position_weight=100.0, orientation_weight=1.0, gain=0.05)
        right = FrameTask(robot, "right", position_weight=100.0, orientation_weight=1.0, gain=0.05)
        for task in (left, right):
            task.set_target_from_configuration(robot)
        self.start_l, self.start_r = left.p_world_target.copy(), right.p_world_target.copy()
        posture = PostureTask(robot, weight=1e-2, gain=0.05)
        if problem == "cup-pick":
            config = ControllerConfig(dt=dt, solver=solver, diagnostics_every=0)
            align = EllipsoidAlignmentTask(robot, "left", axis_weight=1.0, elongation_weight=1.0, gain=0.05)
            align.set_direction(np.array([0.0, 1.0, 0.0]))
            second = right
            if relative:
                second = RelativeFrameTask(robot, position_weight=100.0, orientation_weight=1.0, gain=0.05)
                second.set_target_from_configuration(robot)
            tasks = [left, second, align, posture, DampingTask(robot, 0.3)]
            constraints = standard_constraints(robot, config, scene)
        else:
            config = ControllerConfig.from_dict({"dt": dt, "solver": solver, "diagnostics_every": 0,
                                                 "obstacles": {"stop_distance": 0.01}})
            tasks = [left, right, posture]
            ob = config.obstacles
            constraints = [VelocityLimit(robot), JointLimitConstraint(robot, weighting=False),
                           ObstacleConstraint(scene, ob.influence_distance, ob.stop_distance, ob.gain,
                                              self_collision=False, weighting=False, lag_margin=ob.lag_margin,
                                              deceleration=ob.deceleration, jerk=ob.jerk)]
        self.ctl = Controller(robot, tasks, constraints, config=config)
        if stages is not None:
            stages.instrument(self.ctl)
        if floor is not None:
            floor.wrap(robot, "update_checked", "kinematics")
            floor.wrap(self.ctl.qp._backend, "solve", "QP backend")
            floor.wrap(self.ctl.smoother, "follow", "Ruckig")
            floor.wrap(self.ctl, "_stop_guard", "obstacle stop guard")
        self.robot, self.scene, self.left, self.right = robot, scene, left, right
        self.dt, self.push, self.stages, self.floor = dt, push, stages, floor
        self.hands = [i for i, (a, b) in enumerate(scene.pairs) if b == "table" and a in ("left_hand", "right_hand")]
        self.q, self.dq, self.closest = robot.q_home.copy(), np.zeros(robot.nv), np.inf

    def step(self, k: int) -> float:
        """Tick k; returns its wall-clock time (s)."""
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
        self.q, self.dq = cmd.q, cmd.dq
        if self.push:
            query = self.scene.query(self.q)
            self.closest = min(self.closest, float(np.min(query.distance[self.hands])))
        return elapsed


class Theirs:
    """mink's solve_ik on the same MJCF and table, one tick per ``step``; ``closest`` as in ``Ours``."""

    def __init__(self, robot: RobotModel, scene: Scene, solver: str, dt: float, push: float = 0.0) -> None:
        model = scene.model
        self.configuration = mink.Configuration(model, q=robot.q_home.copy())
        frame_l, frame_r = robot.hand_frame("left"), robot.hand_frame("right")
        self.left = mink.FrameTask(frame_l, "site", position_cost=10.0, orientation_cost=1.0, gain=0.05)
        self.right = mink.FrameTask(frame_r, "site", position_cost=10.0, orientation_cost=1.0, gain=0.05)
        self.posture = mink.PostureTask(model, cost=0.1, gain=0.05)
        self.posture.set_target(robot.q_home)
        for task in (self.left, self.right):
            task.set_target_from_configuration(self.configuration)
        self.start_l = self.configuration.get_transform_frame_to_world(frame_l, "site")
        self.start_r = self.configuration.get_transform_frame_to_world(frame_r, "site")
        names = robot.joint_names
        self.limits = [
            mink.ConfigurationLimit(model, min_distance_from_limits=0.01),
            mink.VelocityLimit(model, {n: float(v) for n, v in zip(names, robot.limits.velocity, strict=True)}),
            mink.CollisionAvoidanceLimit(model, [(HAND_GEOMS, ["table"])], minimum_distance_from_collisions=0.01,
                                         collision_detection_distance=0.1),
        ]
        self.scene, self.solver, self.dt, self.push = scene, solver, dt, push
        self.hands = [i for i, (a, b) in enumerate(scene.pairs) if b == "table" and a in ("left_hand", "right_hand")]
        self.closest, self.failures = np.inf, 0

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
        if self.push:
            query = self.scene.query(configuration.q.copy())
            self.closest = min(self.closest, float(np.min(query.distance[self.hands])))
        return elapsed


def interleaved(runners: list, ticks: int, block: int = 50) -> list[list[float]]:
    """Tick times (s) of each runner, the runners taking ``block`` ticks each in turn: the load of the shared
    machine drifts over seconds, which hits every runner alike, while each block keeps its own caches warm
    (one tick each in turn evicts the others' data and code and slows both libraries by ~1.5x)."""
    times: list[list[float]] = [[] for _ in runners]
    for start in range(0, ticks, block):
        for runner, out in zip(runners, times, strict=True):
            out.extend(runner.step(k) for k in range(start, min(start + block, ticks)))
    return times


def breakdown(robot: RobotModel, scene: Scene, args: argparse.Namespace, warm: int) -> None:
    """Print the median time (us) of each stage of our tick on ``args.problem``, one column per solver."""
    solvers = args.solvers.split(",")
    columns = []
    for solver in solvers:
        stages = Stages()
        interleaved([Ours(robot, scene, solver, args.dt, args.problem, args.relative, stages=stages)], args.ticks)
        columns.append(stages.medians(warm))
    labels = [k for k in columns[0] if k != "tick"] + ["tick"]
    print(f"{'stage (median us)':<52}" + "".join(f"{s:>10}" for s in solvers))
    for label in labels:
        print(f"{label:<52}" + "".join(f"{c.get(label, 0.0):>10.1f}" for c in columns))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=2000)
    parser.add_argument("--solvers", default="daqp,osqp,proxqp")
    parser.add_argument("--dt", type=float, default=0.01)
    parser.add_argument("--relative", action="store_true", help="cup-pick with a RelativeFrameTask")
    parser.add_argument("--breakdown", action="store_true", help="median time of each stage of our tick")
    parser.add_argument("--problem", choices=("cup-pick", "mink"), default="cup-pick",
                        help="the problem of --breakdown: cup-pick or mink-equivalent")
    args = parser.parse_args()
    warnings.filterwarnings("ignore", module="qpsolvers")  # mink's OSQP path converts dense matrices each call
    def robot_and_scenes() -> tuple[RobotModel, Scene, Scene]:
        """A robot model with the table scene and (as mink's limit checks only the listed pairs) the
        robot-table pairs alone, without self-collision."""
        robot = RobotModel()
        return robot, Scene(robot, load_obstacles(TABLE)), Scene(robot, load_obstacles(TABLE), self_collision=False)

    warm = 100
    if args.breakdown:
        robot, scene, table_only = robot_and_scenes()
        breakdown(robot, scene if args.problem == "cup-pick" else table_only, args, warm)
        return
    print(f"{'problem':<28}{'solver':<8}{'median us':>11}{'p95 us':>10}{'p99 us':>10}{'ours/mink':>11}")
    for solver in args.solvers.split(","):
        floor = Stages()
        (robot_c, scene, _), (robot_m, _, table_only) = robot_and_scenes(), robot_and_scenes()
        runners = [Ours(robot_c, scene, solver, args.dt, "cup-pick", args.relative),
                   Ours(robot_m, table_only, solver, args.dt, "mink", floor=floor),
                   Theirs(robot_m, table_only, solver, args.dt)]
        t_cup, t_ours, t_mink = (stats(t[warm:]) for t in interleaved(runners, args.ticks))
        print(f"{'cup-pick (ours)':<28}{solver:<8}{t_cup[0]:>11.1f}{t_cup[1]:>10.1f}{t_cup[2]:>10.1f}{'':>11}")
        print(f"{'mink-equivalent (ours)':<28}{solver:<8}{t_ours[0]:>11.1f}{t_ours[1]:>10.1f}{t_ours[2]:>10.1f}"
              f"{t_ours[0] / t_mink[0]:>11.2f}")
        print(f"{'mink-equivalent (mink)':<28}{solver:<8}{t_mink[0]:>11.1f}{t_mink[1]:>10.1f}{t_mink[2]:>10.1f}")
        if runners[2].failures:
            print(f"  (mink with {solver}: {runners[2].failures} of {args.ticks} solves failed)")
        parts = floor.medians(warm)
        total = parts["kinematics"] + parts["QP backend"] + parts["Ruckig"]
        print(f"  floor of ours on mink-equivalent: kinematics {parts['kinematics']:.1f} + {solver} "
              f"{parts['QP backend']:.1f} + Ruckig {parts['Ruckig']:.1f} = {total:.1f} us = "
              f"{total / t_mink[0]:.2f} x mink's median; besides, the obstacle stop guard "
              f"{parts.get('obstacle stop guard', 0.0):.1f} us")
    robot, _, table_only = robot_and_scenes()
    push = [Ours(robot, table_only, "daqp", args.dt, "mink", push=0.3),
            Theirs(robot, table_only, "daqp", args.dt, push=0.3)]
    interleaved(push, 400)
    print(f"margin 10 mm, hand pushed 0.3 m into the table: closest hand-table distance ours "
          f"{1e3 * push[0].closest:.1f} mm, mink {1e3 * push[1].closest:.1f} mm")


if __name__ == "__main__":
    main()
