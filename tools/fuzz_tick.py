"""Seeded fuzzer and fault injector of ``Controller.tick`` (issue 9): combined hazards, independent checks.

Usage (from the repository root):

    python tools/fuzz_tick.py --episodes 60 --seed 0 --solver all --workers 2 --json out/fuzz.json
    python tools/fuzz_tick.py --seeds 100:200 --solver proxqp --timeout 60
    python tools/fuzz_tick.py --replay 17 [--solver all]     # one episode in-process, per-tick violations
    python tools/fuzz_tick.py --shrink 17                    # drop hazards / shorten while the failure persists

Each episode is generated from ``numpy.random.default_rng(seed)`` alone (``make_episode``), so a seed replays
bit-identically; with ``--solver all`` the solver is chosen round-robin by seed (daqp, osqp, proxqp).

Episode: the cup-pick controller of README "The controller" (left and right ``FrameTask``, optionally
position-only; optionally ``EllipsoidAlignmentTask``, ``PostureTask``, ``DampingTask``, a ``BaseTask`` with a far
pose target or a fast velocity request) with ``standard_constraints(robot, config, scene)``, the table scene in
90 % of episodes, a start inside the limits (near home or uniform), at a limit or slightly outside, hand
targets reachable / through the table / unreachable (1-2 m) / far (2-20 m) / huge (1e3-1e15 m), and events
mid-episode: target jumps, weight jumps (x 1e-3..1e3), and non-finite values given to the setters (targets,
posture, weights, alignment direction), which must raise ``InputError`` and leave the task unchanged.
Perfect plant: q_next = command.q, dq_next = command.dq, dt = 0.01.

Checks on every command (limits from ``robot.limits`` and the base geometry, mapped as ``Controller`` maps the
base into Ruckig's [forward path, yaw, joints]): no exception, finite command, positions within the limits
(never further out than the measured q), velocity and acceleration (finite differences of the commanded
velocity) within the limits, jerk (reported, not a target), no lateral base velocity, wheel speeds within
``max_wheel_speed`` and consistent with the base twist, and obstacle and self-collision distances >= the stop
distance - 1e-4 m for episodes that start clear of it. Distances are re-measured independently of
``wbc.scene.Scene``: ``mujoco.mj_geomDistance`` on a MuJoCo model built here from the robot's MJCF plus
the obstacle geoms, over the same pairs (every robot geom vs every obstacle, and ``default_self_pairs``).

Output: a summary table (per solver: every violation class with its count, worst value and first seed;
relaxed and braking fractions; tick time p50/p99/p99.9/max) and the relaxed ticks broken down by hazard
class, optionally as JSON. Exit code 1 when a target of issue 9 is missed.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import sys
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from multiprocessing.connection import Connection, wait
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run as a script: the worktree's package, not an installed one
    sys.path.insert(0, str(ROOT))

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from wbc.controller import Controller  # noqa: E402
from wbc.controller_config import ControllerConfig, standard_constraints  # noqa: E402
from wbc.differential_drive import lateral_row, to_forward, wheel_speeds  # noqa: E402
from wbc.errors import InputError  # noqa: E402
from wbc.obstacles import SHAPES, Obstacle, load_obstacles  # noqa: E402
from wbc.robot import RobotModel  # noqa: E402
from wbc.scene import Scene, default_self_pairs  # noqa: E402
from wbc.state import RobotState  # noqa: E402
from wbc.tasks import DampingTask, FrameTask, PostureTask  # noqa: E402
from wbc.tasks.ellipsoid_alignment import EllipsoidAlignmentTask  # noqa: E402
from wbc.tasks.mobile_base import BaseTask  # noqa: E402

TABLE = ROOT / "scenarios" / "obstacles" / "table.toml"
SOLVERS = ("daqp", "osqp", "proxqp")
DT = 0.01
POSITION_TOL = 1e-9
RATE_TOL = 1e-9  # velocity, acceleration, jerk, wheel speed (units of the limit)
LATERAL_TOL = 1e-9  # m/s
DISTANCE_TOL = 1e-4  # m below the stop distance
NEAR = 0.10  # m: a pair this close counts as "near" in the hazard breakdown (the default influence distance)
HARD_TIMEOUT = 3.0  # x --timeout: a worker still busy then is killed (a single tick hangs)
RECENT = 50  # ticks after a jump that count as "recent" in the breakdown

# Issue 9's targets: the classes that must never occur, and the relaxed fraction / longest tick.
ZERO_CLASSES = ("exception", "non_finite", "position", "velocity", "acceleration", "lateral", "wheel_speed",
                "wheel_mismatch", "obstacle_distance", "self_distance", "setter_accepted", "setter_changed_state",
                "setter_error", "timeout")
REPORT_ONLY = ("jerk",)  # measured, not a target of issue 9
RELAXED_TARGET = 0.005
# Classes whose worst value is the smallest (a distance); every other class's worst value is its largest.
MIN_CLASSES = ("obstacle_distance", "self_distance")

TARGET_KINDS = ("reachable", "through_table", "unreachable", "far", "huge")
START_KINDS = ("home", "inside", "at_limit", "outside")


# -- episodes as data ------------------------------------------------------------------------------------


@dataclass
class Event:
    """Something done between two ticks: ``kind`` 'target' (hand, target), 'weight' (task, factor),
    'bad_setter' (what, value kind) or 'base_target'; ``data`` its parameters (JSON-able)."""

    tick: int
    kind: str
    data: dict[str, Any]


@dataclass
class Episode:
    """Everything an episode does, drawn from its seed (``make_episode``) and run by ``Runner.run``."""

    seed: int
    solver: str
    ticks: int
    scene: str  # 'table', 'empty' (self-collision only) or 'none' (no obstacle constraint)
    start: str
    q0: list[float]
    hands: dict[str, dict[str, Any]]  # side -> mode, weights, gain, target kind and offset
    alignment: dict[str, Any] | None
    posture: dict[str, Any] | None
    damping: float | None
    base: dict[str, Any] | None  # BaseTask: mode 'pose' (far target) or 'velocity'
    events: list[Event] = field(default_factory=list)

    def hazards(self) -> list[str]:
        """Episode-level hazard classes (for the breakdown)."""
        out = [f"scene:{self.scene}", f"start:{self.start}"]
        out += [f"target:{h['kind']}" for h in self.hands.values()]
        if any(h["mode"] == "position" for h in self.hands.values()):
            out.append("position_only")
        if self.alignment:
            out.append("alignment")
        if self.base:
            out.append(f"base_{self.base['mode']}")
        kinds = {e.kind for e in self.events}
        out += [k for k in ("weight", "target", "bad_setter") if k in kinds]
        return sorted(set(out))


def unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def target_offset(rng: np.random.Generator, kind: str) -> list[float]:
    """Offset (m) of a hand target from the hand's start position (huge: a direction times 1e3..1e15)."""
    if kind == "reachable":
        v = rng.uniform(-0.15, 0.15, 3)
    elif kind == "through_table":  # forward and 0.2-0.6 m down: through the table top from above it
        v = np.array([rng.uniform(0.0, 0.3), rng.uniform(-0.15, 0.15), -rng.uniform(0.2, 0.6)])
    elif kind == "unreachable":
        v = unit(rng) * rng.uniform(1.0, 2.0)
    elif kind == "far":
        v = unit(rng) * rng.uniform(2.0, 20.0)
    else:
        v = unit(rng) * 10.0 ** rng.uniform(3.0, 15.0)
    return v.tolist()


def target_kind(rng: np.random.Generator, table: bool) -> str:
    kind = str(rng.choice(TARGET_KINDS, p=[0.3, 0.15, 0.2, 0.15, 0.2]))
    return "reachable" if kind == "through_table" and not table else kind


def start_q(rng: np.random.Generator, robot: RobotModel, kind: str) -> np.ndarray:
    lim = robot.limits
    lo, hi = lim.q_min[3:], lim.q_max[3:]
    q = robot.q_home.copy()
    if kind == "inside":
        q[3:] = rng.uniform(lo + 0.02, hi - 0.02)
    else:
        # 0.08 rad: home clears the torso by 41 mm, so most such starts are clear of the stop distance
        q[3:] = np.clip(q[3:] + rng.normal(0.0, 0.08, q.size - 3), lo + 0.01, hi - 0.01)
    if kind in ("at_limit", "outside"):
        joints = rng.choice(np.arange(3, q.size), size=int(rng.integers(1, 4)), replace=False)
        for j in joints:
            beyond = rng.uniform(0.001, 0.1) if kind == "outside" else 0.0
            q[j] = lim.q_max[j] + beyond if rng.random() < 0.5 else lim.q_min[j] - beyond
    if rng.random() < 0.9:  # in front of the table
        q[:3] = [rng.uniform(-0.3, 0.1), rng.uniform(-0.3, 0.3), rng.uniform(-0.6, 0.6)]
    else:
        q[:3] = [rng.uniform(-2.0, 2.0), rng.uniform(-2.0, 2.0), rng.uniform(-np.pi, np.pi)]
    return q


def hand_spec(rng: np.random.Generator, table: bool, hold: bool) -> dict[str, Any]:
    kind = "hold" if hold else target_kind(rng, table)
    return {"mode": "position" if rng.random() < 0.3 else "pose",
            "position_weight": float(10.0 ** rng.uniform(0.0, 3.0)),
            "orientation_weight": float(rng.uniform(0.0, 1.0)),
            "gain": 0.05 if rng.random() < 0.5 else float(rng.uniform(0.01, 1.0)),
            "kind": kind, "offset": [0.0, 0.0, 0.0] if hold else target_offset(rng, kind)}


def bad_value(rng: np.random.Generator, n: int) -> tuple[str, list[float]]:
    """A non-finite vector of n entries (one or all entries NaN, +inf or -inf)."""
    bad = float(rng.choice([np.nan, np.inf, -np.inf]))
    v = rng.uniform(-1.0, 1.0, n)
    if rng.random() < 0.5:
        v[:] = bad
    else:
        v[rng.integers(n)] = bad
    return str(bad), v.tolist()


def make_episode(seed: int, solver: str, ticks: int | None, robot: RobotModel) -> Episode:
    """The episode of ``seed``: a pure function of the seed (and the solver and tick count given)."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(200, 501))
    n = ticks if ticks is not None else n
    table = bool(rng.random() < 0.9)
    scene = "table" if table else str(rng.choice(["empty", "none"]))
    start = str(rng.choice(START_KINDS, p=[0.35, 0.25, 0.2, 0.2]))
    q0 = start_q(rng, robot, start)
    hands = {"left": hand_spec(rng, table, hold=False), "right": hand_spec(rng, table, hold=rng.random() < 0.5)}
    alignment = None
    if rng.random() < 0.4:
        alignment = {"side": str(rng.choice(["left", "right"])), "direction": unit(rng).tolist(),
                     "gain": float(rng.uniform(0.02, 0.2)), "axis_weight": float(10.0 ** rng.uniform(-1.0, 1.0))}
    posture = None
    if rng.random() < 0.9:
        posture = {"weight": float(10.0 ** rng.uniform(-3.0, -1.0)), "gain": 0.05, "at_start": bool(rng.random() < 0.5)}
    damping = float(10.0 ** rng.uniform(-2.0, 0.0)) if rng.random() < 0.8 else None
    base = None
    r = rng.random()
    if r < 0.15:  # base free: a pose target far away
        d = rng.uniform(2.0, 50.0) * np.r_[unit(rng)[:2], 0.0]
        base = {"mode": "pose", "target": [float(d[0]), float(d[1]), float(rng.uniform(-np.pi, np.pi))],
                "weight": float(10.0 ** rng.uniform(-1.0, 2.0)), "gain": float(rng.uniform(0.05, 1.0))}
    elif r < 0.25:  # a fast velocity request, forward and turning: the wheel-speed limit
        base = {"mode": "velocity", "velocity": [float(rng.uniform(-2.0, 2.0)), 0.0, float(rng.uniform(-3.0, 3.0))],
                "weight": float(10.0 ** rng.uniform(0.0, 2.0)), "gain": 1.0}
    episode = Episode(seed, solver, n, scene, start, q0.tolist(), hands, alignment, posture, damping, base)
    lo, hi = 10, max(11, n - 20)
    task_names = ["left", "right"] + [k for k, v in (("alignment", alignment), ("posture", posture),
                                                     ("damping", damping), ("base", base)) if v is not None]
    if rng.random() < 0.5:
        for _ in range(int(rng.integers(1, 3))):
            side = str(rng.choice(["left", "right"]))
            kind = target_kind(rng, table)
            episode.events.append(Event(int(rng.integers(lo, hi)), "target",
                                        {"side": side, "kind": kind, "offset": target_offset(rng, kind)}))
    if rng.random() < 0.5:
        for _ in range(int(rng.integers(1, 3))):
            episode.events.append(Event(int(rng.integers(lo, hi)), "weight",
                                        {"task": str(rng.choice(task_names)),
                                         "factor": float(10.0 ** rng.uniform(-3.0, 3.0))}))
    if rng.random() < 0.3:
        for _ in range(int(rng.integers(1, 4))):
            what = str(rng.choice(["left_target", "right_target", "posture", "weight", "direction"]))
            label, value = bad_value(rng, 3 if what != "posture" else robot.nv)
            if what == "weight":  # a scalar weight: NaN, inf or negative
                value = [float(rng.choice([np.nan, np.inf, -1.0]))]
                label = str(value[0])
            episode.events.append(Event(int(rng.integers(lo, hi)), "bad_setter",
                                        {"what": what, "task": str(rng.choice(task_names)), "value": value,
                                         "label": label}))
    episode.events.sort(key=lambda e: e.tick)
    return episode


def solver_of(seed: int, solver: str) -> str:
    return SOLVERS[seed % len(SOLVERS)] if solver == "all" else solver


# -- the independent distance measurement -----------------------------------------------------------------


class Distances:
    """Signed distances of the scene's pairs by ``mj_geomDistance`` on a model built here (not ``Scene``'s).

    Pairs: every robot geom (a geom on a body other than the world) with every obstacle, and the
    self-collision candidates of ``wbc.scene.default_self_pairs``, as ``Scene`` declares them.
    """

    def __init__(self, robot: RobotModel, obstacles: list[Obstacle], distmax: float = NEAR) -> None:
        spec = mujoco.MjSpec.from_file(str(robot.description.mjcf_path))
        for ob in obstacles:
            geom = spec.worldbody.add_geom()
            geom.name, geom.type = ob.name, SHAPES[ob.shape][0]
            geom.size[: ob.size.size] = ob.size
            geom.pos, geom.quat = ob.pos, ob.quat
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        m = self.model
        robot_geoms = [m.geom(i).name for i in range(m.ngeom) if m.geom_bodyid[i] > 0]
        self.obstacle_pairs = [(a, ob.name) for a in robot_geoms for ob in obstacles]
        self.self_pairs = default_self_pairs(robot_geoms)
        self.distmax = distmax
        self._ids = {kind: np.array([[m.geom(a).id, m.geom(b).id] for a, b in pairs], dtype=int).reshape(-1, 2)
                     for kind, pairs in (("obstacle", self.obstacle_pairs), ("self", self.self_pairs))}
        self._names = {"obstacle": self.obstacle_pairs, "self": self.self_pairs}

    def nearest(self, q: np.ndarray) -> dict[str, tuple[float, str]]:
        """{'obstacle' | 'self': (smallest distance, capped at distmax; its pair 'a|b')} at q."""
        d = self.data
        d.qpos[:] = q
        mujoco.mj_kinematics(self.model, d)
        out = {}
        for kind, ids in self._ids.items():
            best, name = self.distmax, ""
            if ids.size:
                # a pair whose bounding spheres are further apart than distmax cannot be nearer (skip the collider)
                gap = (np.linalg.norm(d.geom_xpos[ids[:, 0]] - d.geom_xpos[ids[:, 1]], axis=1)
                       - self.model.geom_rbound[ids[:, 0]] - self.model.geom_rbound[ids[:, 1]])
                for k in np.flatnonzero(gap < self.distmax):
                    dist = mujoco.mj_geomDistance(self.model, d, int(ids[k, 0]), int(ids[k, 1]), self.distmax, None)
                    if dist < best:
                        best, name = float(dist), "|".join(self._names[kind][k])
            out[kind] = (best, name)
        return out


# -- running an episode -----------------------------------------------------------------------------------


@dataclass
class Violation:
    tick: int
    kind: str
    value: float
    detail: str


@dataclass
class Result:
    """What an episode reports (picklable, small)."""

    seed: int
    solver: str
    ticks: int = 0
    relaxed: int = 0
    braking: int = 0
    hazards: list[str] = field(default_factory=list)
    violations: dict[str, dict[str, Any]] = field(default_factory=dict)  # class -> count, worst, first_tick
    first: list[Violation] = field(default_factory=list)  # the first violations (for the replay)
    tag_ticks: dict[str, int] = field(default_factory=dict)
    tag_relaxed: dict[str, int] = field(default_factory=dict)
    combos: dict[str, int] = field(default_factory=dict)  # the major hazards present on each relaxed tick
    soft_rows: dict[str, int] = field(default_factory=dict)  # relaxed ticks by the kind of row that gave way
    stages: dict[str, int] = field(default_factory=dict)  # relaxed ticks by the last relaxation stage
    rejected_setters: int = 0
    obstacle_clear: bool = True
    self_clear: bool = True
    min_obstacle: float = math.inf
    min_self: float = math.inf
    tick_times: list[float] = field(default_factory=list)
    wall: float = 0.0

    def add(self, v: Violation, keep: int = 200) -> None:
        entry = self.violations.setdefault(v.kind, {"count": 0, "worst": v.value, "first_tick": v.tick,
                                                    "detail": v.detail})
        entry["count"] += 1
        worse = v.value < entry["worst"] if v.kind in MIN_CLASSES else v.value > entry["worst"]
        if worse:
            entry["worst"], entry["detail"] = v.value, v.detail
        if len(self.first) < keep:
            self.first.append(v)


# The tick-level hazards that the combination table (``combos``) reports.
MAJOR = ("table_near", "self_near", "target:unreachable", "target:far", "target:huge", "target:through_table",
         "weight_jump_recent", "target_jump_recent", "start:outside", "start:at_limit", "base_pose",
         "base_velocity")


class Runner:
    """The robot, the table scene and the independent distance model, built once per process."""

    def __init__(self) -> None:
        self.robot = RobotModel("humanoid15")
        obstacles = load_obstacles(TABLE)
        self.scene = Scene(self.robot, obstacles)
        self.empty_scene = Scene(self.robot, [])
        self.distances = {True: Distances(self.robot, obstacles), False: Distances(self.robot, [])}
        mine = self.distances[True]
        if tuple(mine.obstacle_pairs + mine.self_pairs) != self.scene.pairs:  # the same pairs, measured apart
            raise RuntimeError("the re-measured pairs are not the pairs of wbc.scene.Scene")
        self.stop = ControllerConfig().obstacles.stop_distance
        lim, g = self.robot.limits, self.robot.description.base
        self.geometry = g
        # Ruckig's DoFs as Controller builds them: [forward path, yaw, joints]
        self.v_max = np.r_[min(lim.velocity[0], g.wheel_radius * g.max_wheel_speed),
                           min(lim.velocity[2], 2 * g.wheel_radius * g.max_wheel_speed / g.track_width),
                           lim.velocity[3:]]
        self.a_max = np.r_[lim.acceleration[0], lim.acceleration[2], lim.acceleration[3:]]
        self.j_max = np.r_[lim.jerk[0], lim.jerk[2], lim.jerk[3:]]

    def smoother_velocity(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        yaw = q[2]
        return np.r_[to_forward(yaw, dq[0], dq[1]), dq[2], dq[3:]]

    def build(self, ep: Episode) -> tuple[Controller, dict[str, Any], dict[str, np.ndarray]]:
        robot = self.robot
        q0 = np.array(ep.q0)
        robot.update(q0)
        tasks: dict[str, Any] = {}
        starts = {}
        for side, h in ep.hands.items():
            task = FrameTask(robot, side, position_weight=h["position_weight"],
                             orientation_weight=h["orientation_weight"], mode=h["mode"], gain=h["gain"])
            task.set_target_from_configuration(robot)
            starts[side] = robot.position(task.frame).copy()
            task.set_target(starts[side] + np.array(h["offset"]))
            tasks[side] = task
        if ep.alignment:
            a = ep.alignment
            task = EllipsoidAlignmentTask(robot, a["side"], axis_weight=a["axis_weight"], gain=a["gain"])
            task.set_direction(np.array(a["direction"]))
            tasks["alignment"] = task
        if ep.posture:
            p = ep.posture
            tasks["posture"] = PostureTask(robot, weight=p["weight"], gain=p["gain"],
                                           target=q0 if p["at_start"] else None)
        if ep.damping is not None:
            tasks["damping"] = DampingTask(robot, ep.damping)
        if ep.base:
            b = ep.base
            task = BaseTask(robot, weight=b["weight"], dt=DT, gain=b["gain"])
            if b["mode"] == "pose":
                task.set_target(np.array(b["target"]))
            else:
                task.set_velocity(np.array(b["velocity"]))
            tasks["base"] = task
        config = ControllerConfig(dt=DT, solver=ep.solver)
        scene = {"table": self.scene, "empty": self.empty_scene, "none": None}[ep.scene]
        controller = Controller(robot, list(tasks.values()), standard_constraints(robot, config, scene),
                                config=config)
        return controller, tasks, starts

    def apply(self, event: Event, tasks: dict[str, Any], starts: dict[str, np.ndarray], out: Result, k: int,
              labels: dict[str, str]) -> None:
        data = event.data
        if event.kind == "target":
            tasks[data["side"]].set_target(starts[data["side"]] + np.array(data["offset"]))
            labels[data["side"]] = data["kind"]
        elif event.kind == "weight":
            task = tasks[data["task"]]
            task.weight = np.asarray(task.weight) * data["factor"]
        elif event.kind == "bad_setter":
            self._bad_setter(data, tasks, out, k)

    def _bad_setter(self, data: dict[str, Any], tasks: dict[str, Any], out: Result, k: int) -> None:
        """A non-finite value through a setter: it must raise InputError and leave the task as it was."""
        what, value = data["what"], np.array(data["value"])
        if what in ("left_target", "right_target"):
            task = tasks[what.split("_")[0]]
            call: Callable[[], None] = lambda: task.set_target(value)  # noqa: E731
            state = lambda: task.p_world_target  # noqa: E731
        elif what == "posture":
            if "posture" not in tasks:
                return
            task = tasks["posture"]
            call, state = (lambda: task.set_target(value)), (lambda: task.q_target)
        elif what == "direction":
            if "alignment" not in tasks:
                return
            task = tasks["alignment"]
            call, state = (lambda: task.set_direction(value)), (lambda: task.direction)
        else:
            task = tasks[data["task"]]

            def call() -> None:
                task.weight = float(value[0])

            state = lambda: task.weight  # noqa: E731
        before = np.array(state(), dtype=float, copy=True)
        try:
            call()
        except InputError:
            out.rejected_setters += 1
        except Exception as exc:  # the wrong exception type: a caller catching InputError would crash
            out.add(Violation(k, "setter_error", 1.0, f"{what} {data['label']}: {type(exc).__name__}: {exc}"))
            return
        else:
            out.add(Violation(k, "setter_accepted", 1.0, f"{what} accepted {data['label']}"))
        after = np.array(state(), dtype=float)
        if not np.array_equal(before, after, equal_nan=True):
            out.add(Violation(k, "setter_changed_state", 1.0, f"{what} changed by a rejected {data['label']}"))

    def run(self, ep: Episode, record: Callable[[int, Any, list[Violation]], None] | None = None,
            timeout: float = math.inf) -> Result:
        """Run the episode; ``record(k, command, violations)`` is called after every tick (the replay). Past
        ``timeout`` s the episode stops with a 'timeout' violation, keeping the statistics of its ticks."""
        start_time = time.perf_counter()
        out = Result(ep.seed, ep.solver, hazards=ep.hazards())
        robot = self.robot
        controller, tasks, starts = self.build(ep)
        distances = self.distances[ep.scene == "table"]
        q = np.array(ep.q0)
        dq = np.zeros(robot.nv)
        near0 = distances.nearest(q)
        out.obstacle_clear = near0["obstacle"][0] >= self.stop
        out.self_clear = near0["self"][0] >= self.stop
        near = near0
        lim = robot.limits
        v_prev = self.smoother_velocity(q, dq)
        a_prev = np.zeros_like(v_prev)
        labels = {side: h["kind"] for side, h in ep.hands.items()}
        events = list(ep.events)
        last_weight = last_target = last_bad = -(10**9)
        static_tags = [t for t in ep.hazards() if not t.startswith(("target:", "weight", "bad_setter"))
                       and t != "target"]
        relaxed_before = 0
        for k in range(ep.ticks):
            if time.perf_counter() - start_time > timeout:
                elapsed = time.perf_counter() - start_time
                out.add(Violation(k, "timeout", elapsed, f"episode over {timeout:g} s at tick {k}"))
                break
            while events and events[0].tick <= k:
                event = events.pop(0)
                self.apply(event, tasks, starts, out, k, labels)
                last_weight = k if event.kind == "weight" else last_weight
                last_target = k if event.kind == "target" else last_target
                last_bad = k if event.kind == "bad_setter" else last_bad
            tags = set(static_tags)
            tags |= {f"target:{kind}" for kind in labels.values()}
            if near["obstacle"][0] < NEAR and ep.scene == "table":
                tags.add("table_near")
            if near["self"][0] < 0.04:
                tags.add("self_near")
            if k - last_weight < RECENT:
                tags.add("weight_jump_recent")
            if k - last_target < RECENT:
                tags.add("target_jump_recent")
            if k - last_bad < RECENT:
                tags.add("bad_setter_recent")
            state = RobotState(t=k * DT, q=q, dq=dq)
            t0 = time.perf_counter()
            try:
                command = controller.tick(state)
            except Exception as exc:  # tick must never raise
                out.add(Violation(k, "exception", 1.0, f"{type(exc).__name__}: {exc}"))
                out.ticks = k + 1
                break
            out.tick_times.append(time.perf_counter() - t0)
            out.ticks = k + 1
            found: list[Violation] = []
            relaxed = controller.relaxed > relaxed_before
            relaxed_before = controller.relaxed
            flags = command.diagnostics.get("flags", [])
            if command.braking:
                out.braking += 1
            for tag in tags:
                out.tag_ticks[tag] = out.tag_ticks.get(tag, 0) + 1
            if relaxed:
                out.relaxed += 1
                for tag in tags:
                    out.tag_relaxed[tag] = out.tag_relaxed.get(tag, 0) + 1
                combo = "+".join(sorted(t for t in tags if t in MAJOR)) or "(none of the major hazards)"
                out.combos[combo] = out.combos.get(combo, 0) + 1
                stage = [f for f in flags if f.startswith("relaxed_")][-1:] or ["?"]
                stage = stage[0] + ("+braking" if command.braking else "")
                out.stages[stage] = out.stages.get(stage, 0) + 1
                # 'relaxed_rows: no slack' is a first solve that failed on a problem the soft one solves exactly
                kinds = sorted({_row_kind(label) for label in command.diagnostics.get("soft_rows", {})})
                key = f"{stage}: " + ("+".join(kinds) or "no slack")
                out.soft_rows[key] = out.soft_rows.get(key, 0) + 1
            qc, dqc, wheels = command.q, command.dq, np.asarray(command.wheel_speeds)
            if not (np.all(np.isfinite(qc)) and np.all(np.isfinite(dqc)) and np.all(np.isfinite(wheels))):
                found.append(Violation(k, "non_finite", 1.0, "non-finite command"))
            else:
                self._check(k, q, qc, dqc, wheels, lim, found)
                v = self.smoother_velocity(qc, dqc)
                a = (v - v_prev) / DT
                excess = np.abs(a) - self.a_max
                if np.any(excess > RATE_TOL * self.a_max):
                    i = int(np.argmax(excess / self.a_max))
                    found.append(Violation(k, "acceleration", float(excess[i] / self.a_max[i]),
                                           f"dof {self._dof(i)}: |a| = {abs(a[i]):.6g} > {self.a_max[i]:.6g}"))
                jerk = np.abs(a - a_prev) / DT - self.j_max
                if k > 0 and np.any(jerk > RATE_TOL * self.j_max):
                    i = int(np.argmax(jerk / self.j_max))
                    found.append(Violation(k, "jerk", float(jerk[i] / self.j_max[i]),
                                           f"dof {self._dof(i)}: jerk over by {jerk[i]:.6g}"))
                v_prev, a_prev = v, a
                near = distances.nearest(qc)
                for kind, clear in (("obstacle", out.obstacle_clear and ep.scene == "table"),
                                    ("self", out.self_clear and ep.scene != "none")):
                    d, pair = near[kind]
                    if not clear:
                        continue
                    if kind == "obstacle":
                        out.min_obstacle = min(out.min_obstacle, d)
                    else:
                        out.min_self = min(out.min_self, d)
                    if d < self.stop - DISTANCE_TOL:
                        found.append(Violation(k, f"{kind}_distance", d, f"{pair} at {d * 1e3:.2f} mm"
                                               + (" (relaxed)" if relaxed else "")))
            for v_ in found:
                out.add(v_)
            if record is not None:
                record(k, command, found)
            if found and any(f.kind == "non_finite" for f in found):
                break
            q, dq = qc.copy(), dqc.copy()
        out.wall = time.perf_counter() - start_time
        return out

    def _dof(self, i: int) -> str:
        return ("base_forward", "base_yaw", *self.robot.joint_names[3:])[i]

    def _check(self, k: int, q: np.ndarray, qc: np.ndarray, dqc: np.ndarray, wheels: np.ndarray, lim: Any,
               found: list[Violation]) -> None:
        """Position (never further out than the measured q), velocity, lateral and wheel checks of one command."""
        lo, hi = np.minimum(lim.q_min, q), np.maximum(lim.q_max, q)
        over = np.maximum(lo - qc, qc - hi)
        if np.any(over > POSITION_TOL):
            i = int(np.argmax(over))
            found.append(Violation(k, "position", float(over[i]), f"{self.robot.joint_names[i]} over by {over[i]:.3g}"))
        v = self.smoother_velocity(qc, dqc)
        excess = np.abs(v) - self.v_max
        if np.any(excess > RATE_TOL * self.v_max):
            i = int(np.argmax(excess / self.v_max))
            found.append(Violation(k, "velocity", float(excess[i] / self.v_max[i]),
                                   f"dof {self._dof(i)}: |v| = {abs(v[i]):.6g} > {self.v_max[i]:.6g}"))
        lateral = abs(float(lateral_row(qc[2]) @ dqc[:3]))
        if lateral > LATERAL_TOL:
            found.append(Violation(k, "lateral", lateral, f"lateral base velocity {lateral:.3g} m/s"))
        limit = self.geometry.max_wheel_speed
        w = float(np.max(np.abs(wheels)))
        if w > limit + RATE_TOL:
            found.append(Violation(k, "wheel_speed", w, f"wheel speed {w:.4g} rad/s > {limit:g} "
                                   f"(forward {v[0]:.3g} m/s, yaw rate {v[1]:.3g} rad/s)"))
        expected = wheel_speeds(float(v[0]), float(v[1]), self.geometry)
        mismatch = float(np.max(np.abs(wheels - expected)))
        if mismatch > 1e-9:
            found.append(Violation(k, "wheel_mismatch", mismatch, f"wheel speeds off the base twist by {mismatch:.3g}"))


def _row_kind(label: str) -> str:
    if label.startswith("wheel"):
        return "wheel"
    if label.endswith("|table"):
        return "obstacle"
    return "self" if "|" in label else label


# -- workers ----------------------------------------------------------------------------------------------


def _worker(conn: Connection, solver: str, ticks: int | None, timeout: float) -> None:
    runner = Runner()
    while True:
        seed = conn.recv()
        if seed is None:
            return
        try:
            episode = make_episode(seed, solver_of(seed, solver), ticks, runner.robot)
            conn.send(runner.run(episode, timeout=timeout))
        except Exception as exc:  # the tool's own failure: report it, keep the worker
            result = Result(seed, solver_of(seed, solver))
            result.add(Violation(0, "exception", 1.0, f"fuzz tool: {type(exc).__name__}: {exc}"))
            conn.send(result)


class _Slot:
    """A worker process, its pipe, and the seed it is running since when."""

    def __init__(self, ctx: Any, solver: str, ticks: int | None, timeout: float) -> None:
        self.conn, child = ctx.Pipe()
        self.process = ctx.Process(target=_worker, args=(child, solver, ticks, timeout), daemon=True)
        self.process.start()
        child.close()
        self.seed: int | None = None
        self.since = 0.0


def run_many(seeds: list[int], solver: str, ticks: int | None, workers: int, timeout: float,
             progress: bool = True) -> list[Result]:
    """Every seed's episode in ``workers`` processes; an episode over ``timeout`` s is a 'timeout' failure: it
    stops between ticks with the statistics so far, or, when one tick hangs, its worker is killed at
    ``HARD_TIMEOUT`` x timeout and replaced."""
    ctx = mp.get_context("fork")
    hard = HARD_TIMEOUT * timeout
    slots = [_Slot(ctx, solver, ticks, timeout) for _ in range(max(1, min(workers, len(seeds))))]
    pending, results = list(seeds), []
    done_at = time.perf_counter()

    def feed(slot: _Slot) -> None:
        if pending:
            slot.seed, slot.since = pending.pop(0), time.perf_counter()
            slot.conn.send(slot.seed)
        else:
            slot.seed = None

    for slot in slots:
        feed(slot)
    while any(s.seed is not None for s in slots):
        busy = [s for s in slots if s.seed is not None]
        now = time.perf_counter()
        left = min(s.since + hard - now for s in busy)
        ready = wait([s.conn for s in busy], timeout=max(0.0, left))
        for slot in busy:
            if slot.conn in ready:
                try:
                    results.append(slot.conn.recv())
                except EOFError:  # the worker died (a crash inside a solver): report and replace it
                    results.append(_failed(slot.seed, solver, "exception", "worker process died"))
                    slots[slots.index(slot)] = slot = _Slot(ctx, solver, ticks, timeout)
                feed(slot)
            elif time.perf_counter() - slot.since >= hard:
                results.append(_failed(slot.seed, solver, "timeout", f"one tick hung: worker killed at {hard:g} s"))
                slot.process.kill()
                slot.process.join()
                new = _Slot(ctx, solver, ticks, timeout)
                slots[slots.index(slot)] = new
                feed(new)
        if progress and time.perf_counter() - done_at > 10.0:
            done_at = time.perf_counter()
            print(f"  {len(results)}/{len(seeds)} episodes", file=sys.stderr, flush=True)
    for slot in slots:
        slot.conn.send(None)
        slot.process.join(timeout=5)
    return sorted(results, key=lambda r: r.seed)


def _failed(seed: int, solver: str, kind: str, detail: str) -> Result:
    result = Result(seed, solver_of(seed, solver))
    result.add(Violation(0, kind, 1.0, detail))
    return result


# -- summary ----------------------------------------------------------------------------------------------


def summarize(results: list[Result], max_tick_ms: float) -> dict[str, Any]:
    groups: dict[str, list[Result]] = {"all": results}
    for r in results:
        groups.setdefault(r.solver, []).append(r)
    out: dict[str, Any] = {"solvers": {}}
    for name, rs in groups.items():
        ticks = sum(r.ticks for r in rs)
        times = np.concatenate([np.asarray(r.tick_times) for r in rs]) if rs else np.zeros(0)
        classes: dict[str, Any] = {}
        for r in rs:
            for kind, v in r.violations.items():
                c = classes.setdefault(kind, {"count": 0, "episodes": 0, "worst": v["worst"], "worst_seed": r.seed,
                                              "worst_detail": v["detail"], "first_seed": r.seed})
                c["count"] += v["count"]
                c["episodes"] += 1
                worse = v["worst"] < c["worst"] if kind in MIN_CLASSES else v["worst"] > c["worst"]
                if worse:
                    c["worst"], c["worst_seed"], c["worst_detail"] = v["worst"], r.seed, v["detail"]
                c["first_seed"] = min(c["first_seed"], r.seed)

        def pct(p: float, times: np.ndarray = times) -> float:
            return float(np.percentile(times, p)) * 1e3 if times.size else math.nan

        slowest = max(rs, key=lambda r: max(r.tick_times, default=0.0)) if rs else None
        out["solvers"][name] = {
            "episodes": len(rs), "ticks": ticks, "classes": classes,
            "relaxed": sum(r.relaxed for r in rs), "braking": sum(r.braking for r in rs),
            "relaxed_fraction": sum(r.relaxed for r in rs) / max(ticks, 1),
            "braking_fraction": sum(r.braking for r in rs) / max(ticks, 1),
            "rejected_setters": sum(r.rejected_setters for r in rs),
            "tick_ms": {"p50": pct(50), "p99": pct(99), "p99.9": pct(99.9),
                        "max": float(times.max()) * 1e3 if times.size else math.nan,
                        "max_seed": slowest.seed if slowest else None},
            "clear_start_episodes": {"obstacle": sum(r.obstacle_clear and "scene:table" in r.hazards for r in rs),
                                     "self": sum(r.self_clear and "scene:none" not in r.hazards for r in rs)},
            "min_obstacle_distance": _min_with_seed(rs, "min_obstacle"),
            "min_self_distance": _min_with_seed(rs, "min_self"),
        }
    # The relaxed ticks by hazard class (all solvers together, and per solver for the relaxed count).
    tag_ticks, tag_relaxed, combos, soft, stages = Counter(), Counter(), Counter(), Counter(), Counter()
    for r in results:
        tag_ticks.update(r.tag_ticks)
        tag_relaxed.update(r.tag_relaxed)
        combos.update(r.combos)
        soft.update(r.soft_rows)
        stages.update(r.stages)
    total_relaxed = max(sum(r.relaxed for r in results), 1)
    out["relaxed_by_hazard"] = {t: {"ticks": n, "relaxed": tag_relaxed[t], "fraction": tag_relaxed[t] / n,
                                    "share_of_relaxed": tag_relaxed[t] / total_relaxed}
                                for t, n in sorted(tag_ticks.items(), key=lambda kv: -tag_relaxed[kv[0]])}
    out["relaxed_combos"] = dict(combos.most_common(15))
    out["relaxed_soft_rows"] = dict(soft.most_common())
    out["relaxed_stages"] = dict(stages.most_common())
    worst_relaxed = sorted(results, key=lambda r: -r.relaxed)[:10]
    out["most_relaxed_episodes"] = [{"seed": r.seed, "solver": r.solver, "relaxed": r.relaxed, "ticks": r.ticks,
                                     "hazards": r.hazards} for r in worst_relaxed if r.relaxed]
    out["failed_episodes"] = [{"seed": r.seed, "solver": r.solver, "classes": sorted(r.violations),
                               "hazards": r.hazards} for r in results
                              if set(r.violations) & set(ZERO_CLASSES)]
    all_ = out["solvers"]["all"]
    missed = [c for c in ZERO_CLASSES if c in all_["classes"]]
    if all_["relaxed_fraction"] >= RELAXED_TARGET:
        missed.append(f"relaxed fraction {all_['relaxed_fraction']:.4f} >= {RELAXED_TARGET}")
    if max_tick_ms > 0 and all_["tick_ms"]["max"] >= max_tick_ms:
        missed.append(f"longest tick {all_['tick_ms']['max']:.1f} ms >= {max_tick_ms:g} ms")
    out["missed_targets"] = missed
    return out


def _min_with_seed(rs: list[Result], key: str) -> dict[str, Any]:
    finite = [r for r in rs if math.isfinite(getattr(r, key))]
    if not finite:
        return {"value": None, "seed": None}
    r = min(finite, key=lambda r: getattr(r, key))
    return {"value": getattr(r, key), "seed": r.seed}


def print_summary(s: dict[str, Any]) -> None:
    names = [n for n in ("all", *SOLVERS) if n in s["solvers"]]
    cols = {n: s["solvers"][n] for n in names}
    print("\n" + " | ".join(["", *names]))
    for label, f in (("episodes", lambda c: str(c["episodes"])), ("ticks", lambda c: str(c["ticks"])),
                     ("relaxed", lambda c: f"{c['relaxed']} ({100 * c['relaxed_fraction']:.2f} %)"),
                     ("braking", lambda c: f"{c['braking']} ({100 * c['braking_fraction']:.2f} %)"),
                     ("rejected setters", lambda c: str(c["rejected_setters"])),
                     ("tick p50 / p99 / p99.9 / max ms",
                      lambda c: "{:.2f} / {:.2f} / {:.2f} / {:.1f} (seed {})".format(
                          *(c["tick_ms"][k] for k in ("p50", "p99", "p99.9", "max", "max_seed")))),
                     ("min obstacle distance (clear starts)", lambda c: _fmt_min(c["min_obstacle_distance"])),
                     ("min self distance (clear starts)", lambda c: _fmt_min(c["min_self_distance"]))):
        print(" | ".join([label, *(f(cols[n]) for n in names)]))
    print("\nviolation class | " + " | ".join(names) + "   (count; worst; first seed / worst seed)")
    for kind in (*ZERO_CLASSES, *REPORT_ONLY):
        cells = []
        for n in names:
            c = cols[n]["classes"].get(kind)
            cells.append("0" if c is None else f"{c['count']} in {c['episodes']} ep; {c['worst']:.4g}; "
                                              f"s{c['first_seed']}/s{c['worst_seed']}")
        print(" | ".join([kind, *cells]))
    print("\nworst cases:")
    for kind, c in s["solvers"]["all"]["classes"].items():
        print(f"  {kind}: seed {c['worst_seed']}: {c['worst_detail']}")
    print("\nrelaxed ticks by hazard class (a tick counts under every class present on it):")
    print("hazard | ticks with it | relaxed | relaxed fraction | share of all relaxed")
    for tag, v in s["relaxed_by_hazard"].items():
        print(f"{tag} | {v['ticks']} | {v['relaxed']} | {100 * v['fraction']:.2f} % | "
              f"{100 * v['share_of_relaxed']:.1f} %")
    print("\nrelaxed ticks by the combination of major hazards on the tick:")
    for combo, n in s["relaxed_combos"].items():
        print(f"  {n:6d}  {combo}")
    print("relaxed ticks by the rows that gave way:", s["relaxed_soft_rows"])
    print("relaxed ticks by the last stage:", s["relaxed_stages"])
    if s["most_relaxed_episodes"]:
        print("most relaxed episodes:", ", ".join(f"{e['seed']} ({e['solver']}, {e['relaxed']}/{e['ticks']})"
                                                  for e in s["most_relaxed_episodes"]))
    print("\nmissed targets:", "; ".join(s["missed_targets"]) if s["missed_targets"] else "none")


def _fmt_min(m: dict[str, Any]) -> str:
    if m["value"] is None:
        return "-"
    at_cap = ">= " if m["value"] >= NEAR else ""  # distances are measured up to NEAR only
    return f"{at_cap}{1e3 * m['value']:.2f} mm (seed {m['seed']})"


# -- replay and shrink -------------------------------------------------------------------------------------


def replay(seed: int, solver: str, ticks: int | None, episode: Episode | None = None) -> Result:
    runner = Runner()
    episode = episode or make_episode(seed, solver_of(seed, solver), ticks, runner.robot)
    print(json.dumps(asdict(episode), default=str))

    def record(k: int, command: Any, found: list[Violation]) -> None:
        flags = command.diagnostics.get("flags", [])
        for v in found:
            print(f"tick {k}: {v.kind} {v.value:.6g}: {v.detail}  flags={flags} "
                  f"soft_rows={command.diagnostics.get('soft_rows', {})} error={command.diagnostics.get('error', '')}")

    result = runner.run(episode, record)
    print(f"seed {seed} ({episode.solver}): {result.ticks} ticks, {result.relaxed} relaxed, {result.braking} braking, "
          f"max tick {1e3 * max(result.tick_times, default=0.0):.2f} ms, classes {sorted(result.violations)}")
    return result


def shrink(seed: int, solver: str, ticks: int | None) -> Episode:
    """Drop hazards and shorten the episode while every target class it fails still fails."""
    runner = Runner()
    episode = make_episode(seed, solver_of(seed, solver), ticks, runner.robot)
    target = set(runner.run(episode).violations) & set(ZERO_CLASSES)
    if not target:
        print(f"seed {seed}: no target class fails")
        return episode

    def fails(ep: Episode) -> bool:
        return bool(set(runner.run(ep).violations) & target)

    def candidates(ep: Episode) -> list[Episode]:
        found = runner.run(ep).violations
        first = min(found[c]["first_tick"] for c in target if c in found)
        out = [replace(ep, ticks=first + 1)] if first + 1 < ep.ticks else []
        out += [replace(ep, events=ep.events[:i] + ep.events[i + 1:]) for i in range(len(ep.events))]
        out += [replace(ep, **{name: None}) for name in ("alignment", "posture", "damping", "base")
                if getattr(ep, name) is not None]
        if ep.hands["right"]["kind"] != "hold":
            hands = dict(ep.hands, right=dict(ep.hands["right"], kind="hold", offset=[0.0, 0.0, 0.0]))
            out.append(replace(ep, hands=hands))
        return out

    changed = True
    while changed:
        changed = False
        for cand in candidates(episode):
            if fails(cand):
                episode, changed = cand, True
                break
    print(f"shrunk seed {seed} failing {sorted(target)}:")
    print(json.dumps(asdict(episode), default=str, indent=1))
    return episode


# -- command line -------------------------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", help="A:B, the seeds A..B-1")
    ap.add_argument("--episodes", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0, help="first seed with --episodes")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--solver", choices=[*SOLVERS, "all"], default="all")
    ap.add_argument("--ticks", type=int, help="ticks per episode (default: 200-500, drawn from the seed)")
    ap.add_argument("--timeout", type=float, default=60.0, help="seconds per episode")
    ap.add_argument("--max-tick-ms", type=float, default=20.0, help="target for the longest tick (0: none)")
    ap.add_argument("--replay", type=int, metavar="SEED")
    ap.add_argument("--shrink", type=int, metavar="SEED")
    ap.add_argument("--json", type=Path, metavar="FILE")
    args = ap.parse_args(argv)
    if args.replay is not None:
        result = replay(args.replay, args.solver, args.ticks)
        return int(bool(set(result.violations) & set(ZERO_CLASSES)))
    if args.shrink is not None:
        shrink(args.shrink, args.solver, args.ticks)
        return 0
    if args.seeds:
        a, b = (int(x) for x in args.seeds.split(":"))
        seeds = list(range(a, b))
    else:
        seeds = list(range(args.seed, args.seed + args.episodes))
    start = time.perf_counter()
    results = run_many(seeds, args.solver, args.ticks, args.workers, args.timeout)
    summary = summarize(results, args.max_tick_ms)
    summary["run"] = {"seeds": [seeds[0], seeds[-1] + 1], "solver": args.solver, "workers": args.workers,
                      "timeout_s": args.timeout, "wall_s": time.perf_counter() - start}
    print_summary(summary)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(summary, indent=1, default=str))
    return 1 if summary["missed_targets"] else 0


if __name__ == "__main__":
    sys.exit(main())
