"""The servo-bus hardware file (``robots/<name>/hardware.toml``) as data, validated against the robot.

Mapping of a joint angle q (rad) to its servo's position ticks:
``ticks = zero_offset + direction * ticks_per_radian * q``; velocities use the bus-wide ``velocity_unit``
(rad/s per servo velocity unit), with the same ``direction``. Wheels map the same way, to their wheel angle.
Every error names the file, the entry and the field.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from wbc.backends.base import BASE_JOINTS
from wbc.errors import ConfigError
from wbc.robot import RobotModel

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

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
        try:
            data = tomllib.loads(path.read_text())
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{path}: invalid TOML: {exc}") from exc
        return cls.from_dict(data, robot, path)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], robot: RobotModel, path: Path = Path("hardware.toml")
                  ) -> HardwareConfig:
        """Validate an already parsed hardware table (see ``load``)."""

        def fail(where: str, text: str) -> ConfigError:
            return ConfigError(f"{path}: {where}: {text}")

        for key in data:
            if key not in _TOP_FIELDS and key not in _OPTIONAL_FIELDS:
                raise fail(key, f"unknown field (expected {[*_TOP_FIELDS, *_OPTIONAL_FIELDS]})")
        for key in _TOP_FIELDS:
            if key not in data:
                raise fail(key, "missing field")
        baud = data["baud_rate"]
        if baud not in BAUD_RATES:
            raise fail("baud_rate", f"{baud!r} is not a Dynamixel baud rate {list(BAUD_RATES)}")
        latency = _number(data["latency_timer_ms"], "latency_timer_ms", fail)
        if not latency > 0:
            raise fail("latency_timer_ms", f"{latency!r}: expected a positive number of milliseconds")
        unit = _number(data["velocity_unit"], "velocity_unit", fail)
        poll = data["error_poll_period"]
        if not isinstance(poll, int) or isinstance(poll, bool) or poll < 1:
            raise fail("error_poll_period", f"{poll!r}: expected a positive integer (ticks)")
        watchdog = data.get("bus_watchdog_ms", _OPTIONAL_FIELDS["bus_watchdog_ms"])
        if isinstance(watchdog, bool) or not isinstance(watchdog, int) or watchdog % BUS_WATCHDOG_UNIT_MS \
                or not 0 <= watchdog <= 127 * BUS_WATCHDOG_UNIT_MS:
            raise fail("bus_watchdog_ms", f"{watchdog!r}: expected 0 (off) or a multiple of {BUS_WATCHDOG_UNIT_MS} "
                                          f"ms in [{BUS_WATCHDOG_UNIT_MS}, {127 * BUS_WATCHDOG_UNIT_MS}]")
        timeout = reply_timeout_ms(latency)
        if watchdog and not watchdog > 2 * timeout:
            # a tick can wait out two reply timeouts without sending (a failed poll, then a failed read)
            raise fail("bus_watchdog_ms", f"{watchdog}: must exceed two reply timeouts, 2 x {timeout:g} ms (the "
                                          f"timeout is 2 x latency_timer_ms + 2), or the servos stop on a lost reply")

        used: dict[int, str] = {}
        joints: dict[int, ServoMap] = {}
        revolute = {robot.joint_names[i]: i for i in range(robot.nq) if robot.joint_names[i] not in BASE_JOINTS}
        for name, entry in dict(data["joints"]).items():
            where = f"joints.{name}"
            if name in BASE_JOINTS:
                raise fail(where, "the base joints have no servo (the wheels drive the base)")
            if name not in revolute:
                raise fail(where, f"unknown joint {name!r} (joints: {list(revolute)})")
            servo = _servo(entry, where, _JOINT_FIELDS, fail, name, revolute[name], used)
            lo, hi = robot.limits.q_min[servo.q_index], robot.limits.q_max[servo.q_index]
            if not (lo <= servo.min < servo.max <= hi):
                raise fail(where, f"limits [min, max] = [{servo.min}, {servo.max}] must be increasing and inside "
                                  f"the model's range [{lo}, {hi}]")
            joints[servo.q_index] = servo
        missing = [name for name, i in revolute.items() if i not in joints]
        if missing:
            raise fail("joints", f"no entry for joint(s) {missing}")

        wheels = dict(data["wheels"])
        for side in wheels:
            if side not in ("left", "right"):
                raise fail(f"wheels.{side}", "unknown wheel (expected 'left' and 'right')")
        pair = []
        for side in ("left", "right"):
            if side not in wheels:
                raise fail("wheels", f"missing entry {side!r}")
            pair.append(_servo(wheels[side], f"wheels.{side}", _WHEEL_FIELDS, fail, f"{side}_wheel", -1, used))
        return cls(path, str(data["port"]), int(baud), latency, unit, poll, tuple(joints[i] for i in sorted(joints)),
                   (pair[0], pair[1]), watchdog)


def _number(value: Any, where: str, fail: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        raise fail(where, f"{value!r}: expected a positive number")
    return float(value)


def _finite(value: Any, where: str, fail: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise fail(where, f"{value!r}: expected a finite number")
    return float(value)


def _servo(entry: Any, where: str, fields: tuple[str, ...], fail: Any, name: str, q_index: int,
           used: dict[int, str]) -> ServoMap:
    if not isinstance(entry, Mapping):
        raise fail(where, f"expected a table with fields {list(fields)}")
    for key in entry:
        if key not in fields:
            raise fail(where, f"unknown field {key!r} (expected {list(fields)})")
    for key in fields:
        if key not in entry:
            raise fail(where, f"missing field {key!r}")
    sid = entry["id"]
    if not isinstance(sid, int) or isinstance(sid, bool) or not 0 <= sid <= MAX_ID:
        raise fail(f"{where}.id", f"{sid!r}: expected an integer in [0, {MAX_ID}]")
    if sid in used:
        raise fail(f"{where}.id", f"id {sid} is already used by {used[sid]}")
    used[sid] = where
    direction = entry["direction"]
    if direction not in (1, -1) or isinstance(direction, bool):
        raise fail(f"{where}.direction", f"{direction!r}: expected 1 or -1")
    zero = entry.get("zero_offset", 0)
    if not isinstance(zero, int) or isinstance(zero, bool) or not 0 <= zero < 4096:
        raise fail(f"{where}.zero_offset", f"{zero!r}: expected an integer tick in [0, 4095]")
    lo, hi = -math.inf, math.inf
    if "min" in fields:
        lo, hi = (_finite(entry[k], f"{where}.{k}", fail) for k in ("min", "max"))
    return ServoMap(name, sid, q_index, zero, int(direction),
                    _number(entry["ticks_per_radian"], f"{where}.ticks_per_radian", fail), lo, hi)
