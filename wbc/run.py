"""Running a scenario (``wbc run``; the file format is ``wbc.scenario``'s): preparation, the phase controller,
the run through ``wbc.loop`` on a backend, its metrics and what it writes.

**Preparation** (``prepare``), before the robot moves, so every input error surfaces before anything is
written or moved: each phase's paths are checked against the obstacles (``check_clearance``) and for reach
(``check_reachable``, IK from the configuration predicted at the phase start); in plan mode the lead hand's
path is planned (``wbc.planner.plan_path``) from that configuration, and its end predicts the next phase's
start. The static ceiling S* of each lead path comes with its plan (reactive: ``wbc.ceiling`` at the
planner's knots). Where the robot will not already be where a path phase starts (the first phase, or a plan
that starts elsewhere in the null space), an ``approach`` stage brings the joints there first: a jerk-limited
move at rest (``wbc.smoothing.JointMove``, Ruckig) at ``APPROACH_SHARE`` of the limits.

**The phase controller** (``ScenarioController``, a ``wbc.loop.TickController``) keeps one ``Controller``, so
the jerk-limited smoother carries its state across stage boundaries, and gives it each stage's tasks at the
stage's first tick: per hand with a path its ``wbc.tracking.HandFollower`` (plan or reactive); per held hand a
pose ``FrameTask`` at its pose at the stage start; ``relative``: a ``RelativeFrameTask`` holding the right hand
in the left hand's frame; the base's ``BaseTask`` toward its goal or at its velocity, or a heavy posture that
holds it; a light posture on every other joint, and damping. Grasps and releases go to the simulation
(``attach`` / ``detach``) at the stage start. It records what the metrics and plots need (``wbc.record``).

**Outputs** (``write_outputs``): ``metrics.json`` (``METRIC_KEYS``), ``log.mcap`` (the loop's tick log),
``scenario.json`` (the resolved scenario: ``wbc run DIR/scenario.json`` repeats the run), ``params.json``
(the run's options), ``record.npz`` and the PNG plots (``wbc.plots``).
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from wbc.analysis.extended import conventional_and_proposed
from wbc.analysis.similarity import major_axis, similarity_index
from wbc.backends.open import open_backend
from wbc.controller import Controller
from wbc.controller_config import standard_constraints
from wbc.differential_drive import base_twist_from_world, to_world
from wbc.errors import ConfigError, InputError
from wbc.ik import HandProblem
from wbc.loop import LoopConfig, LoopResult, run_loop
from wbc.overlays import OverlayFrame, OverlayOptions, closest_obstacle, draw, hand_view
from wbc.paths import PathSamples, check_clearance, check_reachable
from wbc.planner import Plan, knot_ceiling, plan_path
from wbc.record import SIDES, HandRecord, RunRecord
from wbc.robot import Chain, RobotModel
from wbc.scenario import Phase, Scenario
from wbc.scene import Scene
from wbc.smoothing import JointMove
from wbc.state import Command, RobotState
from wbc.tasks import BaseTask, DampingTask, FrameTask, PostureTask, RelativeFrameTask
from wbc.tracking import HandFollower

APPROACH_SHARE = 0.5  # of the joints' velocity, acceleration and jerk limits, for approach moves
APPROACH_TOLERANCE = 0.02  # rad: a stage starting within this of the predicted configuration needs no approach
APPROACH_SETTLE = 0.3  # s held at the end of an approach
STILL_HAND = 0.01  # m: a hand an approach moves less than this is held where it is
CORNER_WINDOW = 0.15  # s either side of a path corner for corner_s_min
LIMIT_TOLERANCE = 1e-3  # rad a measured joint may sit beyond its limit before it counts as a violation
METRIC_KEYS = ("scenario", "mode", "backend", "ticks", "duration_s", "s_index_min", "s_index_p05", "s_index_median",
               "s_ceiling_p05", "s_gap_p05", "anisotropy_median", "corner_s_min", "max_tracking_error_m",
               "p95_tracking_error_m", "rms_tracking_error_m", "min_obstacle_distance_m", "min_self_distance_m",
               "joint_limit_violations", "collisions", "qp_failures", "relaxed_ticks",
               "manipulability_conventional_mean", "manipulability_proposed_mean", "tick_time_us_median",
               "tick_time_us_p99", "deadline_misses")


@dataclass
class Stage:
    """A scenario phase as run, or an approach before one. ``start`` s since the run's start; an approach's
    ``goal`` (nq,) for its ``joints`` (indices; the
    move itself is planned from the measured configuration when the stage begins); ``plans`` side -> ``Plan``;
    ``ceiling`` side -> (t (K,) s in stage time, S* (K,))."""

    name: str
    start: float
    duration: float
    phase: Phase | None = None
    goal: np.ndarray | None = None
    joints: np.ndarray | None = None
    plans: dict[str, Plan] = field(default_factory=dict)
    ceiling: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)

    @property
    def end(self) -> float:
        return self.start + self.duration


def initial_configuration(scenario: Scenario, robot: RobotModel) -> np.ndarray:
    """The configuration (nq,) the scenario starts from: home with its ``start.q`` joints, the base at 0."""
    try:
        return robot.q_from_dict(scenario.start_q, base=robot.q_home)
    except (ConfigError, InputError) as exc:
        raise ConfigError(f"{scenario.source}: start: {exc}") from None


def _where(scenario: Scenario, index: int, side: str) -> str:
    return f"{scenario.source}: phases[{index}] ({scenario.phases[index].name!r}).{side}"


def joint_move(robot: RobotModel, joints: np.ndarray, q_from: np.ndarray, q_to: np.ndarray) -> JointMove:
    """The approach move of ``joints`` (indices) from q_from to q_to (nq,) at ``APPROACH_SHARE`` of the limits."""
    lim, share = robot.limits, APPROACH_SHARE
    return JointMove(q_from[joints], q_to[joints], share * lim.velocity[joints], share * lim.acceleration[joints],
                     share * lim.jerk[joints])


def _approach(name: str, start: float, q_from: np.ndarray, q_to: np.ndarray, joints: np.ndarray,
              robot: RobotModel) -> Stage | None:
    """The approach stage moving ``joints`` from q_from to q_to (nq,), or None when they are already within
    ``APPROACH_TOLERANCE``; its duration from the predicted q_from."""
    if np.abs(q_to[joints] - q_from[joints]).max() <= APPROACH_TOLERANCE:
        return None
    move = joint_move(robot, joints, q_from, q_to)
    return Stage(f"approach:{name}", start, move.duration + APPROACH_SETTLE, goal=q_to.copy(),
                 joints=joints)


class BaseDrive:
    """A differential-drive route from ``start`` to ``goal`` (x, y m, yaw rad; world): turn toward the goal,
    drive straight (backward if the goal lies behind), turn to the goal's yaw; each leg a jerk-limited
    rest-to-rest move (``JointMove``) at ``APPROACH_SHARE`` of the base's limits. So the base pose task has a
    target it can follow without sideways motion, and no overshoot (a goal pose alone, under the smoother's
    acceleration limit, overshot by 0.2 m and swung back)."""

    def __init__(self, robot: RobotModel, start: np.ndarray, goal: np.ndarray) -> None:
        lim, share = robot.limits, APPROACH_SHARE
        bx, _, byaw = robot.group_indices["base"]
        self.start, self.goal = np.asarray(start, dtype=float), np.asarray(goal, dtype=float)
        delta = self.goal[:2] - self.start[:2]
        distance = float(np.hypot(*delta))
        heading = math.atan2(delta[1], delta[0]) if distance > 1e-3 else float(self.start[2])
        if abs(_wrap(heading - self.start[2])) > math.pi / 2:  # behind: back up rather than turn round
            heading, distance = _wrap(heading + math.pi), -distance
        self._heading, self._direction = heading, np.array(to_world(heading, float(np.sign(distance or 1.0))))

        def move(a: float, b: float, i: int) -> JointMove:
            return JointMove(np.array([a]), np.array([b]), share * lim.velocity[[i]], share * lim.acceleration[[i]],
                             share * lim.jerk[[i]])

        turn1 = self.start[2] + _wrap(heading - self.start[2])
        self._legs = [("turn", move(self.start[2], turn1, byaw)), ("drive", move(0.0, abs(distance), bx)),
                      ("turn", move(turn1, turn1 + _wrap(self.goal[2] - turn1), byaw))]
        self.duration = float(sum(leg.duration for _, leg in self._legs))

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(pose (3,), its world rate (3,)) at time t (s) along the route."""
        pose, rate = np.array([*self.start[:2], self.start[2]]), np.zeros(3)
        for kind, leg in self._legs:
            value, speed = leg.at(t)
            if kind == "turn":
                pose[2], rate[2] = value[0], speed[0] if 0.0 <= t <= leg.duration else 0.0
            else:
                pose[:2] = self.start[:2] + value[0] * self._direction
                rate[:2] = speed[0] * self._direction if 0.0 <= t <= leg.duration else 0.0
            if t <= leg.duration:
                return pose, rate
            t -= leg.duration
        return pose, rate


def _wrap(angle: float) -> float:
    """The angle in (−π, π]."""
    return math.atan2(math.sin(angle), math.cos(angle))


def prepare(scenario: Scenario, robot: RobotModel, scene: Scene | None, q_measured: np.ndarray | None = None,
            say: Callable[[str], None] = lambda text: None) -> list[Stage]:
    """The stages of a run (module docstring) from the measured configuration (nq,) (default: the scenario's
    start); raises ``ConfigError`` naming the phase and hand of a path that enters an obstacle's clearance or
    leaves the hand's reach."""
    q = initial_configuration(scenario, robot)
    base = robot.group_indices.get("base", np.zeros(0, dtype=int))
    joints = np.setdiff1d(np.arange(robot.nq), base)
    clearance = scenario.planner.clearance
    stages: list[Stage] = []
    t = 0.0
    if q_measured is not None:
        q_measured = robot.check_q(q_measured, "measured q")
        q[base] = q_measured[base]
        start = _approach("start", t, q_measured, q, joints, robot)
        if start is not None:
            stages.append(start)
            t = start.end
    holding: set[tuple[str, str]] = set()
    for i, phase in enumerate(scenario.phases):
        holding = (holding - set(phase.release)) | set(phase.grasp)
        # with an object in the hands (or the hands coupled) a phase carries on from where the last one ended:
        # its plan starts there, and no approach reconfigures the arms under the load
        carry = phase.relative or bool(holding)
        q_phase = q.copy()
        reaches = {}
        for side, path in phase.paths.items():
            try:
                if scenario.obstacles:
                    check_clearance(path, scenario.obstacles, clearance)
                reaches[side] = check_reachable(path, robot, side, q_phase, stride=10, scene=scene, d_min=clearance)
            except InputError as exc:
                raise ConfigError(f"{_where(scenario, i, side)}: {exc}") from None
            if not carry:  # the paths' joints start where their first sample's IK puts them
                chain = robot.chain_indices(side, Chain.ARM if side != phase.lead else Chain.HIP_ARM)
                q_phase[chain] = reaches[side].q[0][chain]
        plans: dict[str, Plan] = {}
        ceiling: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        lead = phase.lead
        if lead is not None and phase.base.mode == "hold":  # a plan or a ceiling assumes the base at rest
            path = phase.paths[lead]
            if scenario.mode == "plan":
                say(f"planning {phase.name}.{lead} ({path.duration:.1f} s of path)")
                try:
                    plan = plan_path(robot, lead, path, q_phase, scene, scenario.planner, from_start=carry)
                except InputError as exc:
                    raise ConfigError(f"{_where(scenario, i, lead)}: {exc}") from None
                plans[lead] = plan
                q_phase = plan.q[0].copy()
                ceiling[lead] = (plan.t_ceiling, plan.s_ceiling)
            else:
                say(f"static ceiling of {phase.name}.{lead}")
                ceiling[lead] = path_ceiling(scenario, robot, scene, lead, path, q_phase)
        if phase.paths and not carry:  # the lead's chain only: the other hands are held where they are
            approach = _approach(phase.name, t, q, q_phase, robot.chain_indices(lead, Chain.HIP_ARM), robot)
            if approach is not None:
                stages.append(approach)
                t = approach.end
        stages.append(Stage(phase.name, t, phase.duration, phase, plans=plans, ceiling=ceiling))
        t += phase.duration
        q = q_phase.copy()
        for plan in plans.values():
            q = plan.q[-1].copy()
        for side, reach in reaches.items():
            if side not in plans:
                chain = robot.chain_indices(side, Chain.ARM)
                q[chain] = reach.q[-1][chain]
        if phase.base.mode == "goal":
            drive = BaseDrive(robot, q[base], phase.base.value)
            if drive.duration > phase.duration:
                raise ConfigError(f"{scenario.source}: phases[{i}] ({phase.name!r}).duration = {phase.duration}: "
                                  f"the drive to {phase.base.value.tolist()} takes {drive.duration:.2f} s")
            q[base] = phase.base.value
    return stages


def path_ceiling(scenario: Scenario, robot: RobotModel, scene: Scene | None, side: str, path: PathSamples,
                 q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """S* (t (K,), S (K,)) of ``path`` at the planner's knots, as the planner computes it."""
    cfg = scenario.planner
    problem = HandProblem(robot, side, q, Chain.HIP_ARM, scene, cfg.clearance, cfg.limit_margin)
    knots, ceiling = knot_ceiling(problem, path, cfg)
    return path.t[knots], ceiling.s_ceiling


class Disturbance(Protocol):
    """What stands between the plant and a ``ScenarioController`` (e.g. ``wbc.tune.conditions``'s sensor noise
    and command latency): ``measure`` turns the true state into what the controller sees, ``deliver`` the
    controller's command into what the plant gets (the true state given, e.g. to hold before the first
    delayed command arrives). One is made for each run."""

    def measure(self, state: RobotState) -> RobotState: ...

    def deliver(self, command: Command, state: RobotState) -> Command: ...


class ScenarioController:
    """The stages' tasks on one ``Controller`` (module docstring); a ``wbc.loop.TickController``.

    ``sim``: an object with ``attach(name, side)``, ``detach(name, side)`` and ``object_pose(name)`` (the MuJoCo
    backend, or the emulated servo bus's plant), or None (grasps are then only the hands' holds).
    ``progress(t)`` is called every tick with the state's time. ``disturbance``: what stands between the plant
    and the controller (``Disturbance``: sensor noise, command latency), or None; the record keeps the true
    state.
    """

    def __init__(self, scenario: Scenario, robot: RobotModel, stages: list[Stage], scene: Scene | None,
                 sim: Any | None = None, progress: Callable[[float], None] | None = None,
                 disturbance: Disturbance | None = None) -> None:
        self.scenario, self.robot, self.stages, self.sim, self.progress = scenario, robot, stages, sim, progress
        self.disturbance = disturbance
        self.config = scenario.tracking
        self.controller = Controller(robot, [], standard_constraints(robot, scenario.controller, scene),
                                     config=scenario.controller)
        self.dt = self.controller.dt
        self._base = robot.group_indices.get("base", np.zeros(0, dtype=int))
        self._joints = np.setdiff1d(np.arange(robot.nq), self._base)
        self._stage = -1
        self._followers: dict[str, HandFollower] = {}
        self._holds: dict[str, FrameTask] = {}
        self._still: set[str] = set()  # the hands an approach holds where they are
        self._move: JointMove | None = None
        self._drive: BaseDrive | None = None
        self._holding: set[tuple[str, str]] = set()  # (side, object) the hands hold
        self._reference: PostureTask | None = None
        self._base_task: BaseTask | None = None
        self.rows: list[dict[str, Any]] = []

    def stage_at(self, t: float) -> int:
        """The index of the stage running at time t (s); the last one after the end."""
        for k, stage in enumerate(self.stages):
            if t < stage.end - 1e-9:
                return k
        return len(self.stages) - 1

    def _enter(self, k: int) -> None:
        """Stage k's tasks, from the robot's current configuration (``robot.update`` done)."""
        robot, cfg, stage = self.robot, self.config, self.stages[k]
        q_now = robot.q.copy()
        self._followers, self._holds, self._reference, self._base_task = {}, {}, None, None
        self._drive = None
        tasks: list[Any] = [DampingTask(robot, cfg.damping)]
        phase = stage.phase
        if phase is None:  # an approach: the joints follow the move, the hands its forward kinematics
            # The hands weigh more: where a clearance damper keeps the joints from the move's end (it keeps a
            # lag margin beyond the plan's clearance), the hands still arrive at the path's start. A hand the
            # move leaves where it is (a plan that starts at the hand's position, elsewhere in the null space)
            # is held still: along a straight joint move it would swing by centimetres, toward obstacles.
            moved = stage.joints
            self._move = joint_move(robot, moved, q_now, stage.goal)
            self._reference = PostureTask(robot, weight=cfg.reference_weight, target=q_now,
                                          joints=[robot.joint_names[i] for i in moved], gain=cfg.reference_gain,
                                          name="PostureTask(approach)")
            tasks.append(self._reference)
            q_goal = q_now.copy()
            q_goal[moved] = stage.goal[moved]
            here = {side: robot.position(robot.hand_frame(side)) for side in SIDES}
            robot.update(q_goal)
            # held still: a hand whose arm the move does not drive, and one the move leaves where it is
            arms = {side for side in SIDES if np.isin(robot.chain_indices(side, Chain.ARM), moved).any()}
            self._still = {side for side in SIDES if side not in arms
                           or np.linalg.norm(robot.position(robot.hand_frame(side)) - here[side]) < STILL_HAND}
            robot.update(q_now)
            for side in SIDES:
                self._holds[side] = self._position_hold(side, "approach")
            tasks += [*self._holds.values(), *self._light_posture(q_now, set(moved.tolist()))]
        else:
            self._holding = (self._holding - set(phase.release)) | set(phase.grasp)
            carrying = phase.relative or bool(self._holding)
            for side, path in phase.paths.items():
                follower = HandFollower(robot, side, path, stage.plans.get(side), cfg, hold_orientation=carrying)
                self._followers[side] = follower
                tasks.extend(follower.tasks)
            relative = None
            if phase.relative:
                relative = RelativeFrameTask(robot, position_weight=cfg.hand_weight,
                                             orientation_weight=0.1 * cfg.hand_weight, gain=cfg.hand_gain)
                relative.set_target_from_configuration(robot)
                tasks.append(relative)
            for side, target in phase.hands.items():
                if target.hold and not (relative is not None and side == "right"):
                    self._holds[side] = self._position_hold(side, "hold")
                    tasks.append(self._holds[side])
            moved = set()
            for side in self._followers:
                moved |= set(robot.chain_indices(side, Chain.HIP_ARM).tolist())
            tasks += self._light_posture(q_now, moved)
        if self._base.size:
            base_names = [robot.joint_names[i] for i in self._base]
            mode = phase.base.mode if phase is not None else "hold"
            if mode == "hold":
                tasks.append(PostureTask(robot, weight=cfg.base_weight, target=q_now, joints=base_names,
                                         gain=cfg.posture_gain, name="PostureTask(base)"))
            else:
                self._base_task = BaseTask(robot, weight=np.array([1e3, 1e3, 1e2]), dt=self.dt, gain=cfg.hand_gain)
                self._drive = BaseDrive(robot, q_now[self._base], phase.base.value) if mode == "goal" else None
                tasks.append(self._base_task)
        if phase is not None and self.sim is not None:
            for side, name in phase.release:
                self.sim.detach(name, side)
            for side, name in phase.grasp:
                self.sim.attach(name, side)
        self.controller.tasks = tasks

    def _position_hold(self, side: str, label: str) -> FrameTask:
        """A position task holding the ``side`` hand where it is (``robot.update`` done)."""
        cfg, robot = self.config, self.robot
        hold = FrameTask(robot, robot.hand_frame(side), position_weight=cfg.hand_weight, orientation_weight=0.0,
                         mode="position", gain=cfg.hand_gain, name=f"FrameTask({label} {side})")
        hold.set_target_from_configuration(robot)
        return hold

    def _light_posture(self, q_now: np.ndarray, moved: set[int]) -> list[PostureTask]:
        """The light posture at q_now on the joints nothing else moves (as in ``wbc.tracking.PathTracker``)."""
        cfg, robot = self.config, self.robot
        kept = [robot.joint_names[i] for i in self._joints if i not in moved]
        if not kept:
            return []
        return [PostureTask(robot, weight=cfg.posture_weight, target=q_now, joints=kept, gain=cfg.posture_gain,
                            name="PostureTask(others)")]

    def _targets(self, k: int, tau: float, q: np.ndarray) -> None:
        stage = self.stages[k]
        if stage.phase is None and self._move is not None and self._reference is not None:
            position, velocity = self._move.at(tau)
            q_ref, dq_ref = q.copy(), np.zeros(self.robot.nv)
            q_ref[stage.joints], dq_ref[stage.joints] = position, velocity
            self._reference.set_target(q_ref, velocity=dq_ref)
            moving = [side for side in self._holds if side not in self._still]
            if moving:
                robot = self.robot
                robot.update(q_ref)  # the tick updates the model to the measured q again
                for side in moving:
                    frame = robot.hand_frame(side)
                    self._holds[side].set_target(robot.position(frame), velocity=robot.jacobian(frame)[:3] @ dq_ref)
        for follower in self._followers.values():
            follower.set_targets(tau)
        if self._base_task is not None and self._drive is not None:
            pose, rate = self._drive.at(tau)
            self._base_task.set_target(pose, velocity=rate)
        elif self._base_task is not None and stage.phase is not None and stage.phase.base.mode == "velocity":
            forward, yaw_rate = stage.phase.base.value
            self._base_task.set_velocity(np.array([forward, 0.0, yaw_rate]), frame="base",
                                         yaw=float(q[self._base[2]]))

    def tick(self, state: RobotState) -> Command:
        """The stage's targets at the state's time, one controller tick, one record row (never raises in the
        controller; a fault here is the loop's to brake on). With a ``disturbance`` the controller sees its
        measurement of the state and the plant gets its delivery of the command; the record keeps the truth."""
        true_state = state
        if self.disturbance is not None:
            state = self.disturbance.measure(state)
        t = float(state.t)
        k = self.stage_at(t)
        if k != self._stage:
            self.robot.update(np.asarray(state.q, dtype=float))
            self._enter(k)
            self._stage = k
        tau = t - self.stages[k].start
        self._targets(k, tau, np.asarray(state.q, dtype=float))
        command = self.controller.tick(state)
        if self.disturbance is not None:
            command = self.disturbance.deliver(command, true_state)
        self._record(k, tau, true_state, command)
        if self.progress is not None:
            self.progress(t)
        return command

    def _record(self, k: int, tau: float, state: RobotState, command: Command) -> None:
        row: dict[str, Any] = {"t": float(state.t), "stage": k, "q": np.array(state.q, dtype=float),
                               "q_command": np.array(command.q, dtype=float),
                               "tick_time_us": float(command.diagnostics.get("tick_time_us", math.nan))
                               if command.diagnostics else math.nan, "braking": bool(command.braking)}
        for side in SIDES:
            follower = self._followers.get(side)
            if follower is not None:
                position, _, axis = follower.path.at(tau)
                row[f"target.{side}"], row[f"axis.{side}"] = position, axis
            elif side in self._holds:
                row[f"target.{side}"] = self._holds[side].p_world_target.copy()
        if self.sim is not None:
            for obj in self.scenario.objects:
                position, orientation = self.sim.object_pose(obj.name)
                row[f"object.{obj.name}"] = np.asarray(position, dtype=float)
                row[f"object_quat.{obj.name}"] = np.asarray(orientation, dtype=float)
        self.rows.append(row)


class LiveOverlays:
    """What ``wbc run --viewer`` draws over the scene (``MujocoBackend.decorate``): the decorations of
    ``wbc.overlays`` at the last recorded tick of a running ``ScenarioController`` — each hand's ellipsoids and
    major axis, the desired axis, the path it has travelled since the start (the trail, from every tick
    recorded, a point kept every ``TRAIL_STEP`` m) and the path its stage plans for it, and the closest
    obstacle's distance line. Computed on a robot model and a scene of its own, so the controller's kinematics
    caches are never touched; it only reads the controller's records.

    It runs in the loop's thread, at the viewer's refreshes: it redraws at most every ``period`` s of wall time
    (leaving the scene as it was in between) with each path thinned to ``LIVE_PATH_POINTS`` points, ~3 ms a
    redraw here. ``seconds`` is the time it took in all."""

    TRAIL_STEP = 0.002  # m
    LIVE_PATH_POINTS = 60

    def __init__(self, controller: ScenarioController, options: OverlayOptions | None = None,
                 period: float = 0.05) -> None:
        options = options if options is not None else OverlayOptions()
        self.controller, self.period = controller, period
        self.options = replace(options, path_points=min(options.path_points, self.LIVE_PATH_POINTS))
        scenario = controller.scenario
        self.robot = RobotModel(scenario.robot)
        self.scene = Scene(self.robot, scenario.obstacles, self_collision=False) if scenario.obstacles else None
        self.trails: dict[str, list[np.ndarray]] = {side: [] for side in SIDES}
        self._seen = 0
        self._drawn = -math.inf
        self.frames = 0
        self.seconds = 0.0
        self.last: OverlayFrame | None = None

    def frame(self) -> OverlayFrame | None:
        """The overlay frame of the controller's last recorded tick (None before the first)."""
        rows, robot = self.controller.rows, self.robot
        if not rows:
            return None
        for row in rows[self._seen:]:  # the trails take every tick, not only the refreshes'
            robot.update(row["q"])
            for side in SIDES:
                p, trail = robot.position(robot.hand_frame(side)), self.trails[side]
                if not trail or np.linalg.norm(p - trail[-1]) >= self.TRAIL_STEP:
                    trail.append(p)
        self._seen = len(rows)
        row = rows[-1]
        robot.update(row["q"])
        stage = self.controller.stages[row["stage"]]
        followers = self.controller._followers
        hands = tuple(hand_view(robot, side, row.get(f"axis.{side}"), np.array(self.trails[side]),
                                followers[side].path.position if side in followers else None) for side in SIDES)
        return OverlayFrame(row["t"], stage.name, hands, closest_obstacle(self.scene, row["q"]))

    def __call__(self, scene: Any) -> None:
        """Redraw ``scene`` (the viewer's ``user_scn``) from the last tick, unless it was redrawn within
        ``period`` s."""
        started = time.perf_counter()
        if started - self._drawn < self.period:
            return
        frame = self.frame()
        if frame is not None:
            scene.ngeom = 0
            draw(scene, frame, self.options)
            self.frames += 1
            self.last = frame
            self._drawn = started
        self.seconds += time.perf_counter() - started


def build_record(controller: ScenarioController, scene: Scene | None, manipulability: bool = True) -> RunRecord:
    """The ``RunRecord`` of a finished run: the rows the controller kept, with the hands' positions, S,
    anisotropy, manipulability (method.md 2, 6, 7; NaN without ``manipulability``, which is most of the cost)
    and the distances computed from the measured q."""
    robot, rows, stages = controller.robot, controller.rows, controller.stages
    n = len(rows)
    nan3 = np.full((n, 3), np.nan)
    t = np.array([r["t"] for r in rows])
    q = np.array([r["q"] for r in rows]).reshape(n, robot.nq)
    lim = robot.limits
    hands = {}
    obstacle_d, self_d = np.full(n, np.nan), np.full(n, np.nan)
    per_side = {side: {k: np.full(n, np.nan) for k in ("s", "aniso", "conv", "prop")} for side in SIDES}
    position = {side: nan3.copy() for side in SIDES}
    penalty = controller.scenario.controller.penalty.parameters()
    for i, row in enumerate(rows):
        robot.update(row["q"])
        d = dJ = None
        if scene is not None:
            if manipulability:
                # the paper's penalty is the environment's (P eqs 17-23): the obstacle pairs, not the self pairs,
                # which sit a few cm apart all the time and would scale every proposed value down alike
                query = scene.query_current()
                obstacle_rows = np.isin(query.active, scene.obstacle_pairs)
                d, dJ = query.active_distance[obstacle_rows], query.active_jacobian[obstacle_rows]
            if len(scene.pairs):
                distances = scene.pair_distances(row["q"])
                if scene.obstacle_pairs.size:
                    obstacle_d[i] = distances[scene.obstacle_pairs].min()
                if scene.self_pairs.size:
                    self_d[i] = distances[scene.self_pairs].min()
        for side in SIDES:
            columns = robot.chain_indices(side, Chain.HIP_ARM)
            J = robot.hand_jacobian(side)
            position[side][i] = robot.position(robot.hand_frame(side))
            values = per_side[side]
            axis = row.get(f"axis.{side}")
            ellipsoid = major_axis(J[:3], axis)
            values["aniso"][i] = ellipsoid.anisotropy
            if axis is not None:
                values["s"][i] = similarity_index(axis, ellipsoid.direction)
            if not manipulability:
                continue
            m = conventional_and_proposed(J, row["q"][columns], lim.q_min[columns], lim.q_max[columns], d,
                                          None if dJ is None else dJ[:, columns], penalty)
            values["conv"][i] = m["conventional_translational"]["manipulability"]
            values["prop"][i] = m["proposed_translational"]["manipulability"]
    for side in SIDES:
        target = np.array([r.get(f"target.{side}", np.full(3, np.nan)) for r in rows]).reshape(n, 3)
        axis = np.array([r.get(f"axis.{side}", np.full(3, np.nan)) for r in rows]).reshape(n, 3)
        t_c, s_c = [], []
        for stage in stages:
            if side in stage.ceiling:
                t_c.append(stage.ceiling[side][0] + stage.start)
                s_c.append(stage.ceiling[side][1])
        values = per_side[side]
        hands[side] = HandRecord(position[side], target, axis, values["s"], values["aniso"], values["conv"],
                                 values["prop"], np.concatenate(t_c) if t_c else np.zeros(0),
                                 np.concatenate(s_c) if s_c else np.zeros(0))
    base_velocity = np.zeros((n, 2))
    if controller._base.size and n > 1:
        bx, by, byaw = controller._base
        world = np.gradient(q[:, [bx, by]], t, axis=0)
        twist = base_twist_from_world(q[:, byaw], (world[:, 0], world[:, 1], np.zeros(n)))
        base_velocity = np.stack((twist[0], twist[1]), axis=1)
    objects = {obj.name: np.array([r.get(f"object.{obj.name}", np.full(3, np.nan)) for r in rows]).reshape(n, 3)
               for obj in controller.scenario.objects}
    orientation = {obj.name: np.array([r.get(f"object_quat.{obj.name}", np.full(4, np.nan)) for r in rows])
                   .reshape(n, 4) for obj in controller.scenario.objects}
    return RunRecord(t, list(robot.joint_names), q, np.array([r["q_command"] for r in rows]).reshape(n, robot.nq),
                     np.array([r["stage"] for r in rows], dtype=int), [s.name for s in stages], hands, obstacle_d,
                     self_d, base_velocity, np.array([r["tick_time_us"] for r in rows]),
                     np.array([r["braking"] for r in rows], dtype=bool), objects, orientation)


def _stat(values: np.ndarray, how: Callable[[np.ndarray], Any]) -> float | None:
    values = values[np.isfinite(values)]
    return float(how(values)) if values.size else None


def compute_metrics(record: RunRecord, stages: list[Stage], scenario: Scenario, robot: RobotModel,
                    backend: str, result: LoopResult | None, counters: dict[str, int]) -> dict[str, Any]:
    """``metrics.json`` (``METRIC_KEYS``, plus per-hand entries and the cup scenario's lift numbers). S and
    tracking are over the path stages only (approaches excluded); S of the lead hands."""
    in_path = np.array([stages[k].phase is not None and bool(stages[k].phase.paths) for k in record.phase], bool)
    s_all, aniso_all, err_all, corner = [], [], [], []
    per_hand: dict[str, Any] = {}
    for side, hand in record.hands.items():
        mine = np.array([stages[k].phase is not None and stages[k].phase.lead == side for k in record.phase], bool)
        s, err = hand.s_index[mine], hand.error[in_path]
        s_all.append(s)
        aniso_all.append(hand.anisotropy[mine])
        err_all.append(err[np.isfinite(err)])
        for stage in stages:
            if stage.phase is None or side not in stage.phase.paths:
                continue
            for tc in stage.phase.paths[side].corners:
                near = mine & (np.abs(record.t - stage.start - tc) <= CORNER_WINDOW)
                if near.any():
                    corner.append(float(np.nanmin(hand.s_index[near])))
        per_hand[side] = {"s_index_p05": _stat(s, lambda v: np.percentile(v, 5)),
                          "s_ceiling_p05": _stat(hand.s_ceiling, lambda v: np.percentile(v, 5)),
                          "max_tracking_error_m": _stat(err, np.max)}
    s = np.concatenate(s_all) if s_all else np.zeros(0)
    err = np.concatenate(err_all) if err_all else np.zeros(0)
    ceiling = np.concatenate([h.s_ceiling for h in record.hands.values()])
    s_p05 = _stat(s, lambda v: np.percentile(v, 5))
    c_p05 = _stat(ceiling, lambda v: np.percentile(v, 5))
    lim = robot.limits
    joints = np.setdiff1d(np.arange(robot.nq), robot.group_indices.get("base", np.zeros(0, dtype=int)))
    outside = (record.q[:, joints] < lim.q_min[joints] - LIMIT_TOLERANCE) | \
              (record.q[:, joints] > lim.q_max[joints] + LIMIT_TOLERANCE)
    stats = result.stats if result is not None else None
    metrics: dict[str, Any] = {
        "scenario": scenario.name, "mode": scenario.mode, "backend": backend, "ticks": int(record.t.size),
        "duration_s": float(record.t[-1] - record.t[0]) if record.t.size else 0.0,
        "s_index_min": _stat(s, np.min), "s_index_p05": s_p05, "s_index_median": _stat(s, np.median),
        "s_ceiling_p05": c_p05, "s_gap_p05": None if s_p05 is None or c_p05 is None else c_p05 - s_p05,
        "anisotropy_median": _stat(np.concatenate(aniso_all) if aniso_all else np.zeros(0), np.median),
        "corner_s_min": min(corner) if corner else None,
        "max_tracking_error_m": _stat(err, np.max), "p95_tracking_error_m": _stat(err, lambda v: np.percentile(v, 95)),
        "rms_tracking_error_m": _stat(err, lambda v: np.sqrt(np.mean(v**2))),
        "min_obstacle_distance_m": _stat(record.obstacle_distance, np.min),
        "min_self_distance_m": _stat(record.self_distance, np.min),
        "joint_limit_violations": int(outside.any(axis=1).sum()),
        "collisions": int(np.sum((np.nan_to_num(record.obstacle_distance, nan=1.0) < 0.0)
                                 | (np.nan_to_num(record.self_distance, nan=1.0) < 0.0))),
        "qp_failures": int(counters.get("failures", 0)), "relaxed_ticks": int(counters.get("relaxed", 0)),
        "braking_ticks": int(record.braking.sum()),
        "manipulability_conventional_mean": _stat(np.concatenate([h.manipulability_conventional[in_path]
                                                                  for h in record.hands.values()]), np.mean),
        "manipulability_proposed_mean": _stat(np.concatenate([h.manipulability_proposed[in_path]
                                                              for h in record.hands.values()]), np.mean),
        "tick_time_us_median": _stat(record.tick_time_us, np.median),
        "tick_time_us_p99": _stat(record.tick_time_us, lambda v: np.percentile(v, 99)),
        "deadline_misses": int(stats.deadline_misses) if stats is not None else 0,
        "end": result.reason if result is not None else "not run", "hands": per_hand,
        "stages": [{"name": st.name, "start_s": st.start, "duration_s": st.duration} for st in stages],
    }
    metrics["phases"] = phase_metrics(record, stages)
    metrics.update(task_metrics(record, stages, robot))
    return metrics


def phase_metrics(record: RunRecord, stages: list[Stage]) -> dict[str, Any]:
    """Per path stage: S p05 and median of its lead hand, that hand's S* p05 and its tracking p95 / max."""
    out = {}
    for k, stage in enumerate(stages):
        if stage.phase is None or stage.phase.lead is None:
            continue
        lead = stage.phase.lead
        rows, hand = record.phase == k, record.hands[lead]
        ceiling = stage.ceiling.get(lead, (np.zeros(0), np.zeros(0)))[1]
        out[stage.name] = {"hand": lead, "s_index_p05": _stat(hand.s_index[rows], lambda v: np.percentile(v, 5)),
                           "s_index_median": _stat(hand.s_index[rows], np.median),
                           "s_ceiling_p05": _stat(ceiling, lambda v: np.percentile(v, 5)),
                           "p95_tracking_error_m": _stat(hand.error[rows], lambda v: np.percentile(v, 95)),
                           "max_tracking_error_m": _stat(hand.error[rows], np.max)}
    return out


def task_metrics(record: RunRecord, stages: list[Stage], robot: RobotModel) -> dict[str, Any]:
    """The grasp-and-carry numbers, where the scenario has them: ``base_lateral_velocity_max`` (m/s, the base
    moving), ``base_stop_distance_m`` (the base origin's horizontal distance to the nearest obstacle at the end
    of the last drive), ``relative_pose_drift_m`` (the largest change of the right hand's position in the left
    hand's frame during the relative stages) and ``<object>_lift_m`` / ``cup_lift_m`` (an object's rise
    over the relative stages, against the lead path's commanded rise ``commanded_lift_m``)."""
    out: dict[str, Any] = {}
    kinds = [st.phase.base.mode if st.phase is not None else "hold" for st in stages]
    if any(k != "hold" for k in kinds):
        out["base_lateral_velocity_max"] = float(np.abs(record.base_velocity[:, 1]).max())
    relative = [k for k, st in enumerate(stages) if st.phase is not None and st.phase.relative]
    if relative:
        drift = 0.0
        for k in relative:
            rows = np.flatnonzero(record.phase == k)
            if rows.size == 0:
                continue
            rel = []
            for i in rows:
                robot.update(record.q[i])
                left, right = robot.placement(robot.hand_frame("left")), robot.placement(robot.hand_frame("right"))
                rel.append((left.inverse() * right).translation)
            rel = np.array(rel)
            drift = max(drift, float(np.linalg.norm(rel - rel[0], axis=1).max()))
        out["relative_pose_drift_m"] = drift
        rows = np.flatnonzero(np.isin(record.phase, relative))
        first, last = rows[0], rows[-1]
        for name, pos in record.objects.items():
            if np.all(np.isfinite(pos[[first, last]])):
                out[f"{name}_lift_m"] = float(pos[last, 2] - pos[first, 2])
        lead_paths = [stages[k].phase.paths.get("left") for k in relative]
        rise = sum(float(p.position[-1, 2] - p.position[0, 2]) for p in lead_paths if p is not None)
        out["commanded_lift_m"] = rise
    return out


class Progress:
    """A one-line progress bar on stderr, when stderr is a terminal."""

    def __init__(self, total: float, label: str) -> None:
        self.total, self.label = max(total, 1e-9), label
        self.enabled = sys.stderr.isatty()
        self._shown = -1

    def __call__(self, t: float) -> None:
        if not self.enabled:
            return
        percent = min(100, int(100 * t / self.total))
        if percent != self._shown:
            self._shown = percent
            bar = "#" * (percent // 4)
            sys.stderr.write(f"\r{self.label} [{bar:<25}] {percent:3d}% t = {t:6.2f} s")
            sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")


@dataclass
class RunOutput:
    """What ``run_scenario`` produced: the metrics, the record, the loop's result and the files written."""

    metrics: dict[str, Any]
    record: RunRecord
    result: LoopResult
    files: list[Path]


def scenario_scene(scenario: Scenario, robot: RobotModel) -> Scene | None:
    """The collision ``Scene`` of a scenario (its obstacles and self-collision pairs), or None without either."""
    return Scene(robot, scenario.obstacles, self_collision=scenario.self_collision) \
        if scenario.obstacles or scenario.self_collision else None


def run_scenario(scenario: Scenario, backend: Any, backend_name: str, out_dir: str | Path | None = None,
                 realtime: bool = False, sim: Any | None = None, plots: bool = True,
                 say: Callable[[str], None] = lambda text: None, options: dict[str, Any] | None = None,
                 stages: list[Stage] | None = None, scene: Scene | None = None,
                 disturbance: Disturbance | None = None, manipulability: bool = True,
                 progress: bool = True, overlays: OverlayOptions | None = None) -> RunOutput:
    """Prepare and run ``scenario`` on the connected ``backend`` through ``wbc.loop`` and, with ``out_dir``,
    write its outputs there (module docstring). ``sim``: where grasps and object poses go (see
    ``ScenarioController``); ``options``: the run's options, written to params.json.

    For repeated runs of one scenario (``wbc tune``): ``stages`` and ``scene`` already prepared (``prepare``
    from the scenario's start, ``scenario_scene``; the plans do not depend on the controller and tracking
    tables), a ``disturbance`` (``ScenarioController``), ``manipulability`` False to leave the record's
    manipulability out (NaN; the metrics' means are then None), ``progress`` False for no progress bar.
    A backend with a viewer open (``use_viewer``) draws ``LiveOverlays`` (with ``overlays``) at its refreshes."""
    robot = backend.robot
    if scene is None:
        scene = scenario_scene(scenario, robot)
    started = time.perf_counter()
    q_start = initial_configuration(scenario, robot)
    if sim is not None and hasattr(sim, "place"):
        sim.place(q_start)  # a simulation starts where the scenario does; a robot gets an approach there
    if stages is None:
        stages = prepare(scenario, robot, scene, backend.read_state().q, say)
    prepare_s = time.perf_counter() - started
    out = Path(out_dir) if out_dir is not None else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    duration = stages[-1].end
    bar = Progress(duration, scenario.name) if progress else None
    controller = ScenarioController(scenario, robot, stages, scene, sim, bar, disturbance)
    if getattr(backend, "use_viewer", False) and getattr(backend, "decorate", None) is None:
        backend.decorate = LiveOverlays(controller, overlays)
    config = LoopConfig(rate_hz=scenario.rate_hz, duration=duration, realtime=realtime,
                        log_path=None if out is None else out / "log.mcap")
    say(f"running {scenario.name} ({duration:.1f} s, {len(stages)} stages) on {backend_name}")
    started = time.perf_counter()
    result = run_loop(backend, controller, config)
    run_s = time.perf_counter() - started
    if bar is not None:
        bar.close()
    ctl = controller.controller
    record = build_record(controller, scene, manipulability)
    metrics = compute_metrics(record, stages, scenario, robot, backend_name, result,
                              {"failures": ctl.failures, "relaxed": ctl.relaxed})
    metrics |= {"prepare_time_s": prepare_s, "run_time_s": run_s}
    files = write_outputs(out, scenario, record, metrics, robot, options or {}, plots) if out is not None else []
    return RunOutput(metrics, record, result, files)


def run_on(scenario: Scenario, backend_name: str = "mujoco", out_dir: str | Path | None = None,
           port: str | None = None, emulate: bool = False, viewer: bool = False, realtime: bool = False,
           plots: bool = True, say: Callable[[str], None] = lambda text: None,
           options: dict[str, Any] | None = None, overlays: OverlayOptions | None = None) -> RunOutput:
    """Open the backend ``backend_name`` (``wbc.backends.open``: MuJoCo, or the servo bus at ``port`` or
    emulated) for ``scenario``'s scene and run it there (``run_scenario``); what ``wbc run`` does. ``overlays``:
    what the viewer draws (``LiveOverlays``)."""
    robot = RobotModel(scenario.robot)
    options = {"backend": backend_name, "port": port, "emulate": emulate, "mode": scenario.mode,
               "realtime": realtime, "seed": scenario.seed, **(options or {})}
    objects = [{**asdict(o.shape), "mass": o.mass} for o in scenario.objects]
    with open_backend(backend_name, robot, scenario.obstacles, objects, 1.0 / scenario.rate_hz, port, emulate,
                      viewer) as (backend, sim):
        return run_scenario(scenario, backend, backend_name, out_dir, realtime=realtime, sim=sim, plots=plots,
                            say=say, options=options, overlays=overlays)


def write_outputs(out: Path, scenario: Scenario, record: RunRecord, metrics: dict[str, Any], robot: RobotModel,
                  options: dict[str, Any], plots: bool = True) -> list[Path]:
    """Write the run's files into ``out`` (module docstring); returns them."""
    files = []
    for name, data in (("metrics.json", metrics), ("scenario.json", scenario.resolved()),
                       ("params.json", {"options": options, "controller": asdict(scenario.controller),
                                        "tracking": asdict(scenario.tracking), "planner": asdict(scenario.planner)})):
        path = out / name
        path.write_text(json.dumps(data, indent=1, default=_jsonable) + "\n")
        files.append(path)
    record.save(out / "record.npz")
    files.append(out / "record.npz")
    if plots:
        from wbc.plots import write_plots  # matplotlib only when plotting

        files.extend(write_plots(record, robot, out, title=f"{scenario.name} ({scenario.mode})"))
    return files


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return str(value)
