"""Benchmark of the full control tick, against mink's ``solve_ik`` on the closest equivalent problem.

Usage: python tools/bench_tick.py [--ticks N] [--solvers daqp,osqp,proxqp] [--dt 0.01] [--relative] [--breakdown]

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

Prints median, p95 and p99 of the tick in microseconds, and our/mink ratios. Timing only: no assertions.
``--breakdown``: instead, the median wall-clock time of each stage of the cup-pick tick per solver (kinematics
update, each task's objective, each constraint hook, the rest of the QP assembly, the backend solve, the
violation check, Ruckig, the rest of the command, the rest of the tick), timed with ``perf_counter`` wrappers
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
from wbc.obstacles import Scene, load_obstacles
from wbc.robot import RobotModel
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
        t["tick (rest)"] = total - t["update"] - t["command"] - hooks - t["QP assembly (rest)"] - t[
            "backend solve"] - t["violation check"] - t["QP solve (rest)"]
        del t["command"]
        t["tick"] = total
        self.ticks.append(t)

    def medians(self, warm: int) -> dict[str, float]:
        ticks = self.ticks[warm:]
        return {k: float(np.median([1e6 * t.get(k, 0.0) for t in ticks])) for k in ticks[0]}


def ours(robot: RobotModel, scene: Scene, solver: str, ticks: int, dt: float, problem: str,
         relative: bool = False, push: float = 0.0, stages: Stages | None = None) -> tuple[list[float], float]:
    """Run our controller; returns the tick times (s) and the smallest hand-table distance (m); ``stages``
    times every stage of each tick."""
    q = robot.q_home.copy()
    robot.update(q)
    left = FrameTask(robot, "left", position_weight=100.0, orientation_weight=1.0, gain=0.05)
    right = FrameTask(robot, "right", position_weight=100.0, orientation_weight=1.0, gain=0.05)
    for task in (left, right):
        task.set_target_from_configuration(robot)
    start_l, start_r = left.p_world_target.copy(), right.p_world_target.copy()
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
    ctl = Controller(robot, tasks, constraints, config=config)
    if stages is not None:
        stages.instrument(ctl)
    hands = [i for i, (a, b) in enumerate(scene.pairs) if b == "table" and a in ("left_hand", "right_hand")]
    dq, times, closest = np.zeros_like(q), [], np.inf
    for k in range(ticks):
        goal_l, goal_r = targets(start_l, start_r, k, dt)
        if push:
            goal_l = start_l + np.array([0.1, 0.0, -push * min(1.0, k / 200)])
        left.set_target(goal_l)
        right.set_target(goal_r)
        begin = time.perf_counter()
        cmd = ctl.tick(RobotState(t=k * dt, q=q, dq=dq))
        times.append(time.perf_counter() - begin)
        if stages is not None:
            stages.end_tick(times[-1])
        q, dq = cmd.q, cmd.dq
        if push:
            query = scene.query(q)
            closest = min(closest, float(np.min(query.distance[hands])))
    return times, closest


def theirs(robot: RobotModel, scene: Scene, solver: str, ticks: int, dt: float, push: float = 0.0
           ) -> tuple[list[float], float]:
    """Run mink's solve_ik on the same MJCF and table; same return values as ``ours``."""
    model = scene.model
    configuration = mink.Configuration(model, q=robot.q_home.copy())
    left = mink.FrameTask(robot.hand_frame("left"), "site", position_cost=10.0, orientation_cost=1.0, gain=0.05)
    right = mink.FrameTask(robot.hand_frame("right"), "site", position_cost=10.0, orientation_cost=1.0, gain=0.05)
    posture = mink.PostureTask(model, cost=0.1, gain=0.05)
    posture.set_target(robot.q_home)
    for task in (left, right):
        task.set_target_from_configuration(configuration)
    start_l = configuration.get_transform_frame_to_world(robot.hand_frame("left"), "site")
    start_r = configuration.get_transform_frame_to_world(robot.hand_frame("right"), "site")
    names = robot.joint_names
    limits = [
        mink.ConfigurationLimit(model, min_distance_from_limits=0.01),
        mink.VelocityLimit(model, {n: float(v) for n, v in zip(names, robot.limits.velocity, strict=True)}),
        mink.CollisionAvoidanceLimit(model, [(HAND_GEOMS, ["table"])], minimum_distance_from_collisions=0.01,
                                     collision_detection_distance=0.1),
    ]
    hands = [i for i, (a, b) in enumerate(scene.pairs) if b == "table" and a in ("left_hand", "right_hand")]
    times, closest, failures = [], np.inf, 0
    for k in range(ticks):
        goal_l, goal_r = targets(start_l.translation(), start_r.translation(), k, dt)
        if push:
            goal_l = start_l.translation() + np.array([0.1, 0.0, -push * min(1.0, k / 200)])
        left.set_target(mink.SE3.from_rotation_and_translation(start_l.rotation(), goal_l))
        right.set_target(mink.SE3.from_rotation_and_translation(start_r.rotation(), goal_r))
        begin = time.perf_counter()
        configuration.update()
        try:
            v = mink.solve_ik(configuration, [left, right, posture], dt, solver, damping=1e-3, limits=limits)
        except mink.NoSolutionFound:  # proxqp calls some feasible problems infeasible (pitfalls.md)
            failures += 1
            v = np.zeros(model.nv)
        configuration.integrate_inplace(v, dt)
        times.append(time.perf_counter() - begin)
        if push:
            query = scene.query(configuration.q.copy())
            closest = min(closest, float(np.min(query.distance[hands])))
    if failures:
        print(f"  (mink with {solver}: {failures} of {ticks} solves failed)")
    return times, closest


def breakdown(robot: RobotModel, scene: Scene, args: argparse.Namespace, warm: int) -> None:
    """Print the median time (us) of each stage of the cup-pick tick, one column per solver."""
    solvers = args.solvers.split(",")
    columns = []
    for solver in solvers:
        stages = Stages()
        ours(robot, scene, solver, args.ticks, args.dt, "cup-pick", args.relative, stages=stages)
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
    parser.add_argument("--breakdown", action="store_true", help="median time of each stage of the cup-pick tick")
    args = parser.parse_args()
    warnings.filterwarnings("ignore", module="qpsolvers")  # mink's OSQP path converts dense matrices each call
    robot = RobotModel()
    scene = Scene(robot, load_obstacles(TABLE))
    # mink's limit checks only the listed pairs: give ours the robot-table pairs only, no self-collision.
    table_only = Scene(robot, load_obstacles(TABLE), self_collision=False)
    warm = 100
    if args.breakdown:
        breakdown(robot, scene, args, warm)
        return
    print(f"{'problem':<28}{'solver':<8}{'median us':>11}{'p95 us':>10}{'p99 us':>10}{'ours/mink':>11}")
    for solver in args.solvers.split(","):
        t, _ = ours(robot, scene, solver, args.ticks, args.dt, "cup-pick", args.relative)
        med, p95, p99 = stats(t[warm:])
        print(f"{'cup-pick (ours)':<28}{solver:<8}{med:>11.1f}{p95:>10.1f}{p99:>10.1f}{'':>11}")
        t_ours, _ = ours(robot, table_only, solver, args.ticks, args.dt, "mink")
        t_mink, _ = theirs(robot, table_only, solver, args.ticks, args.dt)
        o, m = stats(t_ours[warm:]), stats(t_mink[warm:])
        print(f"{'mink-equivalent (ours)':<28}{solver:<8}{o[0]:>11.1f}{o[1]:>10.1f}{o[2]:>10.1f}{o[0] / m[0]:>11.2f}")
        print(f"{'mink-equivalent (mink)':<28}{solver:<8}{m[0]:>11.1f}{m[1]:>10.1f}{m[2]:>10.1f}")
    _, d_ours = ours(robot, table_only, "daqp", 400, args.dt, "mink", push=0.3)
    _, d_mink = theirs(robot, table_only, "daqp", 400, args.dt, push=0.3)
    print(f"margin 10 mm, hand pushed 0.3 m into the table: closest hand-table distance ours {1e3 * d_ours:.1f} mm, "
          f"mink {1e3 * d_mink:.1f} mm")


if __name__ == "__main__":
    main()
