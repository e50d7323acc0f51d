"""Dynamixel backend over a real pty through dynamixel-sdk, against wbc/backends/emulator.py."""

from __future__ import annotations

import copy
import dataclasses
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

import dynamixel_sdk as sdk
import numpy as np
import pytest

from tests.backends.test_mujoco_objects import CUP, TABLE, drift, pose_in_hand, smooth
from tests.backends.trajectory import TrajectoryController
from wbc.backends.dynamixel import ADDR_GOAL_POSITION, ADDR_GOAL_VELOCITY, ADDR_TORQUE_ENABLE, DynamixelBackend
from wbc.backends.emulator import (
    BUS_WATCHDOG,
    PING,
    WATCHDOG_EXPIRED,
    Faults,
    ServoEmulator,
    crc16,
    packet,
    parse,
    stuff,
    unstuff,
)
from wbc.backends.hardware import HardwareConfig
from wbc.backends.mujoco_sim import MujocoBackend
from wbc.errors import ConfigError, LinkError
from wbc.logs import read_log
from wbc.loop import LoopConfig, WatchdogConfig, run_loop
from wbc.robot import RobotModel
from wbc.state import Command

RATE = 100.0


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return RobotModel("humanoid15")


@pytest.fixture(scope="module")
def hardware_dict(robot) -> dict:
    return tomllib.loads((robot.description.directory / "hardware.toml").read_text())


def emulated_bus(robot) -> HardwareConfig:
    """hardware.toml with a 100 ms latency timer: the in-process emulator shares the GIL with the SDK's busy
    polling, so on a loaded machine a reply can take longer than the real 16 ms adapter's 34 ms timeout. The bus
    watchdog must exceed two of the longer reply timeouts (202 ms each)."""
    return dataclasses.replace(HardwareConfig.load(robot.description.directory / "hardware.toml", robot),
                               latency_timer_ms=100.0, bus_watchdog_ms=500)


@pytest.fixture
def emulator(robot):
    with ServoEmulator(robot=robot, plant="mujoco", lockstep=1.0 / RATE) as emu:
        yield emu


def run(backend, controller, path, duration=0.3, **watchdog):
    config = LoopConfig(rate_hz=RATE, duration=duration, realtime=False, log_path=path,
                        watchdog=WatchdogConfig(**watchdog))
    with backend:
        result = run_loop(backend, controller, config)
    return result, read_log(path)


# -- protocol ----------------------------------------------------------------------------------------


def test_packets_match_the_protocol_and_the_sdk():
    # Ping of ID 1, the worked example of the Protocol 2.0 specification.
    assert packet(1, PING, b"") == bytes.fromhex("FFFFFD00010300011 94E".replace(" ", ""))
    rng = random.Random(1)
    sdk_handler = sdk.PacketHandler(2.0)
    for _ in range(50):
        data = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 60)))
        assert crc16(data) == sdk_handler.updateCRC(0, list(data), len(data))
    body = b"\x03\xff\xff\xfd\x10\xff\xff\xfd"
    assert stuff(body) == b"\x03\xff\xff\xfd\xfd\x10\xff\xff\xfd\xfd"
    assert unstuff(stuff(body)) == body
    buffer = bytearray(b"\x00\x13" + packet(7, 0x03, b"\x74\x00\xff\xff\xfd\x00"))
    assert parse(buffer) == (7, 0x03, b"\x74\x00\xff\xff\xfd\x00", True) and not buffer


# -- the cross-check ---------------------------------------------------------------------------------


def test_same_scenario_in_simulation_and_over_the_serial_link(robot, emulator, tmp_path):
    serial = DynamixelBackend(robot, hardware=emulated_bus(robot), port=emulator.port)
    sim = MujocoBackend(robot)
    controller = TrajectoryController(serial)  # the hardware limits are the narrower ones
    result_sim, log_sim = run(sim, controller, tmp_path / "sim.mcap", duration=0.5)
    result_bus, log_bus = run(serial, controller, tmp_path / "bus.mcap", duration=0.5)
    assert result_sim.reason == result_bus.reason == "completed"
    assert len(log_sim.ticks) == len(log_bus.ticks) == 50
    q_sim = np.array([tick["state"]["q"] for tick in log_sim.ticks])
    q_bus = np.array([tick["state"]["q"] for tick in log_bus.ticks])
    joints = serial.joint_index
    tick = 1.0 / serial.hardware.joints[0].ticks_per_radian
    assert np.ptp(q_sim[:, joints], axis=0).min() > 50 * tick  # every joint moved
    assert np.abs(q_bus[:, joints] - q_sim[:, joints]).max() <= 2 * tick  # reading + goal quantisation
    base = robot.description.base
    speed_quantum = serial.hardware.velocity_unit * base.wheel_radius  # m/s per velocity unit at the wheel
    assert q_sim[-1, 0] > 0.05
    assert np.abs(q_bus[:, :2] - q_sim[:, :2]).max() <= speed_quantum * 0.5 + 2 * tick * base.wheel_radius
    assert np.abs(q_bus[:, 2] - q_sim[:, 2]).max() <= 4 * tick * base.wheel_radius / base.track_width + 0.01 * 0.5
    assert result_bus.stats.comm_errors == 0


# -- faults ------------------------------------------------------------------------------------------


def faults_from(emulator, k0, faults):
    def hook(k, state):
        if k == k0:
            emulator.faults = faults  # after connect: the connection itself must succeed
    return hook


def test_occasional_crc_errors_and_dropped_replies_are_ridden_through(robot, emulator, tmp_path):
    backend = DynamixelBackend(robot, hardware=emulated_bus(robot), port=emulator.port)
    hook = faults_from(emulator, 0, Faults(drop=0.05, corrupt_crc=0.1, seed=3))
    result, log = run(backend, TrajectoryController(backend, hook=hook), tmp_path / "run.mcap", duration=0.6)
    assert result.reason == "completed"
    injected = emulator.counts["dropped"] + emulator.counts["corrupted"]
    assert injected >= 5 and emulator.counts["dropped"] >= 1
    assert result.stats.comm_errors == injected == log.ticks[-1]["state"]["health"]["comm_errors"]
    assert [t["k"] for t in log.ticks] == list(range(60))
    assert any(t["state"]["health"]["stale"] for t in log.ticks)


def test_delayed_replies_within_the_timeout_are_not_errors(robot, emulator, tmp_path):
    backend = DynamixelBackend(robot, hardware=emulated_bus(robot), port=emulator.port)
    hook = faults_from(emulator, 0, Faults(delay=0.3, delay_s=0.005, seed=1))
    result, _ = run(backend, TrajectoryController(backend, hook=hook), tmp_path / "run.mcap", duration=0.2)
    assert result.reason == "completed" and emulator.counts["delayed"] > 0 and result.stats.comm_errors == 0


def test_persistent_drops_are_a_lost_link(robot, emulator, tmp_path):
    backend = DynamixelBackend(robot, hardware=emulated_bus(robot), port=emulator.port)
    hook = faults_from(emulator, 10, Faults(drop=1.0))
    result, log = run(backend, TrajectoryController(backend, hook=hook), tmp_path / "run.mcap", duration=1.0,
                      max_stale_ticks=3, brake_time=0.03)
    assert result.reason == "link_lost" and result.torque_disabled is True
    assert [t["k"] for t in log.ticks] == list(range(len(log.ticks)))
    assert log.ticks[14]["braking"] and not log.ticks[13]["braking"]  # ticks 11..13 stale, tolerated


def test_servo_overload_stops_the_robot_and_disables_torque(robot, emulator, tmp_path):
    backend = DynamixelBackend(robot, hardware=emulated_bus(robot), port=emulator.port)

    def overload(k, state):
        if k == 20:
            emulator.inject_overload("left_elbow_pitch")

    result, log = run(backend, TrajectoryController(backend, hook=overload), tmp_path / "run.mcap",
                      duration=1.0, brake_time=0.05)
    assert result.reason == "fault" and "left_elbow_pitch" in result.message and "32" in result.message
    assert all(servo.table[ADDR_TORQUE_ENABLE] == 0 for servo in emulator.servos.values())
    first = next(t["k"] for t in log.ticks if t["braking"])
    assert 20 < first <= 20 + backend.hardware.error_poll_period  # seen at the next error poll
    assert [t["k"] for t in log.ticks] == list(range(first + 6))  # braking: 0.05 s at 100 Hz + the last tick


def test_port_disappearing_cuts_the_run_and_keeps_the_log(robot, emulator, tmp_path):
    backend = DynamixelBackend(robot, hardware=emulated_bus(robot), port=emulator.port)

    def unplug(k, state):
        if k == 25:
            emulator.vanish()

    result, log = run(backend, TrajectoryController(backend, hook=unplug), tmp_path / "run.mcap", duration=1.0)
    assert result.reason == "link_lost" and "lost" in result.message and result.torque_disabled
    assert [t["k"] for t in log.ticks] == list(range(25))  # tick 25 died sending
    assert log.events[-1]["event"] == "link_lost" and not log.truncated


# -- limits, connection ------------------------------------------------------------------------------


def test_targets_outside_the_hardware_limits_are_clamped_never_sent(robot, emulator):
    with DynamixelBackend(robot, hardware=emulated_bus(robot), port=emulator.port) as backend:
        backend.enable()
        servo = backend.hardware.joints[1]  # hip_pitch
        q = robot.q_home.copy()
        q[servo.q_index] = 3.0
        backend.send(Command(t=0.0, q=q, dq=np.zeros_like(q)))
        backend.read_state()  # answered after the emulator has applied the (unanswered) sync write
        sent = emulator.servos[servo.id].get(ADDR_GOAL_POSITION, 4)
        assert sent == servo.to_ticks(servo.max) and backend.clamp_counts[servo.q_index] == 1
        assert backend.diagnostics()["clamped"] == 1


def test_connect_names_a_missing_servo_and_a_missing_port(robot, emulator, tmp_path):
    del emulator.servos[15]
    with pytest.raises(LinkError, match=r"id 15 \(left_wrist_pitch\)"):
        DynamixelBackend(robot, hardware=emulated_bus(robot), port=emulator.port).connect()
    with pytest.raises(LinkError, match="cannot open"):
        DynamixelBackend(robot, port=str(tmp_path / "ttyNONE")).connect()


# -- hardware files ----------------------------------------------------------------------------------


def edited(data, edit):
    data = copy.deepcopy(data)
    edit(data)
    return data


@pytest.mark.parametrize("edit, message", [
    (lambda d: d["joints"].update(elbow={**d["joints"]["hip_yaw"], "id": 40}), r"joints\.elbow: unknown joint"),
    (lambda d: d["joints"]["neck_pitch"].update(id=4), r"joints\.neck_pitch\.id: id 4 is already used by "
                                                       r"joints\.neck_yaw"),
    (lambda d: d["wheels"]["right"].update(id=1), r"wheels\.right\.id: id 1 is already used by joints\.hip_yaw"),
    (lambda d: d["joints"]["hip_roll"].pop("zero_offset"), r"missing field joints\.hip_roll\.zero_offset"),
    (lambda d: d["joints"].pop("neck_yaw"), r"joints: no entry for joint\(s\) \['neck_yaw'\]"),
    (lambda d: d["joints"].update(base_x=d["joints"]["hip_yaw"]), r"joints\.base_x: the base joints"),
    (lambda d: d["joints"]["hip_yaw"].update(direction=2), r"joints\.hip_yaw\.direction = 2: expected 1 or -1"),
    (lambda d: d["joints"]["hip_yaw"].update(max=2.0), r"joints\.hip_yaw: limits .* model's range"),
    (lambda d: d["joints"]["hip_yaw"].update(gain=3), r"joints\.hip_yaw: unknown field\(s\) \['gain'\]"),
    (lambda d: d.pop("baud_rate"), r"missing field baud_rate"),
    (lambda d: d.update(baud_rate=12345), r"baud_rate = 12345: expected a Dynamixel baud rate"),
    (lambda d: d["wheels"].pop("left"), r"missing field wheels\.left"),
    (lambda d: d.update(bus_watchdog_ms=30), r"bus_watchdog_ms = 30: expected 0 \(off\) or a multiple of 20 ms"),
    (lambda d: d.update(bus_watchdog_ms=2560), r"bus_watchdog_ms = 2560"),
    (lambda d: d.update(bus_watchdog_ms=60), r"bus_watchdog_ms = 60: must exceed two reply timeouts, 2 x 34 ms"),
    (lambda d: d.update(bus_watchdog_ms="1s"), r"bus_watchdog_ms = '1s'"),
])
def test_wrong_hardware_files_name_the_entry(robot, hardware_dict, edit, message):
    with pytest.raises(ConfigError, match=message):
        HardwareConfig.from_dict(edited(hardware_dict, edit), robot)


def test_shipped_hardware_file_covers_every_joint(robot):
    config = HardwareConfig.load(robot.description.directory / "hardware.toml", robot)
    assert [s.name for s in config.joints] == [n for n in robot.joint_names if not n.startswith("base_")]
    assert len({s.id for s in config.servos}) == 17
    for servo in config.joints:
        assert servo.from_ticks(servo.to_ticks(0.3)) == pytest.approx(0.3, abs=0.5 / servo.ticks_per_radian)
    assert config.bus_watchdog_ms == 100
    assert HardwareConfig.from_dict({**tomllib.loads(config.path.read_text()), "bus_watchdog_ms": 0}, robot) \
        .bus_watchdog_ms == 0
    with pytest.raises(ConfigError, match="not found"):
        HardwareConfig.load("nowhere.toml", robot)


def test_first_order_servo_plant_follows_the_goals(robot, tmp_path):
    with ServoEmulator(robot=robot, plant="first_order", lockstep=1.0 / RATE) as emu:
        backend = DynamixelBackend(robot, hardware=emulated_bus(robot), port=emu.port)
        controller = TrajectoryController(backend, frequency=0.25)
        result, log = run(backend, controller, tmp_path / "run.mcap", duration=0.5)
    assert result.reason == "completed"
    joints = backend.joint_index
    q = np.array(log.ticks[-1]["state"]["q"])
    target = controller.target(log.ticks[-1]["t"])
    assert np.abs(q[joints] - target[joints]).max() < 0.05  # tau = 30 ms behind a 1.6 rad/s target
    assert np.abs(q[joints] - robot.q_home[joints]).max() > 0.3
    assert log.ticks[-1]["state"]["base_twist"][0] > 0.15  # wheels at (2, 3) rad/s: 0.2 m/s


class LeftShoulderLift:
    """The left shoulder pitch from home to ``pitch`` (rad) over ``duration`` (s), smoothly; the rest at home."""

    def __init__(self, robot: RobotModel, pitch: float = -0.5, duration: float = 0.4) -> None:
        self.home, self.pitch, self.duration = robot.q_home, pitch, duration
        self.joint = robot.indices(["left_shoulder_pitch"])[0]

    def tick(self, state):
        q = self.home.copy()
        q[self.joint] = self.pitch * smooth(state.t, self.duration)
        return Command(t=state.t, q=q, dq=np.zeros_like(q), wheel_speeds=np.zeros(2))


def test_mujoco_plant_has_the_scene_and_its_objects_are_carried_in_an_emulated_run(robot, tmp_path):
    with ServoEmulator(robot=robot, plant="mujoco", lockstep=1.0 / RATE, obstacles=[TABLE], objects=[CUP]) as emu:
        with emu.plant_backend() as sim:
            assert sim.object_pose("cup")[0] == pytest.approx(CUP["pos"])
            sim.attach("cup", "left")
            grasp = pose_in_hand(sim, "cup", "left")
        backend = DynamixelBackend(robot, hardware=emulated_bus(robot), port=emu.port)
        result, _ = run(backend, LeftShoulderLift(robot), tmp_path / "run.mcap", duration=0.6)
        with emu.plant_backend() as sim:
            position, angle = drift([pose_in_hand(sim, "cup", "left")], grasp)
            lifted = sim.object_pose("cup")[0][2] - CUP["pos"][2]
    assert result.reason == "completed" and result.stats.comm_errors == 0
    assert lifted > 0.2 and position < 1e-3 and angle < 0.01
    with pytest.raises(ValueError, match="plant = 'mujoco'"):
        ServoEmulator(robot=robot, plant="first_order", objects=[CUP])
    with pytest.raises(ValueError, match="first_order"), ServoEmulator(robot=robot).plant_backend():
        pass


# -- bus watchdog ------------------------------------------------------------------------------------


def test_bus_watchdog_is_cleared_at_connect_armed_at_enable_and_cleared_at_a_clean_close(robot, emulator):
    for servo in emulator.servos.values():
        servo.table[BUS_WATCHDOG] = WATCHDOG_EXPIRED  # left by a host that died
    backend = DynamixelBackend(robot, hardware=emulated_bus(robot), port=emulator.port)
    backend.connect()
    assert all(servo.table[BUS_WATCHDOG] == 0 for servo in emulator.servos.values())
    backend.enable()
    assert all(servo.table[BUS_WATCHDOG] == 500 // 20 for servo in emulator.servos.values())
    backend.disable()
    backend.close()
    assert all(servo.table[BUS_WATCHDOG] == 0 for servo in emulator.servos.values())


def test_a_silent_host_trips_the_watchdog_and_the_backend_reports_it(robot, tmp_path):
    with ServoEmulator(robot=robot, plant="first_order") as emu:  # wall clock
        hardware = dataclasses.replace(emulated_bus(robot), error_poll_period=1)
        with DynamixelBackend(robot, hardware=hardware, port=emu.port) as backend:
            backend.enable()
            backend.send(Command(t=0.0, q=robot.q_home, dq=np.zeros(robot.nq), wheel_speeds=np.array([3.0, 3.0])))
            time.sleep(0.7)  # a host stall longer than the 500 ms watchdog
            wheels = [emu.servos[w.id] for w in hardware.wheels]
            assert all(w.get(ADDR_GOAL_VELOCITY, 4) == 0 and w.table[BUS_WATCHDOG] == WATCHDOG_EXPIRED
                       for w in wheels)
            assert np.abs(emu.plant.wheel_speed).max() < 0.05 and emu.plant.wheel_torque.all()  # stopped, holding
            states = [backend.read_state() for _ in range(2)]  # the watchdog is read at every other poll
            assert not states[-1].health.ok and "bus watchdog expired" in states[-1].health.message
            backend.send(Command(t=0.0, q=robot.q_home, dq=np.zeros(robot.nq), wheel_speeds=np.array([3.0, 3.0])))
            backend.read_state()
            assert all(w.get(ADDR_GOAL_VELOCITY, 4) == 0 for w in wheels)  # goals are read-only now
            backend.disable()


def test_host_killed_mid_motion_the_wheels_stop_within_the_watchdog_time(robot, tmp_path):
    log_path = tmp_path / "killed.mcap"
    with ServoEmulator(robot=robot, plant="first_order") as emu:  # the host in its own process: wall clock
        host = subprocess.Popen([sys.executable, "-m", "tests.backends.host_process", emu.port, str(log_path)],
                                cwd=Path(__file__).resolve().parents[2], stdout=subprocess.PIPE, text=True)
        try:
            assert host.stdout.readline().strip() == "moving"
            time.sleep(0.2)
            assert np.abs(emu.plant.wheel_speed).min() > 1.5  # commanded (2, 3) rad/s
            host.send_signal(signal.SIGKILL)
            killed = time.monotonic()
            host.wait(timeout=5)
            stopped = None
            while time.monotonic() - killed < 2.0 and stopped is None:
                if np.abs(emu.plant.wheel_speed).max() < 0.05:
                    stopped = time.monotonic()
                time.sleep(0.002)
        finally:
            host.kill()
            host.wait(timeout=5)
        watchdog = emu.hardware.bus_watchdog_ms / 1e3
        wheel_ids = [w.id for w in emu.hardware.wheels]
        tripped = max(emu.watchdog_trips[i] for i in wheel_ids) - killed
    # The servos stop no later than the watchdog time after the kill (+10 ms: the emulator checks every 5 ms);
    # the wheel speed then falls with the servo's 30 ms time constant: below 0.05 rad/s after ~4 of them.
    assert 0.0 < tripped <= watchdog + 0.01, tripped
    assert stopped is not None and stopped - killed <= watchdog + 0.15, stopped
    log = read_log(log_path)
    assert log.truncated and len(log.ticks) > 30 and [t["k"] for t in log.ticks] == list(range(len(log.ticks)))
    print(f"kill -9 -> watchdog stop {tripped * 1e3:.0f} ms, wheels < 0.05 rad/s {(stopped - killed) * 1e3:.0f} ms")


# -- late replies ------------------------------------------------------------------------------------


def test_late_replies_past_the_sdk_timeout_are_failed_reads_never_an_escaping_exception(robot, tmp_path):
    # The shipped 34 ms reply timeout; the error status read every tick, so that a late 1-byte error reply is
    # often taken for the next 8-byte position reply (the case where the SDK's getData raises IndexError).
    hardware = dataclasses.replace(HardwareConfig.load(robot.description.directory / "hardware.toml", robot),
                                   error_poll_period=1)
    with ServoEmulator(robot=robot, plant="first_order", lockstep=1.0 / RATE) as emu:
        backend = DynamixelBackend(robot, hardware=hardware, port=emu.port)
        hook = faults_from(emu, 0, Faults(delay=0.03, delay_s=0.05, seed=4))
        result, log = run(backend, TrajectoryController(backend, hook=hook), tmp_path / "run.mcap", duration=1.5)
        torque = [servo.table[ADDR_TORQUE_ENABLE] for servo in emu.servos.values()]
    assert emu.counts["delayed"] >= 3 and result.stats.comm_errors >= 1
    assert backend.sdk_exceptions >= 1  # late replies were taken for others of another length
    assert any("expected 8" in t["state"]["health"]["message"] for t in log.ticks if t["state"]["health"]["stale"])
    assert not log.truncated and [t["k"] for t in log.ticks] == list(range(len(log.ticks)))
    if result.reason == "completed":  # ridden through: every late reply was a failed read
        assert result.stats.ticks == 150 and result.stats.comm_errors >= emu.counts["delayed"]
    else:  # or a controlled stop with torque off (the replies delayed during the stop are not the loop's reads)
        assert result.reason in ("fault", "link_lost") and result.torque_disabled and not any(torque)
        assert log.events[-1]["event"] == "stop" and any(t["braking"] for t in log.ticks)
