"""Scenario files: a task for the robot as data, run by ``wbc run`` (``wbc.run``); format in the README.

A scenario is a TOML (or JSON) table: the robot, the scene (obstacles, self-collision, free objects), the
mode (``plan``: the lead hand of each path phase follows an offline plan, ``wbc.planner``; ``reactive``: the
controller alone), the controller, tracking and planner parameters, an optional start configuration of the
joints (``[start.q]``, joint name -> rad; the rest at home), and a list of phases run one after the other.
The world frame is the base's pose at the start (x forward, y left, z up; metres): a base's odometry starts
there, on the servo bus as in simulation. A phase lasts ``duration`` s (a path phase: its path's duration plus
``settle`` s by default) and says what each hand and the base do:

- a hand with ``waypoints`` (a cubic spline, or straight segments blended by ``blend_radius`` arcs) or a
  ``samples`` file (``wbc.paths.load_path``) follows that path, its desired major axis the tangent, a fixed
  ``axis`` or per-waypoint ``axes``; ``detour = true`` bends the waypoints around the obstacles first;
- a hand with ``hold = true`` keeps its world position from the phase start (a hand on an object); a hand
  not named keeps its arm's joints instead and moves with the torso (a 5-joint arm cannot hold a world pose
  while the hip moves under it, and a held position would fight the other hand's plan);
- ``relative = true``: the right hand keeps its pose in the left hand's frame (a coordinated lift or carry:
  the left hand leads, the right follows through the relative Jacobian);
- ``base``: "hold" (default), ``{goal = [x, y, yaw]}`` (drive there, non-holonomic), or
  ``{velocity = [forward, yaw_rate]}`` (m/s, rad/s);
- ``grasp`` / ``release``: ``["left:cup", ...]``: the hand takes (or lets go of) a free object at the phase
  start (in simulation a weld, ``wbc.backends.mujoco_sim``).

Every value is checked when the file is read; an error names the file, the field and the value.
``resolved()`` is the scenario with every default filled in and every file inlined: written beside a run's
results, it repeats the run exactly (``wbc run DIR/scenario.json``).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, fields, is_dataclass
from pathlib import Path
from typing import Any

import numpy as np

from wbc.controller_config import ControllerConfig
from wbc.errors import ConfigError, InputError
from wbc.fields import Fields, dataclass_from_mapping, numbers_of, parse_json, parse_toml, read_text, shown
from wbc.obstacles import Obstacle, load_obstacles, parse_obstacle, parse_obstacles
from wbc.paths import PathSamples, detour, load_path, parse_path, polyline_path, spline_path
from wbc.planner import PlannerConfig
from wbc.record import SIDES
from wbc.robot import data_directory
from wbc.tracking import TrackingConfig

MODES = ("plan", "reactive")
SETTLE = 0.5  # s a path phase lasts beyond its path by default: the hand settles on the last point
DETOUR_CLEARANCE = 0.06  # m a detoured path keeps from the obstacles' surfaces (the hand's own size is ~4 cm)
_TOP = ("name", "description", "robot", "mode", "rate_hz", "seed", "start", "scene", "objects", "controller",
        "tracking", "planner", "phases")
_SCENE = ("obstacles", "obstacles_file", "self_collision")
_PHASE = ("name", "duration", "settle", "base", "left", "right", "grasp", "release", "relative")
_HAND = ("waypoints", "samples", "speed", "acceleration", "blend_radius", "axis", "axes", "detour", "hold")
_START = ("q",)


@dataclass(frozen=True)
class SceneObject:
    """A free body of the simulated scene (a cup, a box): an ``Obstacle``'s shape and pose, and ``mass`` kg."""

    shape: Obstacle
    mass: float

    @property
    def name(self) -> str:
        return self.shape.name


@dataclass(frozen=True)
class HandTarget:
    """What one hand does in a phase: follow ``path``, or (``hold``) keep its world position from the phase
    start, or neither (its arm's joints kept)."""

    side: str
    path: PathSamples | None = None
    hold: bool = False


@dataclass(frozen=True)
class BaseTarget:
    """What the base does in a phase: ``mode`` 'hold' | 'goal' (``value`` (3,) x, y m and yaw rad, world) |
    'velocity' (``value`` (2,) forward m/s and yaw rate rad/s)."""

    mode: str = "hold"
    value: np.ndarray = field(default_factory=lambda: np.zeros(0))


@dataclass(frozen=True)
class Phase:
    """One phase (module docstring). ``duration`` s; ``hands`` side -> ``HandTarget``; ``grasp`` and
    ``release`` (side, object name) pairs; ``relative``: the right hand held in the left hand's frame."""

    name: str
    duration: float
    hands: dict[str, HandTarget]
    base: BaseTarget
    grasp: tuple[tuple[str, str], ...] = ()
    release: tuple[tuple[str, str], ...] = ()
    relative: bool = False

    @property
    def paths(self) -> dict[str, PathSamples]:
        """side -> path of the hands that follow one."""
        return {side: h.path for side, h in self.hands.items() if h.path is not None}

    @property
    def lead(self) -> str | None:
        """The hand whose path is planned in plan mode: the left one if it has a path, else the right."""
        return next(iter(self.paths), None)


@dataclass(frozen=True)
class Scenario:
    """A parsed scenario file (module docstring). ``source`` names the file in messages."""

    name: str
    description: str
    robot: str
    mode: str
    rate_hz: float
    seed: int
    start_q: dict[str, float]
    obstacles: tuple[Obstacle, ...]
    self_collision: bool
    objects: tuple[SceneObject, ...]
    controller: ControllerConfig
    tracking: TrackingConfig
    planner: PlannerConfig
    phases: tuple[Phase, ...]
    source: str
    raw: dict[str, Any] = field(repr=False, default_factory=dict)

    @property
    def duration(self) -> float:
        """The scenario's length, s (the sum of its phases)."""
        return float(sum(p.duration for p in self.phases))

    def with_mode(self, mode: str) -> Scenario:
        """The same scenario in ``mode``."""
        if mode not in MODES:
            raise InputError(f"--mode = {shown(mode)}: expected one of {list(MODES)}")
        raw = dict(self.raw, mode=mode)
        return parse_scenario(raw, self.source, base_dir=None)

    def shortened(self, factor: float) -> Scenario:
        """The scenario with every phase's settle and fixed duration scaled by ``factor`` (0, 1]: for tests and
        previews. Paths and drives keep their speed: a path phase keeps its path, a drive its duration."""
        raw = json.loads(json.dumps(self.raw))
        for phase in raw["phases"]:
            phase["settle"] = phase["settle"] * factor
            if phase_has_path(phase):
                phase.pop("duration", None)
            elif not (isinstance(phase["base"], dict) and "goal" in phase["base"]):
                phase["duration"] = phase["duration"] * factor
        return parse_scenario(raw, self.source, base_dir=None)

    def resolved(self) -> dict[str, Any]:
        """The scenario as plain data with every default and every file inlined (module docstring)."""
        return json.loads(json.dumps(self.raw))


def phase_has_path(phase: dict[str, Any]) -> bool:
    """Whether a resolved phase table has a hand that follows a path."""
    return any(isinstance(phase.get(side), dict) and "hold" not in phase[side] for side in SIDES)


def _plain(value: Any) -> Any:
    """``value`` as JSON-able data (dataclasses, arrays, tuples)."""
    if is_dataclass(value) and not isinstance(value, type):
        return {f.name: _plain(getattr(value, f.name)) for f in fields(value)}
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value


def _config(cls: type, top: Fields, key: str) -> Any:
    return dataclass_from_mapping(cls, top.get(key, {}), top.file, key)


def _obstacles(scene: Fields, base_dir: Path | None) -> tuple[Obstacle, ...]:
    out: list[Obstacle] = []
    if "obstacles_file" in scene.data:
        name = scene.string("obstacles_file")
        path = Path(name) if base_dir is None or Path(name).is_absolute() else base_dir / name
        if not path.is_file():
            raise scene.error("obstacles_file", f"an obstacle file (no file {str(path)!r})")
        out.extend(load_obstacles(path))
    if "obstacles" in scene.data:
        out.extend(parse_obstacles({"obstacles": scene.get("obstacles")}, f"{scene.file}: scene"))
    names = [o.name for o in out]
    if len(set(names)) != len(names):
        raise ConfigError(f"{scene.file}: scene: obstacle names {names} are not unique")
    return tuple(out)


def _objects(top: Fields, obstacles: tuple[Obstacle, ...]) -> tuple[SceneObject, ...]:
    entries = top.get("objects", [])
    if not isinstance(entries, list):
        raise top.error("objects", "a list of tables (TOML: [[objects]])")
    out: list[SceneObject] = []
    taken = {o.name for o in obstacles}
    for i, raw in enumerate(entries):
        entry = Fields(raw, top.file, f"objects[{i}]")
        parsed = parse_obstacle(entry, extra=("mass",))
        if parsed.name in taken:
            raise entry.error("name", "a name no obstacle or other object has")
        taken.add(parsed.name)
        out.append(SceneObject(parsed, entry.number("mass", 0.1, above=0.0)))
    return tuple(out)


def _hand(phase: Fields, side: str, obstacles: tuple[Obstacle, ...], base_dir: Path | None,
          dt: float) -> tuple[HandTarget, dict[str, Any]]:
    """The phase's target for hand ``side`` and its resolved table."""
    if side not in phase.data:
        return HandTarget(side), {"hold": False}
    hand = phase.table(side)
    hand.keys(_HAND)
    given = {"waypoints", "samples"} & set(hand.data)
    if not given:
        hold = hand.boolean("hold") if "hold" in hand.data else False
        return HandTarget(side, hold=hold), {"hold": hold}
    if "hold" in hand.data:
        raise hand.error("hold", "absent for a hand with waypoints or samples")
    if len(given) == 2:
        raise hand.error("samples", "either waypoints or samples, not both")
    name = f"{phase.get('name', phase.path)}.{side}"
    where = f"{hand.file}: {hand.path}"
    if "samples" in hand.data:
        extra = sorted(set(hand.data) - {"samples"})
        if extra:
            raise hand.error(extra[0], "absent: a samples path carries its own timing and axes")
        samples = hand.get("samples")
        if isinstance(samples, str):
            file = Path(samples) if base_dir is None or Path(samples).is_absolute() else base_dir / samples
            if not file.is_file():
                raise hand.error("samples", f"a path file (no file {str(file)!r})")
            path = load_path(file, dt)
        else:
            path = parse_path(samples, f"{where}.samples", name, dt)
        return HandTarget(side, path), {"samples": {"t": path.t.tolist(), "position": path.position.tolist(),
                                                    "axis": path.axis.tolist()}}
    waypoints = np.array(_rows(hand, "waypoints"))
    if "axis" in hand.data and "axes" in hand.data:
        raise hand.error("axes", "either axis or axes, not both")
    axes = None
    if "axis" in hand.data:
        axes = np.repeat(hand.numbers("axis", 3)[None, :], len(waypoints), axis=0)
    elif "axes" in hand.data:
        axes = np.array(_rows(hand, "axes"))
    speed = hand.number("speed", 0.1, above=0.0)
    acceleration = hand.number("acceleration", 0.5, above=0.0)
    blend = hand.number("blend_radius", 0.0, at_least=0.0)
    try:
        if "detour" in hand.data and hand.boolean("detour"):
            if axes is not None:
                raise hand.error("detour", "false with given axes (a detour adds waypoints)")
            waypoints = detour(waypoints, obstacles, DETOUR_CLEARANCE)
        if blend > 0.0:
            path = polyline_path(waypoints, blend, speed, acceleration, dt, axes, name)
        else:
            path = spline_path(waypoints, speed, acceleration, dt, axes, name)
    except InputError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    resolved = {"waypoints": waypoints.tolist(), "speed": speed, "acceleration": acceleration,
                "blend_radius": blend}
    if axes is not None:
        resolved["axes"] = axes.tolist()
    return HandTarget(side, path), resolved


def _rows(table: Fields, key: str) -> list[list[float]]:
    """The list of 3-vectors at ``key``, each finite."""
    value = table.get(key)
    if not isinstance(value, list) or len(value) < 2:
        raise table.error(key, "a list of at least two [x, y, z] lists")
    return [numbers_of(row, f"{table.label(key)}[{i}]", 3).tolist() for i, row in enumerate(value)]


def _base(phase: Fields) -> tuple[BaseTarget, Any]:
    raw = phase.get("base", "hold")
    if raw == "hold":
        return BaseTarget(), "hold"
    base = phase.table("base")
    base.keys(("goal", "velocity"))
    if len(base.data) != 1:
        raise phase.error("base", '"hold", {goal = [x, y, yaw]} or {velocity = [forward, yaw_rate]}')
    mode = next(iter(base.data))
    value = base.numbers(mode, 3 if mode == "goal" else 2)
    return BaseTarget(mode, value), {mode: value.tolist()}


def _grips(phase: Fields, key: str, objects: tuple[SceneObject, ...]) -> tuple[tuple[str, str], ...]:
    out = []
    names = {o.name for o in objects}
    for item in phase.strings(key) if key in phase.data else ():
        side, _, name = item.partition(":")
        if side not in SIDES or name not in names:
            raise ConfigError(f"{phase.label(key)} = {shown(item)}: expected 'left:OBJECT' or 'right:OBJECT' "
                              f"with an object of the scenario ({sorted(names)})")
        out.append((side, name))
    return tuple(out)


def parse_scenario(data: Any, source: str, base_dir: Path | None = None) -> Scenario:
    """A ``Scenario`` from parsed TOML/JSON ``data``; ``source`` names the file in errors; ``base_dir``: where
    relative file names in it are found (None: the data is resolved, nothing to find)."""
    top = Fields(data, source)
    top.keys(_TOP, required=("name", "phases"))
    name = top.string("name")
    mode = top.string("mode", "plan")
    if mode not in MODES:
        raise top.error("mode", f"one of {list(MODES)}")
    rate = top.number("rate_hz", 100.0, above=0.0)
    controller = _config(ControllerConfig, top, "controller")
    if abs(controller.dt * rate - 1.0) > 1e-9:
        controller = dataclass_from_mapping(ControllerConfig, {**_plain(controller), "dt": 1.0 / rate}, source,
                                            "controller")
    tracking, planner = _config(TrackingConfig, top, "tracking"), _config(PlannerConfig, top, "planner")
    scene = top.table("scene", {})
    scene.keys(_SCENE)
    obstacles = _obstacles(scene, base_dir)
    self_collision = scene.boolean("self_collision") if "self_collision" in scene.data else True
    objects = _objects(top, obstacles)
    start = top.table("start", {})
    start.keys(_START)
    start_q = {}
    if "q" in start.data:
        q = start.table("q")
        start_q = {k: q.number(k) for k, _ in q.items()}
    entries = top.get("phases")
    if not isinstance(entries, list) or not entries:
        raise top.error("phases", "a non-empty list of tables (TOML: [[phases]])")
    phases, raw_phases = [], []
    for i, entry in enumerate(entries):
        phase = Fields(entry, source, f"phases[{i}]")
        phase.keys(_PHASE, required=("name",))
        hands, raw_hands = {}, {}
        for side in SIDES:
            hands[side], raw_hands[side] = _hand(phase, side, obstacles, base_dir, controller.dt)
        base, raw_base = _base(phase)
        settle = phase.number("settle", SETTLE, at_least=0.0)
        longest = max((h.path.duration for h in hands.values() if h.path is not None), default=None)
        if longest is None:
            duration = phase.number("duration", above=0.0)
        else:
            duration = phase.number("duration", longest + settle, above=0.0)
            if duration < longest:
                raise phase.error("duration", f"at least the path's {longest:.3f} s")
        relative = phase.boolean("relative") if "relative" in phase.data else False
        if relative and hands["right"].path is not None:
            raise phase.error("relative", "false when the right hand has its own path (it follows the left)")
        phases.append(Phase(phase.string("name"), duration, hands, base, _grips(phase, "grasp", objects),
                            _grips(phase, "release", objects), relative))
        raw_phases.append({"name": phases[-1].name, "duration": duration, "settle": settle, "base": raw_base,
                           **raw_hands, "grasp": [f"{s}:{o}" for s, o in phases[-1].grasp],
                           "release": [f"{s}:{o}" for s, o in phases[-1].release], "relative": relative})
    names = [p.name for p in phases]
    if len(set(names)) != len(names):
        raise ConfigError(f"{source}: phases: names {names} are not unique")
    raw = {"name": name, "description": top.string("description", ""), "robot": top.string("robot", "humanoid15"),
           "mode": mode, "rate_hz": rate, "seed": top.integer("seed", 0, at_least=0),
           "start": {"q": start_q},
           "scene": {"obstacles": [_plain({k: v for k, v in asdict(o).items()}) for o in obstacles],
                     "self_collision": self_collision},
           "objects": [{**_plain(asdict(o.shape)), "mass": o.mass} for o in objects],
           "controller": _plain(controller), "tracking": _plain(tracking), "planner": _plain(planner),
           "phases": raw_phases}
    return Scenario(name, raw["description"], raw["robot"], mode, rate, raw["seed"], start_q, obstacles,
                    self_collision, objects, controller, tracking, planner, tuple(phases), source, raw)


def load_scenario(path: str | Path) -> Scenario:
    """Read a scenario file (.toml or .json; module docstring); errors name the file and the field."""
    path = Path(path)
    if path.suffix not in (".toml", ".json"):
        raise ConfigError(f"{path}: unknown scenario file type {path.suffix!r} (expected .toml or .json)")
    text = read_text(path)
    data = parse_toml(text, str(path)) if path.suffix == ".toml" else parse_json(text, str(path))
    return parse_scenario(data, str(path), path.parent)


def scenarios_directory() -> Path:
    """The folder of the shipped scenarios (``wbc.robot.data_directory``)."""
    return data_directory("scenarios")


def shipped_scenarios() -> dict[str, Path]:
    """name -> file of every shipped scenario (the ``.toml`` files of ``scenarios_directory()``)."""
    return {path.stem: path for path in sorted(scenarios_directory().glob("*.toml"))}


def find_scenario(name_or_file: str) -> Path:
    """A scenario file given by path, or a shipped scenario's name; ``InputError`` naming the shipped ones."""
    path = Path(name_or_file)
    if path.suffix in (".toml", ".json"):
        if not path.is_file():
            raise InputError(f"scenario file {name_or_file!r}: no such file")
        return path
    if path.is_dir() and (path / "scenario.json").is_file():  # a run's output folder: repeat that run
        return path / "scenario.json"
    shipped = shipped_scenarios()
    if name_or_file not in shipped:
        raise InputError(f"scenario {name_or_file!r}: not a scenario file and not a shipped scenario "
                         f"(shipped: {sorted(shipped)})")
    return shipped[name_or_file]


def with_overrides(scenario: Scenario, params: Any, source: str, seed: int | None = None) -> Scenario:
    """``scenario`` with the ``controller``, ``tracking`` and ``planner`` tables of ``params`` (parsed TOML)
    merged over its own, and with ``seed`` (the planner's too) when given."""
    table = Fields(params, source)
    table.keys(("controller", "tracking", "planner"))
    raw = json.loads(json.dumps(scenario.raw))
    for key, value in table.items():
        Fields(value, source, key)  # a table, or a ConfigError naming it
        raw[key] = _merged(raw[key], value)
    if seed is not None:
        raw["seed"] = seed
        raw["planner"]["seed"] = seed
    return parse_scenario(raw, f"{scenario.source} with {source}", base_dir=None)


def _merged(base: dict[str, Any], over: Any) -> dict[str, Any]:
    out = dict(base)
    for key, value in over.items():
        out[key] = _merged(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out
