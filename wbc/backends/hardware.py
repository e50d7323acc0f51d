"""The servo-bus hardware file (``robots/<name>/hardware.toml``) as data, validated against the robot.

Mapping of a joint angle q (rad) to its servo's position ticks:
``ticks = zero_offset + direction * ticks_per_radian * q``; velocities use the bus-wide ``velocity_unit``
(rad/s per servo velocity unit), with the same ``direction``. Wheels map the same way, to their wheel angle.
Every error names the file, the entry and the field.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from wbc.backends.backend import BASE_JOINTS
from wbc.errors import ConfigError
from wbc.fields import Fields, read_toml
from wbc.robot import RobotModel

MAX_ID = 252  # Protocol 2.0: 253..255 are reserved or broadcast
BAUD_RATES = (9600, 57600, 115200, 1000000, 2000000, 3000000, 4000000, 4500000)
_JOINT_FIELDS = ("id", "zero_offset", "direction", "ticks_per_radian", "min", "max")
_WHEEL_FIELDS = ("id", "direction", "ticks_per_radian")
_TOP_FIELDS = ("port", "baud_rate", "latency_timer_ms", "velocity_unit", "error_poll_period", "joints", "wheels")
_OPTIONAL_FIELDS = {"bus_watchdog_ms": 100}
BUS_WATCHDOG_UNIT_MS = 20  # X series Bus Watchdog (98): 1..127 units of 20 ms, 0 off


def reply_timeout_ms(latency_timer_ms: float) -> float:
    """How long the backend waits for a status packet: two USB latency-timer periods and 2 ms of margin."""
    return 2.0 * latency_timer_ms + 2.0


@dataclass(frozen=True)
class ServoMap:
    """One servo: its bus ``id``, the joint (or 'left_wheel' / 'right_wheel') it drives and its scaling.

    ``q_index`` is the joint's index in q (-1 for a wheel); ``min``/``max`` in rad (±inf for a wheel).
    """

    name: str
    id: int
    q_index: int
    zero_offset: int
    direction: int
    ticks_per_radian: float
    min: float
    max: float

    def to_ticks(self, q: float) -> int:
        """Position ticks for angle ``q`` (rad), rounded to the nearest tick."""
        return round(self.zero_offset + self.direction * self.ticks_per_radian * q)

    def from_ticks(self, ticks: int) -> float:
        """Angle (rad) of position ``ticks``."""
        return self.direction * (ticks - self.zero_offset) / self.ticks_per_radian


@dataclass(frozen=True)
class HardwareConfig:
    """The bus: port, baud rate, the USB adapter's latency timer (ms), velocity unit (rad/s per unit), error
    poll period (ticks), servos, and the servos' bus watchdog (ms, optional, default 100; 0 turns it off).

    ``joints`` are in q order (the robot's revolute joints); ``wheels`` is (left, right). ``bus_watchdog_ms``:
    a servo with torque on that receives no instruction packet for this long stops by itself (wheels to zero
    speed, joints hold), so a crashed or killed host cannot leave the wheels turning; a multiple of 20 ms in
    [20, 2540].
    """

    path: Path
    port: str
    baud_rate: int
    latency_timer_ms: float
    velocity_unit: float
    error_poll_period: int
    joints: tuple[ServoMap, ...]
    wheels: tuple[ServoMap, ServoMap]
    bus_watchdog_ms: int = _OPTIONAL_FIELDS["bus_watchdog_ms"]

    @property
    def servos(self) -> tuple[ServoMap, ...]:
        """Every servo of the chain: joints then wheels."""
        return (*self.joints, *self.wheels)

    @classmethod
    def load(cls, path: str | Path, robot: RobotModel) -> HardwareConfig:
        """Read and validate a hardware file against ``robot``; ``ConfigError`` names the bad entry."""
        path = Path(path)
        if not path.is_file():
            raise ConfigError(f"hardware file {path}: not found")
        return cls.from_dict(read_toml(path), robot, path)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], robot: RobotModel, path: Path = Path("hardware.toml")
                  ) -> HardwareConfig:
        """Validate an already parsed hardware table (see ``load``)."""
        top = Fields(data, str(path))
        top.keys((*_TOP_FIELDS, *_OPTIONAL_FIELDS), required=_TOP_FIELDS)
        baud = top.integer("baud_rate")
        if baud not in BAUD_RATES:
            raise top.error("baud_rate", f"a Dynamixel baud rate {list(BAUD_RATES)}")
        port = top.string("port")
        latency = top.number("latency_timer_ms", above=0)
        unit = top.number("velocity_unit", above=0)
        poll = top.integer("error_poll_period", at_least=1)
        watchdog = top.integer("bus_watchdog_ms", _OPTIONAL_FIELDS["bus_watchdog_ms"], at_least=0,
                               at_most=127 * BUS_WATCHDOG_UNIT_MS)
        if watchdog % BUS_WATCHDOG_UNIT_MS:
            raise top.error("bus_watchdog_ms", f"0 (off) or a multiple of {BUS_WATCHDOG_UNIT_MS} ms")
        timeout = reply_timeout_ms(latency)
        if watchdog and not watchdog > 2 * timeout:
            # a tick can wait out two reply timeouts without sending (a failed poll, then a failed read)
            raise ConfigError(f"{top.label('bus_watchdog_ms')} = {watchdog}: must exceed two reply timeouts, "
                              f"2 x {timeout:g} ms (the timeout is 2 x latency_timer_ms + 2), or the servos stop on "
                              f"a lost reply")

        used: dict[int, str] = {}
        joints: dict[int, ServoMap] = {}
        revolute = {robot.joint_names[i]: i for i in range(robot.nq) if robot.joint_names[i] not in BASE_JOINTS}
        table = top.table("joints")
        for name, _ in table.items():
            if name in BASE_JOINTS:
                raise ConfigError(f"{table.label(name)}: the base joints have no servo (the wheels drive the base)")
            if name not in revolute:
                raise ConfigError(f"{table.label(name)}: unknown joint {name!r} (joints: {list(revolute)})")
            servo = _servo(table.table(name), _JOINT_FIELDS, name, revolute[name], used)
            lo, hi = robot.limits.q_min[servo.q_index], robot.limits.q_max[servo.q_index]
            if not (lo <= servo.min < servo.max <= hi):
                raise ConfigError(f"{table.label(name)}: limits [min, max] = [{servo.min}, {servo.max}] must be "
                                  f"increasing and inside the model's range [{lo}, {hi}]")
            joints[servo.q_index] = servo
        missing = [name for name, i in revolute.items() if i not in joints]
        if missing:
            raise ConfigError(f"{top.label('joints')}: no entry for joint(s) {missing}")

        wheels = top.table("wheels")
        wheels.keys(("left", "right"), required=("left", "right"))
        left, right = (_servo(wheels.table(side), _WHEEL_FIELDS, f"{side}_wheel", -1, used)
                       for side in ("left", "right"))
        return cls(path, port, baud, latency, unit, poll, tuple(joints[i] for i in sorted(joints)), (left, right),
                   watchdog)


def _servo(entry: Fields, fields: tuple[str, ...], name: str, q_index: int, used: dict[int, str]) -> ServoMap:
    entry.keys(fields, required=fields)
    sid = entry.integer("id", at_least=0, at_most=MAX_ID)
    if sid in used:
        raise ConfigError(f"{entry.label('id')}: id {sid} is already used by {used[sid]}")
    used[sid] = entry.path
    direction = entry.integer("direction")
    if direction not in (1, -1):
        raise entry.error("direction", "1 or -1")
    zero = entry.integer("zero_offset", 0, at_least=0, at_most=4095)
    lo, hi = (entry.number("min"), entry.number("max")) if "min" in fields else (-math.inf, math.inf)
    return ServoMap(name, sid, q_index, zero, direction, entry.number("ticks_per_radian", above=0), lo, hi)
