"""The randomised conditions of ``wbc tune --robust N``: what changes between the runs a trial is scored on.

A ``Condition`` is drawn from a seed (``draw``), so a trial's runs can be replayed exactly: the study records
the seeds. It changes

- the **start configuration**: each joint (not the base) starts ``start_q`` rad or less from the scenario's
  start (uniform, kept ``LIMIT_KEEP`` inside the limits);
- the **targets and paths**: one offset (uniform in ±``path_offset`` m per axis, half that in z) moves every
  path of every phase and every free object (in x and y: a cup stays on its table), and every inner waypoint
  gets its own offset in ±``waypoint_jitter`` m (the ends stay, so a phase that carries on from the last one
  still starts where it ended);
- the **control rate**: one of ``rates_hz`` (the paths are sampled at it; the gains are per tick);
- **sensor noise**: Gaussian, σ ``noise_q`` on q and ``noise_dq`` on dq, on what the controller sees
  (``Interference.measure``; the record keeps the true state);
- **command latency**: one of ``latency_ticks`` ticks between the controller's command and the plant
  (``Interference.deliver``; before the first command arrives the servos hold where they are);
- the **servo model**: the MuJoCo servos' kp and kv scaled by factors in ``servo_kp`` and ``servo_kv``
  (``MujocoBackend.scale_servos``; the command's lead keeps the nominal kv/kp).

``NOMINAL`` changes nothing: the scenario as written. The ranges come from the space file's ``[robust]``
table (``RobustConfig``; defaults in ``default_space.toml``).
"""

from __future__ import annotations

import json
from collections import deque
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from wbc.errors import ConfigError
from wbc.fields import Fields, integer, number, shown
from wbc.record import SIDES
from wbc.robot import RobotModel
from wbc.scenario import Scenario, parse_scenario
from wbc.state import Command, RobotState

LIMIT_KEEP = 0.05  # rad a perturbed start keeps inside each joint limit
_ROBUST_KEYS = ("rates_hz", "start_q", "path_offset", "waypoint_jitter", "noise_q", "noise_dq", "latency_ticks",
                "servo_kp", "servo_kv")


@dataclass(frozen=True)
class RobustConfig:
    """The ranges of the randomised conditions (module docstring)."""

    rates_hz: tuple[float, ...] = (100.0, 125.0, 500.0 / 3.0, 250.0, 500.0)
    start_q: float = 0.05
    path_offset: float = 0.01
    waypoint_jitter: float = 0.005
    noise_q: float = 0.0005
    noise_dq: float = 0.005
    latency_ticks: tuple[int, ...] = (1, 2)
    servo_kp: tuple[float, float] = (0.8, 1.25)
    servo_kv: tuple[float, float] = (0.8, 1.25)

    @classmethod
    def from_table(cls, data: Any, source: str) -> RobustConfig:
        """From a space file's ``[robust]`` table (missing keys keep the defaults); ``ConfigError`` naming the
        file and the field."""
        table = Fields(data, source, "robust")
        table.keys(_ROBUST_KEYS)
        kwargs: dict[str, Any] = {}
        for key in ("start_q", "path_offset", "waypoint_jitter", "noise_q", "noise_dq"):
            if key in table.data:
                kwargs[key] = table.number(key, at_least=0)
        if "rates_hz" in table.data:
            kwargs["rates_hz"] = tuple(_list(table, "rates_hz", lambda v, f: number(v, f, above=0)))
        if "latency_ticks" in table.data:
            kwargs["latency_ticks"] = tuple(_list(table, "latency_ticks",
                                                  lambda v, f: integer(v, f, at_least=0, at_most=10)))
        for key in ("servo_kp", "servo_kv"):
            if key in table.data:
                low, high = table.numbers(key, 2)
                if not 0 < low <= high:
                    raise table.error(key, "[low, high] factors with 0 < low <= high")
                kwargs[key] = (float(low), float(high))
        return cls(**kwargs)


def _list(table: Fields, key: str, check: Any) -> list[Any]:
    value = table.get(key)
    if not isinstance(value, list) or not value:
        raise table.error(key, "a non-empty list")
    return [check(v, f"{table.label(key)}[{i}]") for i, v in enumerate(value)]


@dataclass(frozen=True)
class Condition:
    """One run's conditions (module docstring). ``seed`` None: nominal. ``start_q``: joint -> offset, rad;
    ``path_offset`` (3,) m; ``rate_hz`` None: the scenario's."""

    seed: int | None = None
    rate_hz: float | None = None
    start_q: dict[str, float] = field(default_factory=dict)
    path_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    waypoint_jitter: float = 0.0
    noise_q: float = 0.0
    noise_dq: float = 0.0
    latency_ticks: int = 0
    servo_kp: float = 1.0
    servo_kv: float = 1.0

    @property
    def nominal(self) -> bool:
        return self.seed is None

    def describe(self) -> dict[str, Any]:
        """As plain data (what a study records for replay)."""
        return json.loads(json.dumps(asdict(self)))

    def interference(self) -> Interference | None:
        """The sensor noise and command latency of this condition for one run, or None without either."""
        if self.noise_q == 0 and self.noise_dq == 0 and self.latency_ticks == 0:
            return None
        return Interference(self.noise_q, self.noise_dq, self.latency_ticks, 0 if self.seed is None else self.seed)

    def apply(self, scenario: Scenario) -> Scenario:
        """``scenario`` with this condition's rate, start configuration, paths and objects."""
        if self.nominal:
            return scenario
        raw = json.loads(json.dumps(scenario.raw))
        if self.rate_hz is not None:
            raw["rate_hz"] = self.rate_hz
        start = dict(raw["start"]["q"])
        for name, offset in self.start_q.items():
            start[name] = start.get(name, 0.0) + offset
        raw["start"]["q"] = start
        offset = np.array(self.path_offset)
        rng = np.random.default_rng([self.seed, 1])
        for phase in raw["phases"]:
            for side in SIDES:
                hand = phase.get(side)
                if not isinstance(hand, dict):
                    continue
                if "waypoints" in hand:
                    points = np.array(hand["waypoints"], dtype=float) + offset
                    inner = rng.uniform(-self.waypoint_jitter, self.waypoint_jitter, (len(points), 3))
                    points[1:-1] += inner[1:-1]
                    hand["waypoints"] = points.tolist()
                elif "samples" in hand:
                    hand["samples"]["position"] = (np.array(hand["samples"]["position"]) + offset).tolist()
        for obj in raw["objects"]:
            obj["pos"] = (np.array(obj["pos"]) + np.array([offset[0], offset[1], 0.0])).tolist()
        return parse_scenario(raw, f"{scenario.source} (condition seed {self.seed})", base_dir=None)


NOMINAL = Condition()


def draw(seed: int, config: RobustConfig, robot: RobotModel, scenario: Scenario) -> Condition:
    """The condition of ``seed`` (a non-negative integer) within ``config``'s ranges, for ``scenario``'s
    start on ``robot``."""
    seed = integer(seed, "condition seed", at_least=0)
    rng = np.random.default_rng([seed, 0])
    base = set(robot.group_indices.get("base", np.zeros(0, dtype=int)).tolist())
    lim = robot.limits
    try:
        q0 = robot.q_from_dict(scenario.start_q, base=robot.q_home)
    except Exception as exc:  # an unknown joint: the scenario's own error
        raise ConfigError(f"{scenario.source}: start: {exc}") from None
    start = {}
    for i, name in enumerate(robot.joint_names):
        offset = float(rng.uniform(-config.start_q, config.start_q))
        if i in base or config.start_q == 0:
            continue
        value = float(np.clip(q0[i] + offset, lim.q_min[i] + LIMIT_KEEP, lim.q_max[i] - LIMIT_KEEP))
        if lim.q_min[i] + LIMIT_KEEP > lim.q_max[i] - LIMIT_KEEP:
            continue
        start[name] = value - q0[i]
    a = config.path_offset
    offset = rng.uniform([-a, -a, -a / 2], [a, a, a / 2])
    rate = float(config.rates_hz[rng.integers(len(config.rates_hz))])
    latency = int(config.latency_ticks[rng.integers(len(config.latency_ticks))])
    kp = float(np.exp(rng.uniform(*np.log(config.servo_kp))))
    kv = float(np.exp(rng.uniform(*np.log(config.servo_kv))))
    return Condition(seed, rate, start, (float(offset[0]), float(offset[1]), float(offset[2])),
                     config.waypoint_jitter, config.noise_q, config.noise_dq, latency, kp, kv)


class Interference:
    """Sensor noise and command latency between the plant and the controller (a ``wbc.run.Disturbance``):
    ``measure`` adds Gaussian noise (σ ``noise_q`` rad, ``noise_dq`` rad/s) to the state the controller sees;
    ``deliver`` hands the plant the command of ``latency`` ticks ago (before the first one arrives: hold the
    measured position, wheels stopped). Seeded: one seed, one noise sequence."""

    def __init__(self, noise_q: float, noise_dq: float, latency: int, seed: int) -> None:
        self.noise_q, self.noise_dq, self.latency = float(noise_q), float(noise_dq), int(latency)
        self.rng = np.random.default_rng([seed, 2])
        self._queue: deque[Command] = deque()

    def measure(self, state: RobotState) -> RobotState:
        if self.noise_q == 0 and self.noise_dq == 0:
            return state
        q = np.asarray(state.q, dtype=float)
        dq = np.asarray(state.dq, dtype=float)
        return RobotState(state.t, q + self.rng.normal(0.0, self.noise_q, q.shape),
                          dq + self.rng.normal(0.0, self.noise_dq, dq.shape), state.base_twist, state.health)

    def deliver(self, command: Command, state: RobotState) -> Command:
        if self.latency == 0:
            return command
        self._queue.append(command)
        if len(self._queue) > self.latency:
            return self._queue.popleft()
        return Command(t=command.t, q=np.array(state.q, dtype=float), dq=np.zeros_like(np.asarray(command.dq)),
                       wheel_speeds=np.zeros(2), diagnostics=command.diagnostics)


def conditions_for(seeds: list[int], config: RobustConfig, robot: RobotModel,
                   scenario: Scenario) -> list[Condition]:
    """The conditions of ``seeds``; no seed: the nominal condition alone."""
    return [draw(s, config, robot, scenario) for s in seeds] if seeds else [NOMINAL]


def check_seed(value: Any, label: str) -> int:
    """A seed: an integer >= 0, else ``ConfigError`` naming it."""
    try:
        return integer(value, label, at_least=0)
    except ConfigError:
        raise ConfigError(f"{label} = {shown(value)}: expected an integer >= 0") from None
