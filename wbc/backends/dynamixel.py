"""Dynamixel Protocol 2.0 backend (``dynamixel-sdk``): X-series servos on one serial chain.

Per tick: one group sync read of present velocity and position (addresses 128..135) of every servo, one
group sync write of goal positions (116) of the joint servos and one of goal velocities (104) of the two
wheel servos; every ``error_poll_period`` ticks a group sync read of hardware error status (70). Joint
servos run in position mode (operating mode 3), wheel servos in velocity mode (1).

Units and order as in ``wbc.backends.backend``; the servo mapping is in ``hardware.toml`` (``HardwareConfig``).
Joint targets outside the hardware limits are clamped (and counted) before they are converted to ticks.

Base pose: servos cannot measure it, so it is wheel odometry, integrated from the change of the two wheel
servos' (multi-turn) present positions between readings: ``d = r (Δθ_l + Δθ_r) / 2``, ``Δψ = r (Δθ_r - Δθ_l)
/ b``, ``x += d cos(ψ + Δψ/2)``, ``y += d sin(ψ + Δψ/2)``, starting from (0, 0, 0) at ``connect``. It drifts
with wheel slip like any odometry. The base twist is computed from the present wheel velocities.

A failed transaction (timeout, CRC error) is counted in ``Health.comm_errors`` and the reading is the last
good one marked ``stale``; a port that fails at the OS level raises ``LinkError``. Every SDK call is guarded:
an exception the SDK raises itself (dynamixel-sdk 4.1 raises ``IndexError`` from ``GroupSyncRead.getData``
when a reply later than its timeout is taken for the reply to the next, shorter or longer, request) is a
failed transaction like a timeout, never a raw exception.

Bus watchdog (X series address 98, ``hardware.toml`` ``bus_watchdog_ms``): ``connect`` clears it (a Bus
Watchdog Error left by a host that died makes the goals read-only), ``enable`` arms it before torque on, so a
servo that hears no instruction packet for that long stops by itself: wheels to zero speed, joints hold.
Every other error poll reads it back; an expired watchdog (-1) is a health fault. ``close`` clears it only
when torque is known to be off (an acknowledged ``disable``); with torque left on it stays armed, so the
servos stop when the host stops talking.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import dynamixel_sdk as sdk
import numpy as np

from wbc.backends.backend import Backend
from wbc.backends.hardware import BUS_WATCHDOG_UNIT_MS, HardwareConfig, ServoMap, reply_timeout_ms
from wbc.differential_drive import to_world, twist_from_wheel_speeds
from wbc.errors import InputError, LinkError
from wbc.robot import RobotModel
from wbc.state import Command, Health, RobotState

# Control table of the X series (Protocol 2.0), addresses and sizes in bytes.
ACK_ATTEMPTS = 3
ADDR_OPERATING_MODE = 11
ADDR_TORQUE_ENABLE = 64
ADDR_HARDWARE_ERROR = 70
ADDR_BUS_WATCHDOG = 98  # 1 byte, signed: 0 off, 1..127 units of 20 ms, -1 expired
ADDR_GOAL_VELOCITY = 104
ADDR_GOAL_POSITION = 116
ADDR_PRESENT_VELOCITY = 128  # 4 bytes, followed by present position at 132 (4 bytes)
ADDR_PRESENT_POSITION = 132
MODE_VELOCITY = 1
MODE_POSITION = 3

T = TypeVar("T")

try:
    from termios import error as _TermiosError  # pyserial lets it through when the device vanishes
except ImportError:  # pragma: no cover - not POSIX
    _TermiosError = OSError
PORT_ERRORS = (OSError, _TermiosError)


def _int32(value: int) -> int:
    return value - (1 << 32) if value >= 1 << 31 else value


def _le32(value: int) -> list[int]:
    return list(int(value).to_bytes(4, "little", signed=True))


class _Port(sdk.PortHandler):
    """The SDK's port with the reply timeout built from the adapter's latency timer of hardware.toml: the SDK
    hard-codes 16 ms (an FTDI adapter's default), but adapters set to 1 ms, or a slow emulated bus, differ."""

    def __init__(self, port_name: str, latency_timer_ms: float) -> None:
        super().__init__(port_name)
        self.latency_timer_ms = latency_timer_ms

    def setPacketTimeout(self, packet_length: int) -> None:
        self.packet_start_time = self.getCurrentTime()
        self.packet_timeout = self.tx_time_per_byte * packet_length + reply_timeout_ms(self.latency_timer_ms)


class DynamixelBackend(Backend):
    """The robot on a Dynamixel bus.

    Args:
        robot: a ``RobotModel`` or a robot name / folder.
        hardware: a ``HardwareConfig`` or the path of a hardware file (default: the robot folder's
            ``hardware.toml``).
        port: serial device, overriding the hardware file's ``port``.
        lead: (nq,) s, or None. Each joint's goal position leads the command by lead·q̇*, the command's velocity
            (the servo's position loop lags a moving goal by about its kv/kp; ``wbc.backends.mujoco_sim.
            robot_servo_lead`` gives the MJCF's servo model), clamped to the servo's range. None: positions only.
    """

    def __init__(self, robot: RobotModel | str = "humanoid15", hardware: HardwareConfig | str | Path | None = None,
                 port: str | None = None, lead: np.ndarray | None = None) -> None:
        robot = robot if isinstance(robot, RobotModel) else RobotModel(robot)
        if not isinstance(hardware, HardwareConfig):
            hardware = HardwareConfig.load(hardware or robot.description.directory / "hardware.toml", robot)
        q_min = np.full(robot.nq, -math.inf)
        q_max = np.full(robot.nq, math.inf)
        for servo in hardware.joints:
            q_min[servo.q_index], q_max[servo.q_index] = servo.min, servo.max
        super().__init__(robot, q_min, q_max)
        self.lead = None if lead is None else np.asarray(lead, dtype=float)
        if self.lead is not None and (self.lead.shape != (robot.nq,) or not np.all(np.isfinite(self.lead))):
            raise InputError(f"lead: shape {self.lead.shape}, expected ({robot.nq},) finite seconds")
        self.hardware = hardware
        self.port_name = port or hardware.port
        self._port: sdk.PortHandler | None = None
        self._packets = sdk.PacketHandler(2.0)
        self.comm_errors = 0
        self.servo_errors: dict[str, int] = {}
        self._reads = 0
        self._polls = 0
        self._last: RobotState | None = None
        self.sdk_exceptions = 0  # exceptions the SDK raised itself, each counted as a failed transaction
        self._sdk_error = ""
        self.watchdog_expired: list[str] = []
        self._torque_off_confirmed = False

    # -- lifecycle -----------------------------------------------------------------------------------

    def connect(self) -> None:
        """Open the port, ping every servo, torque off, set operating modes, read the first state."""
        port = _Port(self.port_name, self.hardware.latency_timer_ms)
        try:
            opened = port.openPort() and port.setBaudRate(self.hardware.baud_rate)
        except OSError as exc:
            raise LinkError(f"port {self.port_name!r}: cannot open: {exc}") from exc
        if not opened:
            raise LinkError(f"port {self.port_name!r}: cannot open at baud_rate {self.hardware.baud_rate}")
        self._port = port
        try:
            for servo in self.hardware.servos:
                _, result, _ = self._acknowledged(lambda s=servo: self._packets.ping(port, s.id), size=3)
                if result != sdk.COMM_SUCCESS:
                    raise LinkError(f"port {self.port_name!r}: servo id {servo.id} ({servo.name}) does not answer "
                                    f"ping: {self._packets.getTxRxResult(result)}")
            self._write_all(ADDR_TORQUE_ENABLE, 0)  # operating mode is writable with torque off only
            self._torque_off_confirmed = True
            self._write_all(ADDR_BUS_WATCHDOG, 0)  # clears an expired watchdog: goals are read-only until then
            for servo in self.hardware.servos:
                mode = MODE_VELOCITY if servo.q_index < 0 else MODE_POSITION
                self._write1(servo, ADDR_OPERATING_MODE, mode)
        except LinkError:
            self.close()
            raise
        self._read_group = sdk.GroupSyncRead(port, self._packets, ADDR_PRESENT_VELOCITY, 8)
        self._error_group = sdk.GroupSyncRead(port, self._packets, ADDR_HARDWARE_ERROR, 1)
        self._watchdog_group = sdk.GroupSyncRead(port, self._packets, ADDR_BUS_WATCHDOG, 1)
        for servo in self.hardware.servos:
            self._read_group.addParam(servo.id)
            self._error_group.addParam(servo.id)
            self._watchdog_group.addParam(servo.id)
        self._goal_positions = sdk.GroupSyncWrite(port, self._packets, ADDR_GOAL_POSITION, 4)
        self._goal_velocities = sdk.GroupSyncWrite(port, self._packets, ADDR_GOAL_VELOCITY, 4)
        for servo in self.hardware.joints:
            self._goal_positions.addParam(servo.id, _le32(servo.zero_offset))
        for servo in self.hardware.wheels:
            self._goal_velocities.addParam(servo.id, _le32(0))
        self.comm_errors, self._reads, self._polls, self.servo_errors = 0, 0, 0, {}
        self.sdk_exceptions, self.watchdog_expired = 0, []
        self._wheel_ticks: np.ndarray | None = None
        self._pose = np.zeros(3)
        state = self.read_state()
        if state.health.stale:
            self.close()
            raise LinkError(f"port {self.port_name!r}: first sync read failed: {state.health.message}")

    def close(self) -> None:
        """Clear the bus watchdog if torque is known to be off (see the module docstring), close the port."""
        if self._port is not None:
            if self._torque_off_confirmed and self.hardware.bus_watchdog_ms:
                try:
                    self._write_all(ADDR_BUS_WATCHDOG, 0)
                except LinkError:
                    pass  # best effort: a servo that did not hear it keeps a watchdog that cannot move it
            port, self._port = self._port, None
            try:
                port.closePort()
            except Exception:  # the device is gone already; close must not raise after a failure
                pass

    # -- one tick ------------------------------------------------------------------------------------

    def read_state(self) -> RobotState:
        port = self._require()
        poll = self._reads % self.hardware.error_poll_period == 0
        self._reads += 1
        result = self._guard(self._read_group.txRxPacket, sdk.COMM_RX_CORRUPT)
        if result != sdk.COMM_SUCCESS:
            return self._stale(self._sdk_error or self._packets.getTxRxResult(result))
        q = np.zeros(self.nq)
        dq = np.zeros(self.nq)
        unit = self.hardware.velocity_unit
        try:
            for servo in self.hardware.joints:
                ticks, velocity = self._present(servo)
                q[servo.q_index] = servo.from_ticks(ticks)
                dq[servo.q_index] = servo.direction * velocity * unit
            wheels = [self._present(w) for w in self.hardware.wheels]
        except Exception as exc:  # a reply taken for another request's (see the module docstring)
            self.sdk_exceptions += 1
            return self._stale(f"sync read reply unusable: {type(exc).__name__}: {exc}")
        wheel_ticks = np.array([ticks for ticks, _ in wheels])
        wheel_speeds = np.array([w.direction * velocity * unit
                                 for w, (_, velocity) in zip(self.hardware.wheels, wheels, strict=True)])
        self._integrate_odometry(wheel_ticks)
        twist = twist_from_wheel_speeds(wheel_speeds, self.robot.description.base)
        yaw = self._pose[2]
        q[self.base_index] = self._pose
        dq[self.base_index] = (*to_world(yaw, twist[0]), twist[1])
        if poll:
            self._poll_errors(port)
        faults = {name: bits for name, bits in self.servo_errors.items() if bits}
        problems = [f"servo hardware error {faults}"] if faults else []
        if self.watchdog_expired:
            problems.append(f"bus watchdog expired (goals ignored) on {self.watchdog_expired}")
        health = Health(ok=not problems, comm_errors=self.comm_errors, servo_errors=dict(self.servo_errors),
                        message="; ".join(problems))
        self._last = RobotState(t=self._t, q=q, dq=dq, base_twist=twist, health=health)
        return self._last

    def send(self, command: Command) -> None:
        self._require()
        q, wheels = self.clamp(command)
        dq = np.asarray(command.dq, dtype=float)
        if self.lead is not None and dq.shape == q.shape and np.all(np.isfinite(dq)):
            q = np.clip(q + self.lead * dq, self.q_min, self.q_max)
        for servo in self.hardware.joints:
            self._goal_positions.changeParam(servo.id, _le32(servo.to_ticks(q[servo.q_index])))
        unit = self.hardware.velocity_unit
        for servo, speed in zip(self.hardware.wheels, wheels, strict=True):
            self._goal_velocities.changeParam(servo.id, _le32(round(servo.direction * speed / unit)))
        for group in (self._goal_positions, self._goal_velocities):
            if self._guard(group.txPacket, sdk.COMM_TX_FAIL) != sdk.COMM_SUCCESS:
                self.comm_errors += 1

    # -- torque --------------------------------------------------------------------------------------

    def enable(self) -> None:
        """Goals at the present positions (wheels stopped), then torque on, servo by servo.

        The goals are acknowledged single writes, so no servo turns its torque on towards a stale goal.
        """
        state = self.read_state()
        if state.health.stale:
            raise LinkError(f"port {self.port_name!r}: cannot read the state to enable torque")
        q, _ = self.clamp(Command(t=state.t, q=state.q, dq=np.zeros(self.nq)))
        for servo in self.hardware.joints:
            self._write4(servo, ADDR_GOAL_POSITION, servo.to_ticks(q[servo.q_index]))
        for servo in self.hardware.wheels:
            self._write4(servo, ADDR_GOAL_VELOCITY, 0)
        self._write_all(ADDR_BUS_WATCHDOG, self.hardware.bus_watchdog_ms // BUS_WATCHDOG_UNIT_MS)
        self._torque_off_confirmed = False  # from the first torque-on write on, some servo may be on
        self._write_all(ADDR_TORQUE_ENABLE, 1)

    def disable(self) -> None:
        self._write_all(ADDR_TORQUE_ENABLE, 0)
        self._torque_off_confirmed = True

    def emergency_stop(self) -> None:
        """Broadcast torque off (no replies to wait for); ignores a dead port, never raises."""
        if self._port is None:
            return
        try:
            self._packets.write1ByteTxOnly(self._port, sdk.BROADCAST_ID, ADDR_TORQUE_ENABLE, 0)
        except Exception:
            pass  # nothing more can be done over a dead link; the bus watchdog stays armed

    def diagnostics(self) -> dict[str, object]:
        return {**super().diagnostics(), "comm_errors": self.comm_errors, "sdk_exceptions": self.sdk_exceptions}

    # -- internals -----------------------------------------------------------------------------------

    def _require(self) -> sdk.PortHandler:
        if self._port is None:
            raise LinkError(f"port {self.port_name!r}: not connected (call connect())")
        return self._port

    def _present(self, servo: ServoMap) -> tuple[int, int]:
        """Present (position ticks, velocity units) of ``servo`` from the last sync read."""
        data = self._read_group.data_dict[servo.id]
        if len(data) != 8:  # the SDK reads another request's reply of another length without complaint
            raise IndexError(f"servo id {servo.id} ({servo.name}): {len(data)} bytes of data, expected 8")
        return (_int32(self._read_group.getData(servo.id, ADDR_PRESENT_POSITION, 4)),
                _int32(self._read_group.getData(servo.id, ADDR_PRESENT_VELOCITY, 4)))

    def _guard(self, transaction: Callable[[], T], failed: T) -> T:
        """Run an SDK transaction. An OS-level port failure (device gone) becomes a ``LinkError``; any other
        exception the SDK raises is a failed transaction: ``failed`` is returned and ``_sdk_error`` says why."""
        self._sdk_error = ""
        try:
            return transaction()
        except PORT_ERRORS as exc:
            raise LinkError(f"port {self.port_name!r}: lost: {exc}") from exc
        except Exception as exc:
            self.sdk_exceptions += 1
            self._sdk_error = f"SDK raised {type(exc).__name__}: {exc}"
            return failed

    def _acknowledged(self, transaction: Callable[[], tuple], size: int = 2) -> tuple:
        """An idempotent transaction (ping, register write; its reply has ``size`` values ending in result and
        error) retried up to ``ACK_ATTEMPTS`` times: a single lost or corrupted status packet must not abort a
        connect or a torque change (cyclic sync reads are not retried; the loop's watchdog handles those)."""
        failed = (0,) * (size - 2) + (sdk.COMM_RX_CORRUPT, 0)
        for _ in range(ACK_ATTEMPTS - 1):
            reply = self._guard(transaction, failed)
            if reply[-2] == sdk.COMM_SUCCESS:
                return reply
        return self._guard(transaction, failed)

    def _write1(self, servo: ServoMap, address: int, value: int) -> None:
        port = self._require()
        self._check_write(servo, address, value,
                          *self._acknowledged(lambda: self._packets.write1ByteTxRx(port, servo.id, address, value)))

    def _write4(self, servo: ServoMap, address: int, value: int) -> None:
        port = self._require()
        raw = value & 0xFFFFFFFF  # the SDK takes the two's complement as an unsigned 32-bit number
        self._check_write(servo, address, value,
                          *self._acknowledged(lambda: self._packets.write4ByteTxRx(port, servo.id, address, raw)))

    def _check_write(self, servo: ServoMap, address: int, value: int, result: int, error: int) -> None:
        if result != sdk.COMM_SUCCESS or error & 0x7F:
            self.comm_errors += result != sdk.COMM_SUCCESS
            text = (self._sdk_error or self._packets.getTxRxResult(result) if result != sdk.COMM_SUCCESS
                    else self._packets.getRxPacketError(error))
            raise LinkError(f"port {self.port_name!r}: write of address {address} = {value} to servo id {servo.id} "
                            f"({servo.name}) failed: {text}")

    def _write_all(self, address: int, value: int) -> None:
        for servo in self.hardware.servos:
            self._write1(servo, address, value)

    def _poll_errors(self, port: sdk.PortHandler) -> None:
        """Hardware error status at every poll; the bus watchdog (when armed) at every other poll."""
        self._polls += 1
        errors = self._poll(self._error_group, ADDR_HARDWARE_ERROR)
        if errors is not None:
            self.servo_errors.update(errors)
        if self.hardware.bus_watchdog_ms and self._polls % 2 == 0:
            watchdog = self._poll(self._watchdog_group, ADDR_BUS_WATCHDOG)
            if watchdog is not None:
                self.watchdog_expired = [name for name, value in watchdog.items() if value == 0xFF]  # -1: expired

    def _poll(self, group: sdk.GroupSyncRead, address: int) -> dict[str, int] | None:
        """One byte of every servo by name, or None (counted) when the read failed: positions were fresh, the
        status is read again at a later poll."""
        if self._guard(group.txRxPacket, sdk.COMM_RX_CORRUPT) == sdk.COMM_SUCCESS:
            try:
                if all(len(group.data_dict[servo.id]) == 1 for servo in self.hardware.servos):
                    return {servo.name: group.getData(servo.id, address, 1) for servo in self.hardware.servos}
            except Exception:  # a reply taken for another request's
                self.sdk_exceptions += 1
        self.comm_errors += 1
        return None

    def _stale(self, why: str) -> RobotState:
        self.comm_errors += 1
        last = self._last
        q = np.full(self.nq, np.nan) if last is None else last.q
        dq = np.zeros(self.nq) if last is None else last.dq
        twist = np.zeros(2) if last is None else last.base_twist
        health = Health(ok=False, stale=True, comm_errors=self.comm_errors, servo_errors=dict(self.servo_errors),
                        message=why)
        return RobotState(t=self._t, q=q.copy(), dq=dq.copy(), base_twist=twist.copy(), health=health)

    def _integrate_odometry(self, wheel_ticks: np.ndarray) -> None:
        if self._wheel_ticks is None:
            self._wheel_ticks = wheel_ticks
            return
        left, right = self.hardware.wheels
        delta = np.array([left.direction * (wheel_ticks[0] - self._wheel_ticks[0]) / left.ticks_per_radian,
                          right.direction * (wheel_ticks[1] - self._wheel_ticks[1]) / right.ticks_per_radian])
        self._wheel_ticks = wheel_ticks
        base = self.robot.description.base
        distance = base.wheel_radius * delta.mean()
        turn = base.wheel_radius * (delta[1] - delta[0]) / base.track_width
        heading = self._pose[2] + 0.5 * turn
        self._pose += (*to_world(heading, distance), turn)
