"""A Dynamixel Protocol 2.0 servo chain on a pseudo-terminal, for running the serial backend without hardware.

The emulator opens a pty pair, serves the master side and gives the slave path to the client
(``DynamixelBackend(port=emulator.port)``). It answers ping, read, write, sync read and sync write as a
chain of X-series servos with the IDs of ``hardware.toml``. Its packet code is written from the protocol
specification and shares nothing with ``dynamixel-sdk``, so a run cross-checks two implementations:
CRC-16 (polynomial 0x8005, initial value 0, MSB first) and byte stuffing (0xFF 0xFF 0xFD -> 0xFF 0xFF 0xFD 0xFD).

Servos move by one of two plants:

* ``"mujoco"``: the MuJoCo simulation of the robot (``MujocoBackend``, with ``obstacles`` and ``objects``) driven by
  the goal ticks; ``plant_backend()`` hands it out (attach, detach, object_pose) while the serving thread waits;
* ``"first_order"``: each joint approaches its goal with time constant ``tau`` and each wheel its goal speed.

Time: with ``lockstep=dt`` a sync read of present position that follows a sync write of goals advances the
plant by ``dt`` (the control period that write started), so a loop running as fast as possible sees
exactly the plant a simulated loop sees; without it the plant follows the wall clock.

Faults (``Faults``): dropped replies, corrupted CRC, delayed replies (each with a probability per reply,
seeded), a servo reporting an overload (``inject_overload``) and the port disappearing (``vanish``).

Bus watchdog (address 98, as on the X series): 0 off, 1..127 units of 20 ms. A servo with torque on that has
received no valid instruction packet (any instruction, to any ID, on the bus) for that long stops: a wheel's
goal velocity becomes 0, a joint's goal position its present position; the register reads -1 and goal writes
are refused with a Data Range Error (ignored in a sync write) until 98 is written 0. Without ``lockstep``
the plant also moves while nobody talks (a host that died leaves the servos running on their last goals), so
a watchdog stop can be timed; ``watchdog_trips`` holds the ``time.monotonic()`` of each servo's stop.

Run standalone: ``python -m wbc.backends.emulator --plant first_order`` prints the slave path and serves
until Ctrl-C.
"""

from __future__ import annotations

import argparse
import math
import os
import random
import select
import sys
import threading
import time
import tty
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from wbc.backends.hardware import HardwareConfig, ServoMap
from wbc.backends.mujoco_sim import MujocoBackend
from wbc.differential_drive import to_forward, wheel_speeds
from wbc.robot import RobotModel
from wbc.state import Command

# -- Protocol 2.0 --------------------------------------------------------------------------------------

HEADER = b"\xff\xff\xfd\x00"
BROADCAST = 0xFE
PING, READ, WRITE, SYNC_READ, SYNC_WRITE, STATUS = 0x01, 0x02, 0x03, 0x82, 0x83, 0x55
ERR_CRC, ERR_INSTRUCTION, ERR_DATA_RANGE, ERR_ACCESS = 0x03, 0x02, 0x04, 0x07
ALERT = 0x80
OVERLOAD = 0x20  # hardware error status bit 5

# X-series control table (subset); addresses in bytes.
MODEL_NUMBER, FIRMWARE, ID, BAUD, OPERATING_MODE = 0, 6, 7, 8, 11
TORQUE_ENABLE, HARDWARE_ERROR = 64, 70
BUS_WATCHDOG, WATCHDOG_UNIT, WATCHDOG_EXPIRED = 98, 0.020, 0xFF  # s per unit; 0xFF is -1
GOAL_VELOCITY, GOAL_POSITION = 104, 116
PRESENT_VELOCITY, PRESENT_POSITION, PRESENT_TEMPERATURE = 128, 132, 146
EEPROM_END = 64  # addresses below are writable with torque off only
XM430_W350 = 1020


def _crc_table() -> list[int]:
    table = []
    for byte in range(256):
        crc = byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else crc << 1
        table.append(crc & 0xFFFF)
    return table


_CRC = _crc_table()


def crc16(data: bytes | bytearray) -> int:
    """CRC-16 of Protocol 2.0 (poly 0x8005, init 0, not reflected)."""
    crc = 0
    for byte in data:
        crc = ((crc << 8) ^ _CRC[((crc >> 8) ^ byte) & 0xFF]) & 0xFFFF
    return crc


def stuff(body: bytes) -> bytes:
    """Insert 0xFD after every 0xFF 0xFF 0xFD in ``body`` (instruction and parameters)."""
    out = bytearray()
    for byte in body:
        out.append(byte)
        if out[-3:] == b"\xff\xff\xfd":
            out.append(0xFD)
    return bytes(out)


def unstuff(body: bytes) -> bytes:
    """Inverse of ``stuff``."""
    out = bytearray()
    i = 0
    while i < len(body):
        out.append(body[i])
        if out[-3:] == b"\xff\xff\xfd" and i + 1 < len(body) and body[i + 1] == 0xFD:
            i += 1  # drop the stuffing byte
        i += 1
    return bytes(out)


def packet(dxl_id: int, instruction: int, params: bytes) -> bytes:
    """A complete packet: header, id, length, stuffed instruction + params, CRC (little endian)."""
    body = stuff(bytes([instruction]) + params)
    head = HEADER + bytes([dxl_id]) + (len(body) + 2).to_bytes(2, "little")
    frame = head + body
    return frame + crc16(frame).to_bytes(2, "little")


def parse(buffer: bytearray) -> tuple[int, int, bytes, bool] | None:
    """Take the first packet out of ``buffer``: ``(id, instruction, params, crc_ok)``, or None if incomplete.

    Bytes before a header are discarded (line noise, a reply's echo).
    """
    start = buffer.find(HEADER)
    if start < 0:
        del buffer[: max(0, len(buffer) - 3)]
        return None
    del buffer[:start]
    if len(buffer) < 7:
        return None
    total = 7 + int.from_bytes(buffer[5:7], "little")
    if len(buffer) < total:
        return None
    frame = bytes(buffer[:total])
    del buffer[:total]
    ok = crc16(frame[:-2]) == int.from_bytes(frame[-2:], "little")
    body = unstuff(frame[7:-2])
    return frame[4], body[0], body[1:], ok


# -- plants --------------------------------------------------------------------------------------------


class FirstOrderPlant:
    """Joints: q -> goal with time constant ``tau`` (s), speed capped at ``max_speed`` (rad/s); wheels: speed
    -> goal speed with ``tau``. Torque off freezes a joint and lets a wheel coast to rest with ``tau``."""

    def __init__(self, robot: RobotModel, tau: float = 0.03, max_speed: float = 6.0) -> None:
        self.robot = robot
        self.tau, self.max_speed = tau, max_speed
        self.q = robot.q_home.copy()
        self.dq = np.zeros(robot.nq)
        self.goal = self.q.copy()
        self.wheel_angle = np.zeros(2)
        self.wheel_speed = np.zeros(2)
        self.wheel_goal = np.zeros(2)
        self.torque = np.zeros(robot.nq, dtype=bool)
        self.wheel_torque = np.zeros(2, dtype=bool)

    def advance(self, dt: float) -> None:
        alpha = 1.0 - math.exp(-dt / self.tau)
        step = np.clip((self.goal - self.q) * alpha, -self.max_speed * dt, self.max_speed * dt)
        step[~self.torque] = 0.0
        self.q += step
        self.dq = step / dt if dt > 0 else np.zeros_like(step)
        goal = np.where(self.wheel_torque, self.wheel_goal, 0.0)
        self.wheel_speed += (goal - self.wheel_speed) * alpha
        self.wheel_angle += self.wheel_speed * dt

    def command(self, goal: np.ndarray, wheel_goal: np.ndarray) -> None:
        self.goal[:] = goal
        self.wheel_goal[:] = wheel_goal

    def set_torque(self, q_index: int, wheel: int, on: bool) -> None:
        if wheel >= 0:
            self.wheel_torque[wheel] = on
        else:
            self.torque[q_index] = on


class MujocoPlant:
    """The MuJoCo simulation of the robot (and of a scene's ``obstacles`` and ``objects``, as ``MujocoBackend``
    takes them) as the servos' physics; wheel angles follow the simulated base."""

    def __init__(self, robot: RobotModel, obstacles: Iterable[Any] = (), objects: Iterable[Any] = ()) -> None:
        self.sim = MujocoBackend(robot, obstacles=obstacles, objects=objects)
        self.sim.connect()
        self.robot = robot
        self.t = 0.0
        self.goal = robot.q_home.copy()
        self.wheel_goal = np.zeros(2)
        self.wheel_angle = np.zeros(2)
        self.wheel_torque = np.zeros(2, dtype=bool)
        self._read()

    def _read(self) -> None:
        state = self.sim.read_state()
        self.q, self.dq = state.q, state.dq
        self.wheel_speed = wheel_speeds(state.base_twist[0], state.base_twist[1], self.robot.description.base)

    def advance(self, dt: float) -> None:
        before = self.q[self.sim.base_index].copy()
        self.t += dt
        self.sim.advance(self.t)
        self._read()
        after = self.q[self.sim.base_index]
        # Wheel rotation that rolls the base from `before` to `after` (the inverse of the odometry).
        turn = after[2] - before[2]
        heading = before[2] + 0.5 * turn
        distance = to_forward(heading, after[0] - before[0], after[1] - before[1])
        base = self.robot.description.base
        half = 0.5 * base.track_width * turn
        self.wheel_angle += np.array([distance - half, distance + half]) / base.wheel_radius

    def command(self, goal: np.ndarray, wheel_goal: np.ndarray) -> None:
        self.goal[:] = goal
        self.wheel_goal[:] = wheel_goal
        self.sim.send(Command(t=self.t, q=self.goal, dq=np.zeros_like(goal), wheel_speeds=wheel_goal.copy()))

    def set_torque(self, q_index: int, wheel: int, on: bool) -> None:
        if wheel >= 0:
            self.wheel_torque[wheel] = on
            self.sim.set_torque(bool(self.wheel_torque.all()), ["base_x", "base_y", "base_yaw"])
        else:
            self.sim.set_torque(on, [self.robot.joint_names[q_index]])


# -- the chain -----------------------------------------------------------------------------------------


@dataclass
class Faults:
    """Probabilities per reply (0..1) and the delay (s) of a delayed reply; ``seed`` makes runs repeatable."""

    drop: float = 0.0
    corrupt_crc: float = 0.0
    delay: float = 0.0
    delay_s: float = 0.0
    seed: int = 0


class Servo:
    """One emulated servo: its control table and its place in the plant."""

    def __init__(self, spec: ServoMap, wheel: int) -> None:
        self.spec = spec
        self.wheel = wheel  # 0 left, 1 right, -1 a joint servo
        self.table = bytearray(256)
        self.put(MODEL_NUMBER, 2, XM430_W350)
        self.put(FIRMWARE, 1, 46)
        self.put(ID, 1, spec.id)
        self.put(BAUD, 1, 3)
        self.put(OPERATING_MODE, 1, 1 if wheel >= 0 else 3)
        self.put(PRESENT_TEMPERATURE, 1, 32)

    def put(self, address: int, size: int, value: int) -> None:
        self.table[address: address + size] = int(value).to_bytes(size, "little", signed=value < 0)

    def get(self, address: int, size: int, signed: bool = True) -> int:
        return int.from_bytes(self.table[address: address + size], "little", signed=signed)

    @property
    def error_byte(self) -> int:
        return ALERT if self.table[HARDWARE_ERROR] else 0


class ServoEmulator:
    """The chain of servos of ``hardware`` on a pty; see the module docstring.

    Args:
        hardware: the hardware file (or its config) listing the servo IDs.
        plant: 'mujoco' or 'first_order'.
        lockstep: plant time per sync read of present position (s), or None to follow the wall clock.
        faults: reply faults to inject.
        obstacles, objects: the scene of the 'mujoco' plant (see ``MujocoBackend``).
    """

    def __init__(self, hardware: HardwareConfig | str | Path | None = None, robot: RobotModel | None = None,
                 plant: str = "first_order", lockstep: float | None = None, faults: Faults | None = None,
                 obstacles: Iterable[Any] = (), objects: Iterable[Any] = ()) -> None:
        self.robot = robot or RobotModel("humanoid15")
        if not isinstance(hardware, HardwareConfig):
            hardware = HardwareConfig.load(hardware or self.robot.description.directory / "hardware.toml",
                                           self.robot)
        self.hardware = hardware
        self.servos = {s.id: Servo(s, -1) for s in hardware.joints}
        self.servos.update({s.id: Servo(s, side) for side, s in enumerate(hardware.wheels)})
        obstacles, objects = list(obstacles), list(objects)
        if plant == "mujoco":
            self.plant: MujocoPlant | FirstOrderPlant = MujocoPlant(self.robot, obstacles, objects)
        elif plant == "first_order":
            if obstacles or objects:
                raise ValueError("obstacles and objects need plant = 'mujoco' (a first-order plant has no scene)")
            self.plant = FirstOrderPlant(self.robot)
        else:
            raise ValueError(f"plant = {plant!r}: expected 'mujoco' or 'first_order'")
        self.lockstep = lockstep
        self.faults = faults or Faults()
        self._random = random.Random(self.faults.seed)
        self.counts = {"packets": 0, "bad_crc_in": 0, "dropped": 0, "corrupted": 0, "delayed": 0}
        self._commanded = False  # a goal sync write arrived since the last position read
        self._heard = time.monotonic()  # the last valid instruction packet (the bus watchdog's reference)
        self.watchdog_trips: dict[int, float] = {}
        self._clock = time.monotonic()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._master = -1
        self._slave = -1
        self.port = ""
        self._refresh()

    # -- lifecycle -----------------------------------------------------------------------------------

    def start(self) -> str:
        """Open the pty pair and serve it in a thread; returns the slave path for the client."""
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo, no line discipline: bytes pass unchanged
        self.port = os.ttyname(self._slave)
        self._thread = threading.Thread(target=self.serve, name="servo-emulator", daemon=True)
        self._thread.start()
        return self.port

    def stop(self) -> None:
        """Stop serving and close both ends of the pty."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        for fd in (self._master, self._slave):
            if fd >= 0:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._master = self._slave = -1

    def __enter__(self) -> ServoEmulator:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @contextmanager
    def plant_backend(self) -> Iterator[MujocoBackend]:
        """The 'mujoco' plant's ``MujocoBackend``, for the block of a ``with`` during which the serving thread
        waits (the plant does not step): ``with emulator.plant_backend() as sim: sim.attach("cup", "left")``."""
        if not isinstance(self.plant, MujocoPlant):
            raise ValueError("plant_backend: the plant is 'first_order', not 'mujoco'")
        with self._lock:
            yield self.plant.sim

    # -- faults --------------------------------------------------------------------------------------

    def vanish(self) -> None:
        """The port disappears (a USB adapter unplugged): both pty ends are closed under the client."""
        self.stop()

    def inject_overload(self, joint: str) -> None:
        """The servo of ``joint`` reports an overload error and, like a real one, turns its torque off."""
        with self._lock:
            servo = next(s for s in self.servos.values() if s.spec.name == joint)
            servo.put(HARDWARE_ERROR, 1, OVERLOAD)
            self._torque(servo, 0)

    # -- serving -------------------------------------------------------------------------------------

    def serve(self) -> None:
        """Answer packets until ``stop`` (runs in the emulator's thread)."""
        buffer = bytearray()
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self._master], [], [], 0.005)  # the watchdog's resolution
                if ready:
                    buffer += os.read(self._master, 4096)
            except (OSError, ValueError):
                return  # the pty is closed
            with self._lock:
                self._check_watchdog()
                if not ready and self.lockstep is None:
                    self._tick()  # the servos keep moving while the host is silent
            while (found := parse(buffer)) is not None:
                replies = self.handle(*found)
                if replies:
                    self._reply(replies)

    def _reply(self, replies: list[bytes]) -> None:
        f, rnd = self.faults, self._random
        if f.drop and rnd.random() < f.drop:
            self.counts["dropped"] += 1
            return
        if f.corrupt_crc and rnd.random() < f.corrupt_crc:
            self.counts["corrupted"] += 1
            i = rnd.randrange(len(replies))
            replies[i] = replies[i][:-1] + bytes([replies[i][-1] ^ 0x5A])
        if f.delay and rnd.random() < f.delay:
            self.counts["delayed"] += 1
            time.sleep(f.delay_s)
        try:
            os.write(self._master, b"".join(replies))
        except OSError:
            pass  # closed while answering

    def handle(self, dxl_id: int, instruction: int, params: bytes, crc_ok: bool) -> list[bytes]:
        """Status packets answering one instruction packet (empty: no reply is due)."""
        self.counts["packets"] += 1
        with self._lock:
            if not crc_ok:
                self.counts["bad_crc_in"] += 1
                servo = self.servos.get(dxl_id)
                return [self._status(servo, b"", ERR_CRC)] if servo else []
            self._check_watchdog()  # a packet after the timeout comes too late to keep the servos going
            self._heard = time.monotonic()
            if instruction == SYNC_WRITE:
                self._sync_write(params)
                return []
            if instruction == SYNC_READ:
                return self._sync_read(params)
            targets = list(self.servos.values()) if dxl_id == BROADCAST else [self.servos.get(dxl_id)]
            replies = []
            for servo in (s for s in targets if s is not None):
                reply = self._single(servo, instruction, params)
                if dxl_id != BROADCAST:
                    replies.append(reply)
            return replies

    def _single(self, servo: Servo, instruction: int, params: bytes) -> bytes:
        if instruction == PING:
            return self._status(servo, servo.get(MODEL_NUMBER, 2).to_bytes(2, "little") + bytes([46]))
        if instruction == READ and len(params) == 4:
            address, size = int.from_bytes(params[:2], "little"), int.from_bytes(params[2:], "little")
            return self._status(servo, bytes(servo.table[address: address + size]))
        if instruction == WRITE and len(params) > 2:
            error = self._write(servo, int.from_bytes(params[:2], "little"), params[2:])
            return self._status(servo, b"", error)
        return self._status(servo, b"", ERR_INSTRUCTION)

    def _sync_read(self, params: bytes) -> list[bytes]:
        address, size = int.from_bytes(params[:2], "little"), int.from_bytes(params[2:4], "little")
        if address <= PRESENT_POSITION < address + size:
            self._tick()
        return [self._status(self.servos[i], bytes(self.servos[i].table[address: address + size]))
                for i in params[4:] if i in self.servos]

    def _sync_write(self, params: bytes) -> None:
        address, size = int.from_bytes(params[:2], "little"), int.from_bytes(params[2:4], "little")
        for i in range(4, len(params) - size + 1, size + 1):
            servo = self.servos.get(params[i])
            if servo is not None:
                self._write(servo, address, params[i + 1: i + 1 + size])
        self._commanded |= address in (GOAL_POSITION, GOAL_VELOCITY)

    def _write(self, servo: Servo, address: int, data: bytes) -> int:
        torque_on = servo.table[TORQUE_ENABLE]
        if address < EEPROM_END and torque_on:
            return ERR_ACCESS
        if address == TORQUE_ENABLE:
            if data[0] and servo.table[HARDWARE_ERROR]:
                return ERR_ACCESS  # a faulted servo keeps torque off until rebooted
            self._torque(servo, data[0])
            return 0
        if address in (GOAL_VELOCITY, GOAL_POSITION) and servo.table[BUS_WATCHDOG] == WATCHDOG_EXPIRED:
            return ERR_DATA_RANGE  # goals are read-only until the watchdog is cleared
        if address == BUS_WATCHDOG and not (data[0] == 0 or 1 <= data[0] <= 127):
            return ERR_DATA_RANGE
        servo.table[address: address + len(data)] = data
        if address in (GOAL_POSITION, GOAL_VELOCITY):
            self._command()
        return 0

    def _check_watchdog(self) -> None:
        """Stop every torque-on servo whose bus watchdog has expired (see the module docstring)."""
        silent = time.monotonic() - self._heard
        stopped = False
        for servo in self.servos.values():
            units = servo.table[BUS_WATCHDOG]
            if servo.table[TORQUE_ENABLE] and 1 <= units <= 127 and silent > units * WATCHDOG_UNIT:
                servo.table[BUS_WATCHDOG] = WATCHDOG_EXPIRED
                if servo.wheel >= 0:
                    servo.put(GOAL_VELOCITY, 4, 0)
                else:
                    servo.put(GOAL_POSITION, 4, servo.get(PRESENT_POSITION, 4))
                self.watchdog_trips[servo.spec.id] = time.monotonic()
                stopped = True
        if stopped:
            self._command()

    def _torque(self, servo: Servo, on: int) -> None:
        servo.table[TORQUE_ENABLE] = 1 if on else 0
        self.plant.set_torque(servo.spec.q_index, servo.wheel, bool(on))

    def _command(self) -> None:
        goal = self.plant.goal.copy()
        wheel_goal = np.zeros(2)
        unit = self.hardware.velocity_unit
        for servo in self.servos.values():
            spec = servo.spec
            if servo.wheel >= 0:
                wheel_goal[servo.wheel] = spec.direction * servo.get(GOAL_VELOCITY, 4) * unit
            else:
                goal[spec.q_index] = spec.from_ticks(servo.get(GOAL_POSITION, 4))
        self.plant.command(goal, wheel_goal)

    def _tick(self) -> None:
        """Advance the plant for a position read (lock-step) or to the wall clock, then refresh the tables."""
        if self.lockstep is not None:
            dt = self.lockstep if self._commanded else 0.0
        else:
            now = time.monotonic()
            dt, self._clock = now - self._clock, now
        self._commanded = False
        if dt > 0:
            self.plant.advance(dt)
        self._refresh()

    def _refresh(self) -> None:
        unit = self.hardware.velocity_unit
        for servo in self.servos.values():
            spec = servo.spec
            if servo.wheel >= 0:
                angle, speed = self.plant.wheel_angle[servo.wheel], self.plant.wheel_speed[servo.wheel]
            else:
                angle, speed = self.plant.q[spec.q_index], self.plant.dq[spec.q_index]
            servo.put(PRESENT_POSITION, 4, spec.to_ticks(angle))
            servo.put(PRESENT_VELOCITY, 4, round(spec.direction * speed / unit))

    def _status(self, servo: Servo, data: bytes, error: int = 0) -> bytes:
        return packet(servo.spec.id, STATUS, bytes([error | servo.error_byte]) + data)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--hardware", type=Path, default=None, help="hardware.toml (default: humanoid15's)")
    parser.add_argument("--plant", choices=["first_order", "mujoco"], default="first_order")
    parser.add_argument("--lockstep", type=float, default=None, help="plant seconds per position read")
    parser.add_argument("--drop", type=float, default=0.0, help="probability of dropping a reply")
    parser.add_argument("--corrupt-crc", type=float, default=0.0, help="probability of a bad reply CRC")
    args = parser.parse_args(argv)
    emulator = ServoEmulator(args.hardware, plant=args.plant, lockstep=args.lockstep,
                             faults=Faults(drop=args.drop, corrupt_crc=args.corrupt_crc))
    print(emulator.start(), flush=True)
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        emulator.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
