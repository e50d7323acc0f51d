"""The real-time loop on the MuJoCo backend (fast as possible): log, watchdog, braking, Ctrl-C."""

from __future__ import annotations

import collections
import os
import signal
import threading
import time

import numpy as np
import pytest

from tests.backends.trajectory import TrajectoryController
from wbc.backends.mujoco_sim import MujocoBackend
from wbc.errors import InputError, LinkError
from wbc.logs import read_log
from wbc.loop import Loop, LoopConfig, WatchdogConfig, run_loop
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


class RaisingSim(MujocoBackend):
    """The simulation whose ``where`` calls raise ``exc`` from call ``start`` on, ``times`` times (a backend bug, or
    an SDK exception that escaped a backend); ``also`` names further calls that always raise."""

    def __init__(self, robot: RobotModel, where: str, start: int = 30, times: int = 10**9,
                 exc: Exception | None = None, also: tuple[str, ...] = ()) -> None:
        super().__init__(robot)
        self.where, self.start, self.times, self.also = where, start, times, also
        self.exc = exc or IndexError("list index out of range")
        self.calls: collections.Counter[str] = collections.Counter()

    def _call(self, name: str) -> None:
        k, self.calls[name] = self.calls[name], self.calls[name] + 1
        if name in self.also or (name == self.where and self.start <= k < self.start + self.times):
            raise self.exc

    def advance(self, t):
        self._call("advance")
        super().advance(t)

    def read_state(self):
        self._call("read_state")
        return super().read_state()

    def send(self, command):
        self._call("send")
        super().send(command)

    def enable(self):
        self._call("enable")
        super().enable()

    def disable(self):
        self._call("disable")
        super().disable()

    def emergency_stop(self):
        self._call("emergency_stop")
        super().emergency_stop()

    def torque_on(self) -> bool:
        return bool(np.any(self.model.actuator_gainprm[:, 0] != 0))


def assert_braked_within_limits(backend, log, hold_tick):
    """Every braking tick commands the last good measured position (inside the limits), no velocity, no wheels."""
    braking = [tick for tick in log.ticks if tick["braking"]]
    assert braking, "no brake command was sent"
    hold = np.array(log.ticks[hold_tick]["state"]["q"])
    joints = backend.joint_index
    for tick in braking:
        q = np.array(tick["command"]["q"])
        assert np.allclose(q, hold) and tick["command"]["wheel_speeds"] == [0, 0] and not any(tick["command"]["dq"])
        assert np.all(q[joints] >= backend.q_min[joints]) and np.all(q[joints] <= backend.q_max[joints])
    return braking


@pytest.mark.parametrize("where", ["read_state", "advance"])
def test_exception_reading_the_state_brakes_on_the_last_reading_then_disables(robot, tmp_path, where):
    backend = RaisingSim(robot, where)
    result, log = run(backend, TrajectoryController(backend), tmp_path, duration=1.0, brake_time=0.02)
    assert result.reason == "fault" and result.torque_disabled and not backend.torque_on()
    assert result.message == f"{where}: IndexError: list index out of range"
    assert isinstance(result.error, IndexError)
    braking = assert_braked_within_limits(backend, log, hold_tick=29)
    assert braking[0]["k"] == 30 and braking[0]["state"] is None  # the failed reading is logged as missing
    assert len(braking) == int(0.02 * RATE) + 1 and not log.truncated
    assert [e["event"] for e in log.events] == ["start", "fault", "stop"]
    assert log.events[1]["message"] == result.message


def test_exception_sending_brakes_and_a_brake_that_cannot_be_sent_cuts_torque_at_once(robot, tmp_path):
    once = RaisingSim(robot, "send", times=1)  # the controller's command fails; the brake goes through
    result, log = run(once, TrajectoryController(once), tmp_path, duration=1.0, brake_time=0.02)
    assert result.reason == "fault" and "send: IndexError" in result.message and not once.torque_on()
    assert not log.ticks[30]["sent"] and log.ticks[30]["braking"] is False
    assert len(assert_braked_within_limits(once, log, hold_tick=30)) == int(0.02 * RATE)  # from tick 31

    always = RaisingSim(robot, "send")  # the brake cannot be sent either: no waiting out brake_time
    result, log = run(always, TrajectoryController(always), tmp_path, duration=1.0, brake_time=0.1)
    assert result.reason == "fault" and result.torque_disabled and not always.torque_on()
    assert [e["event"] for e in log.events] == ["start", "fault", "brake_failed", "stop"]
    assert len(log.ticks) == 32 and not log.ticks[31]["sent"]


def test_failing_disable_falls_back_to_the_emergency_stop(robot, tmp_path):
    backend = RaisingSim(robot, "read_state", also=("disable",), exc=OSError("device busy"))
    result, log = run(backend, TrajectoryController(backend), tmp_path, duration=1.0, brake_time=0.02)
    assert result.reason == "fault" and result.torque_disabled and not backend.torque_on()
    assert backend.calls["emergency_stop"] == 1
    assert [e["event"] for e in log.events] == ["start", "fault", "disable_failed", "stop"]
    assert "disable: OSError: device busy" in log.events[2]["message"]


def test_torque_left_on_is_never_silent(robot, tmp_path):
    backend = RaisingSim(robot, "read_state", also=("disable", "emergency_stop"))
    result, log = run(backend, TrajectoryController(backend), tmp_path, duration=1.0, brake_time=0.02)
    assert result.reason == "fault" and not result.torque_disabled
    assert "torque may still be on" in result.message and "torque may still be on" in log.events[-1]["message"]


def test_exception_enabling_torque_cuts_it_again(robot, tmp_path):
    backend = RaisingSim(robot, "enable", start=0, exc=KeyError(7))
    result, log = run(backend, TrajectoryController(backend), tmp_path)
    assert result.reason == "fault" and result.message == "enable: KeyError: 7" and result.torque_disabled
    assert backend.calls["disable"] == 1 and not backend.torque_on() and log.ticks == []
    assert [e["event"] for e in log.events] == ["fault"]


def test_controller_exception_brakes_then_disables_and_is_returned(robot, tmp_path):
    backend = FaultySim(robot)

    def boom(k, state):
        if k == 10:
            raise ZeroDivisionError("bug")

    result, log = run(backend, TrajectoryController(backend, hook=boom), tmp_path, duration=1.0, brake_time=0.01)
    assert result.reason == "fault" and result.message == "controller: ZeroDivisionError: bug"
    assert isinstance(result.error, ZeroDivisionError) and result.torque_disabled and not backend.torque_on()
    assert_braked_within_limits(backend, log, hold_tick=10)
    assert log.ticks[-1]["braking"] and [e["event"] for e in log.events] == ["start", "fault", "stop"]


def _own_handler(signum, frame):
    pass


@pytest.mark.parametrize("found", [signal.default_int_handler, signal.SIG_IGN, _own_handler],
                         ids=["default", "ignored", "own"])
def test_ctrl_c_brakes_and_keeps_holding(robot, tmp_path, found):
    """Whatever SIGINT handler the run starts with (the one pytest inherited is set aside: SIG_IGN in a background
    job or under nohup), Ctrl-C brakes to a hold with torque on and that handler is back after the run."""
    backend = FaultySim(robot)
    outer = signal.signal(signal.SIGINT, found)
    try:
        before = signal.getsignal(signal.SIGINT)

        def interrupt(k, state):
            if k == 20:
                os.kill(os.getpid(), signal.SIGINT)

        result, log = run(backend, TrajectoryController(backend, hook=interrupt), tmp_path, brake_time=0.02)
        assert signal.getsignal(signal.SIGINT) is before  # the handler found at start is back
    finally:
        signal.signal(signal.SIGINT, outer)
    assert result.reason == "interrupted" and not result.torque_disabled and backend.torque_on()
    braking = assert_braked_within_limits(backend, log, hold_tick=21)  # the signal lands in tick 20's controller
    assert braking[0]["k"] == 21 and log.ticks[-1]["braking"] and len(log.ticks) == 21 + int(0.02 * RATE) + 1


@pytest.mark.parametrize("disable", [False, True])
def test_stop_from_another_thread_brakes_like_ctrl_c(robot, tmp_path, disable):
    backend = FaultySim(robot)
    controller = TrajectoryController(backend)
    config = LoopConfig(rate_hz=RATE, duration=None, realtime=False, log_path=tmp_path / "run.mcap",
                        watchdog=WatchdogConfig(brake_time=0.02))
    handler = signal.getsignal(signal.SIGINT)
    done: list = []
    with backend:
        loop = Loop(backend, controller, config)
        worker = threading.Thread(target=lambda: done.append(loop.run()))
        worker.start()
        while controller.k < 20 and worker.is_alive():
            time.sleep(0.001)
        assert signal.getsignal(signal.SIGINT) is handler  # a loop outside the main thread leaves SIGINT alone
        loop.stop(disable=disable)
        worker.join(timeout=10)
        torque = backend.torque_on()
    result, log = done[0], read_log(tmp_path / "run.mcap")
    assert result.reason == "stopped" and result.torque_disabled is disable and torque is not disable
    first = next(tick["k"] for tick in log.ticks if tick["braking"])
    assert len(log.ticks) == first + int(0.02 * RATE) + 1
    assert_braked_within_limits(backend, log, hold_tick=first)


def test_stop_event_given_to_run_loop_stops_the_run(robot):
    backend = FaultySim(robot)
    stop = threading.Event()

    def request(k, state):
        if k == 5:
            stop.set()

    config = LoopConfig(rate_hz=RATE, duration=None, realtime=False, watchdog=WatchdogConfig(brake_time=0.0))
    with backend:
        result = run_loop(backend, TrajectoryController(backend, hook=request), config, stop=stop)
    assert result.reason == "stopped" and result.stats.ticks == 7 and not result.torque_disabled


def test_at_100_hz_the_one_stale_threshold_trips_in_lockstep(robot, tmp_path):
    backend = FaultySim(robot, "stale", start=40)
    config = LoopConfig(rate_hz=100.0, duration=2.0, realtime=False, log_path=tmp_path / "run.mcap",
                        watchdog=WatchdogConfig(brake_time=0.0))  # default max_stale_ticks = 5: 0.05 s
    with backend:
        result = run_loop(backend, TrajectoryController(backend), config)
    log = read_log(tmp_path / "run.mcap")
    assert result.reason == "link_lost" and "limit 0.050 s" in result.message
    assert next(tick["k"] for tick in log.ticks if tick["braking"]) == 45  # the 6th stale reading: 0.06 s
    assert log.meta["watchdog"]["stale_limit"] == 0.05


class SlowStaleSim(FaultySim):
    """Stale readings that each take an SDK reply timeout (34 ms) to fail, as a dropped serial reply does."""

    def read_state(self):
        state = super().read_state()
        if state.health.stale:
            time.sleep(0.034)
        return state


def test_at_100_hz_paced_the_threshold_is_time_not_the_count_of_stale_readings(robot, tmp_path):
    backend = SlowStaleSim(robot, "stale", start=20)
    config = LoopConfig(rate_hz=100.0, duration=2.0, realtime=True, log_path=tmp_path / "run.mcap",
                        watchdog=WatchdogConfig(brake_time=0.0))
    with backend:
        result = run_loop(backend, TrajectoryController(backend), config)
    log = read_log(tmp_path / "run.mcap")
    assert result.reason == "link_lost"
    first = next(i for i, tick in enumerate(log.ticks) if tick["braking"])
    fresh = log.ticks[19]["t"]  # the last fresh reading
    assert log.ticks[first]["t"] - fresh > 0.05
    assert first == 20 or log.ticks[first - 1]["t"] - fresh <= 0.05 + 1e-9
    assert first - 19 < 6  # fewer stale readings than a count of 5 would have needed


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


def test_brake_at_end_stops_the_wheels_and_holds(robot, tmp_path):
    """With ``brake_at_end`` the end of ``duration`` brakes for ``brake_time`` (zero velocity, stopped wheels) and
    the run still ends 'completed' with torque on."""
    backend = MujocoBackend(robot)
    result, log = run(backend, TrajectoryController(backend), tmp_path, duration=0.2, brake_at_end=True,
                      brake_time=0.1)
    assert result.reason == "completed" and not result.torque_disabled
    braking = [tick for tick in log.ticks if tick["braking"]]
    assert [tick["k"] for tick in braking] == list(range(100, result.stats.ticks))  # after 0.2 s of control
    assert len(braking) >= 50  # 0.1 s of braking at 500 Hz
    for tick in braking:
        assert np.all(np.array(tick["command"]["wheel_speeds"]) == 0.0)
        assert np.all(np.array(tick["command"]["dq"]) == 0.0)
