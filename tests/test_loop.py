"""The real-time loop on the MuJoCo backend (fast as possible): log, watchdog, braking, Ctrl-C."""

from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest

from tests.backends.trajectory import TrajectoryController
from wbc.backends.mujoco_sim import MujocoBackend
from wbc.errors import InputError, LinkError
from wbc.logs import read_log
from wbc.loop import LoopConfig, WatchdogConfig, run_loop
from wbc.robot import RobotModel
from wbc.state import RobotState

RATE = 500.0


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return RobotModel("humanoid15")


class FaultySim(MujocoBackend):
    """The simulation with a fault switched on from a given tick: 'nan', 'stale', 'link' or 'servo'."""

    def __init__(self, robot: RobotModel, fault: str = "", start: int = 0, stop: int = 10**9) -> None:
        super().__init__(robot)
        self.fault, self.start, self.stop = fault, start, stop
        self.reads = 0

    def read_state(self) -> RobotState:
        state = super().read_state()
        k, self.reads = self.reads, self.reads + 1
        if not (self.start <= k < self.stop):
            return state
        if self.fault == "nan":
            state.q[5] = np.nan
        elif self.fault == "stale":
            state.health.stale, state.health.ok, state.health.message = True, False, "timeout"
        elif self.fault == "servo":
            state.health.servo_errors["hip_roll"] = 0x20
            state.health.ok = False
        elif self.fault == "link":
            raise LinkError("port /dev/null: gone")
        return state

    def torque_on(self) -> bool:
        return bool(np.any(self.model.actuator_gainprm[:, 0] != 0))


def run(backend, controller, tmp_path, duration=0.2, **watchdog):
    config = LoopConfig(rate_hz=RATE, duration=duration, realtime=False, log_path=tmp_path / "run.mcap",
                        watchdog=WatchdogConfig(**watchdog))
    with backend:
        result = run_loop(backend, controller, config)
    return result, read_log(tmp_path / "run.mcap")


def test_completed_run_logs_every_tick_and_tracks(robot, tmp_path):
    backend = MujocoBackend(robot)
    controller = TrajectoryController(backend)
    result, log = run(backend, controller, tmp_path, duration=0.4)
    assert result.reason == "completed" and not result.torque_disabled
    assert controller.resets == 1
    assert result.stats.ticks == 200 and not log.truncated
    assert [tick["k"] for tick in log.ticks] == list(range(200))
    assert log.meta["joint_names"] == list(robot.joint_names)
    assert [e["event"] for e in log.events] == ["start", "stop"]
    last = log.ticks[-1]
    q, q_cmd = np.array(last["state"]["q"]), np.array(last["command"]["q"])
    joints = backend.joint_index
    # The target moves at up to 3.8 rad/s: 0.08 rad is a lag of ~20 ms (one tick plus the servo response).
    assert np.max(np.abs(q[joints] - q_cmd[joints])) < 0.08
    assert last["state"]["q"][0] > 0.0  # the wheels drove the base forward
    assert set(last["timing"]) == {"latency", "jitter", "missed"}


def test_truncated_log_keeps_every_complete_tick(robot, tmp_path):
    backend = MujocoBackend(robot)
    run(backend, TrajectoryController(backend), tmp_path, duration=0.1)
    data = (tmp_path / "run.mcap").read_bytes()
    full = read_log(tmp_path / "run.mcap")
    for cut in (len(data) // 3, len(data) // 2 + 7, len(data) - 40):
        path = tmp_path / f"cut{cut}.mcap"
        path.write_bytes(data[:cut])  # a crash mid-write
        part = read_log(path)
        assert part.truncated
        assert 0 < len(part.ticks) <= len(full.ticks)
        assert part.ticks == full.ticks[: len(part.ticks)]
    part = read_log(path)  # the last cut loses at most the footer and summary
    assert len(part.ticks) == len(full.ticks)


@pytest.mark.parametrize("fault, reason", [("nan", "fault"), ("servo", "fault"), ("stale", "link_lost")])
def test_watchdog_brakes_then_disables_torque(robot, tmp_path, fault, reason):
    backend = FaultySim(robot, fault, start=40)
    result, log = run(backend, TrajectoryController(backend), tmp_path, duration=1.0, brake_time=0.05,
                      max_stale_ticks=3)
    assert result.reason == reason and result.torque_disabled and not backend.torque_on()
    trip = 40 + (3 if fault == "stale" else 0)  # 3 = max_stale_ticks stale readings are tolerated
    braking = [tick for tick in log.ticks if tick["braking"]]
    assert [tick["k"] for tick in log.ticks] == list(range(len(log.ticks)))
    assert braking[0]["k"] == trip and len(braking) == int(0.05 * RATE) + 1
    hold = np.array(log.ticks[39]["state"]["q"])  # the last good measurement
    for tick in braking:
        assert np.allclose(tick["command"]["q"], hold) and tick["command"]["wheel_speeds"] == [0, 0]
        assert not any(tick["command"]["dq"])
    assert [e["event"] for e in log.events] == ["start", reason, "stop"]


def test_occasional_stale_readings_are_ridden_through(robot, tmp_path):
    backend = FaultySim(robot, "stale", start=20, stop=23)
    result, log = run(backend, TrajectoryController(backend), tmp_path, duration=0.2, max_stale_ticks=3)
    assert result.reason == "completed" and result.stats.stale_ticks == 3
    assert not any(tick["braking"] for tick in log.ticks)


def test_lost_link_cuts_torque_and_log_holds_every_tick_before(robot, tmp_path):
    backend = FaultySim(robot, "link", start=25)
    result, log = run(backend, TrajectoryController(backend), tmp_path)
    assert result.reason == "link_lost" and "gone" in result.message
    assert not backend.torque_on()
    assert [tick["k"] for tick in log.ticks] == list(range(25))
    assert log.events[-1]["event"] == "link_lost"


def test_invalid_command_brakes(robot, tmp_path):
    backend = MujocoBackend(robot)
    controller = TrajectoryController(backend)
    plain = controller.tick

    def bad_tick(state):
        command = plain(state)
        if controller.k > 30:
            command.q[7] = np.nan
        return command

    controller.tick = bad_tick
    result, log = run(backend, controller, tmp_path, brake_time=0.02)
    assert result.reason == "fault" and "neck_pitch" in result.message
    assert log.ticks[30]["braking"] and not log.ticks[29]["braking"]


def test_controller_exception_is_raised_after_a_safe_stop(robot, tmp_path):
    backend = MujocoBackend(robot)

    def boom(k, state):
        if k == 10:
            raise ZeroDivisionError("bug")

    with pytest.raises(ZeroDivisionError), backend:
        run_loop(backend, TrajectoryController(backend, hook=boom),
                 LoopConfig(rate_hz=RATE, duration=1.0, realtime=False, log_path=tmp_path / "run.mcap",
                            watchdog=WatchdogConfig(brake_time=0.01)))
    log = read_log(tmp_path / "run.mcap")
    assert log.ticks[-1]["braking"] and not backend.model.actuator_gainprm[:, 0].any()


def test_ctrl_c_brakes_and_keeps_holding(robot, tmp_path):
    backend = FaultySim(robot)

    def interrupt(k, state):
        if k == 20:
            os.kill(os.getpid(), signal.SIGINT)

    result, log = run(backend, TrajectoryController(backend, hook=interrupt), tmp_path, brake_time=0.02)
    assert result.reason == "interrupted" and not result.torque_disabled and backend.torque_on()
    assert log.ticks[-1]["braking"] and len(log.ticks) == 21 + int(0.02 * RATE) + 1
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_controller_must_have_tick(robot):
    with pytest.raises(InputError, match="tick"):
        run_loop(MujocoBackend(robot), object(), LoopConfig())
    with pytest.raises(InputError, match="rate_hz"):
        LoopConfig(rate_hz=0)


def test_paced_loop_skips_the_periods_a_stall_overran(robot, tmp_path):
    backend = MujocoBackend(robot)

    def stall(k, state):
        if k == 3:
            time.sleep(0.1)  # five periods at 50 Hz

    config = LoopConfig(rate_hz=50.0, duration=0.3, realtime=True, log_path=tmp_path / "run.mcap")
    with backend:
        result = run_loop(backend, TrajectoryController(backend, hook=stall), config)
    assert result.stats.deadline_misses >= 1 and result.stats.skipped_ticks >= 4
    # Every one of the 15 periods is run or skipped (more than 15 when a late tick, the stall or another
    # hiccup of a loaded machine, skips past the end); the overrun periods are not replayed as a burst.
    assert result.stats.ticks + result.stats.skipped_ticks >= 15
    assert result.stats.ticks <= 15 - 4
    assert [tick["k"] for tick in read_log(tmp_path / "run.mcap").ticks] == list(range(result.stats.ticks))
