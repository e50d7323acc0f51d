"""The real-time loop: a controller and a backend at a fixed rate, with deadline stats, watchdog and tick log.

One tick (period ``1 / rate_hz``)::

    backend.advance(t); state = backend.read_state()    t: loop time, s since start
    watchdog(state)                                      may switch the loop to braking
    command = controller.tick(state)  (or the brake command)
    backend.send(command); log (state, command, timing, diagnostics)

``realtime=True`` sleeps to each tick's deadline on the wall clock and stamps the tick with the wall time of
its wake-up (after an overrun, the periods already past are skipped); ``realtime=False`` runs as fast as the
backend allows with ``t = k / rate_hz`` (a simulator, or a servo emulator in lock-step).

Watchdog: a state with non-finite values, a servo hardware error, a backend health fault, more than
``max_stale_ticks`` consecutive stale readings or no fresh reading for ``stale_timeout`` s, or an invalid
command, stops the controller. The loop then brakes: it sends the last measured good position with zero
velocity and stopped wheels for ``brake_time`` s, and then disables torque (the robot can no longer be
trusted). A ``LinkError`` (port gone) cannot be braked through, so the loop calls ``emergency_stop()`` at
once. Ctrl-C (SIGINT) brakes the same way but leaves torque on, holding position; a second Ctrl-C
cuts torque at once. The end of ``duration`` stops with the robot holding its last command.
"""

from __future__ import annotations

import math
import signal
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from wbc.backends.base import Backend
from wbc.errors import InputError, LinkError, WbcError
from wbc.logs import TickLog
from wbc.state import Command, RobotState


@runtime_checkable
class TickController(Protocol):
    """Anything the loop can run: one ``tick`` per period; an optional ``reset()`` is called at start."""

    def tick(self, state: RobotState) -> Command:
        """The command for ``state``."""
        ...


@dataclass(frozen=True)
class WatchdogConfig:
    """When the loop stops trusting the robot (see the module docstring). Times in s."""

    max_stale_ticks: int = 5
    stale_timeout: float = 0.1
    brake_time: float = 0.3


@dataclass(frozen=True)
class LoopConfig:
    """rate_hz: tick rate (Hz). duration: s of loop time to run (None: until Ctrl-C or a fault).
    realtime: pace ticks to the wall clock. log_path: the MCAP tick log to write (None: no log).
    spin: s before each deadline spent busy-waiting instead of sleeping (paced runs; 0 to never spin)."""

    rate_hz: float = 100.0
    duration: float | None = None
    realtime: bool = True
    spin: float = 0.0005
    log_path: str | Path | None = None
    watchdog: WatchdogConfig = field(default_factory=WatchdogConfig)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise InputError(f"rate_hz = {self.rate_hz!r}: expected a positive number")
        if self.duration is not None and not self.duration >= 0:
            raise InputError(f"duration = {self.duration!r}: expected a non-negative number or None")


@dataclass
class LoopStats:
    """Timing of a run. Latency: wake-up to command sent; jitter: wake-up minus scheduled time (ms).

    A deadline miss is a tick that ended after the next tick's scheduled start (paced runs only); the
    periods it overran are skipped (``skipped_ticks``) rather than run back to back, so the controller
    never sees a burst of ticks after a stall.
    """

    ticks: int = 0
    wall_time: float = 0.0
    achieved_rate_hz: float = 0.0
    latency_ms: dict[str, float] = field(default_factory=dict)
    jitter_ms: dict[str, float] = field(default_factory=dict)
    deadline_misses: int = 0
    skipped_ticks: int = 0
    stale_ticks: int = 0
    comm_errors: int = 0


@dataclass
class LoopResult:
    """How a run ended. reason: 'completed' | 'interrupted' | 'fault' | 'link_lost'."""

    reason: str
    message: str
    stats: LoopStats
    torque_disabled: bool
    log_path: Path | None


def _percentiles(values: list[float]) -> dict[str, float]:
    if not values:
        return {}
    ms = np.asarray(values) * 1e3
    p50, p95, p99 = np.percentile(ms, [50, 95, 99])
    return {"p50": float(p50), "p95": float(p95), "p99": float(p99), "max": float(ms.max())}


def _state_record(state: RobotState) -> dict[str, Any]:
    return {"t": state.t, "q": state.q, "dq": state.dq, "base_twist": state.base_twist,
            "health": asdict(state.health)}


def _command_record(command: Command) -> dict[str, Any]:
    return {"t": command.t, "q": command.q, "dq": command.dq, "wheel_speeds": command.wheel_speeds,
            "braking": command.braking, "diagnostics": command.diagnostics}


class Loop:
    """Runs ``controller`` on ``backend`` (connected by the caller) as ``config`` says; see ``run``."""

    def __init__(self, backend: Backend, controller: TickController, config: LoopConfig) -> None:
        if not isinstance(controller, TickController):
            raise InputError(f"controller {type(controller).__name__}: has no tick(state) method")
        self.backend = backend
        self.controller = controller
        self.config = config
        self._sigints = 0

    # -- public --------------------------------------------------------------------------------------

    def run(self) -> LoopResult:
        """Enable torque, tick until the duration, Ctrl-C or a fault, stop safely; return how it ended."""
        cfg = self.config
        log = None
        if cfg.log_path is not None:
            log = TickLog(cfg.log_path, {"rate_hz": cfg.rate_hz, "realtime": cfg.realtime,
                                         "backend": type(self.backend).__name__,
                                         "joint_names": list(self.backend.joint_names),
                                         "watchdog": asdict(cfg.watchdog)})
        previous = self._install_sigint()
        try:
            return self._run(log)
        finally:
            if previous is not None:
                signal.signal(signal.SIGINT, previous)
            if log is not None:
                log.close()

    # -- internals -----------------------------------------------------------------------------------

    def _install_sigint(self) -> Any:
        if threading.current_thread() is not threading.main_thread():
            return None

        def on_sigint(signum: int, frame: Any) -> None:
            self._sigints += 1

        return signal.signal(signal.SIGINT, on_sigint)

    def _run(self, log: TickLog | None) -> LoopResult:
        cfg, wd, backend = self.config, self.config.watchdog, self.backend
        period = 1.0 / cfg.rate_hz
        reset = getattr(self.controller, "reset", None)
        if callable(reset):
            reset()
        backend.enable()
        stats = LoopStats()
        latencies: list[float] = []
        jitters: list[float] = []
        hold_q: np.ndarray | None = None
        last_fresh, stale_run = 0.0, 0
        braking, brake_end = False, math.inf
        reason, message = "completed", ""
        pending_error: BaseException | None = None
        start = time.perf_counter()
        k = 0  # tick index (logged)
        slot = 0  # schedule index: ticks that could not start in their period are skipped, not bunched

        def event(t: float, kind: str, text: str) -> None:
            if log is not None:
                log.write("/event", t, {"k": k, "t": t, "event": kind, "message": text})

        def start_braking(t: float, why: str, text: str) -> None:
            nonlocal braking, brake_end, reason, message
            braking, brake_end, reason, message = True, t + wd.brake_time, why, text
            event(t, why, text)

        event(0.0, "start", f"{cfg.rate_hz} Hz, realtime={cfg.realtime}")
        while True:
            scheduled = slot * period
            if cfg.realtime:
                deadline = start + scheduled
                delay = deadline - time.perf_counter() - cfg.spin
                if delay > 0:
                    time.sleep(delay)
                while time.perf_counter() < deadline:
                    pass  # the OS wakes a sleeper up to ~1 ms late: spin the last `spin` seconds
                wake = time.perf_counter() - start
                t, jitter = wake, wake - scheduled
            else:
                wake = time.perf_counter() - start
                t, jitter = scheduled, 0.0
            if not braking and cfg.duration is not None and scheduled >= cfg.duration - 1e-9:
                break
            if self._sigints >= 2:
                backend.emergency_stop()
                reason, message = "interrupted", "second Ctrl-C: torque cut"
                event(t, reason, message)
                return self._finish(stats, latencies, jitters, reason, message, True, log, start)
            if self._sigints and not braking:
                start_braking(t, "interrupted", "Ctrl-C")
            try:
                backend.advance(t)
                state = backend.read_state()
            except LinkError as exc:
                return self._link_lost(exc, t, event, stats, latencies, jitters, log, start)
            stats.comm_errors = max(stats.comm_errors, state.health.comm_errors)
            finite = bool(np.all(np.isfinite(state.q)) and np.all(np.isfinite(state.dq)))
            servo_faults = {j: e for j, e in state.health.servo_errors.items() if e}
            if finite and not state.health.stale and not servo_faults:
                stale_run, last_fresh = 0, t
                hold_q = state.q.copy()
            elif state.health.stale:
                stale_run += 1
                stats.stale_ticks += 1
            if not braking:
                if not finite:
                    start_braking(t, "fault", "non-finite state (NaN or inf)")
                elif servo_faults:
                    start_braking(t, "fault", f"servo hardware error {servo_faults}")
                elif stale_run > wd.max_stale_ticks or t - last_fresh > wd.stale_timeout:
                    start_braking(t, "link_lost", f"no fresh state for {stale_run} ticks ({t - last_fresh:.3f} s): "
                                                  f"{state.health.message}")
                elif not state.health.ok and not state.health.stale:
                    start_braking(t, "fault", f"backend health: {state.health.message}")
            command = None
            if not braking:
                try:
                    command = self.controller.tick(state)
                    self._check_command(command)
                except Exception as exc:  # a controller bug must not leave the robot moving
                    start_braking(t, "fault", f"controller: {type(exc).__name__}: {exc}")
                    if not isinstance(exc, WbcError):
                        pending_error = exc
            if braking:
                if hold_q is None:
                    hold_q = np.where(np.isfinite(state.q), state.q, 0.0)
                command = Command(t=t, q=hold_q.copy(), dq=np.zeros_like(hold_q), wheel_speeds=np.zeros(2),
                                  braking=True)
            try:
                backend.send(command)
            except LinkError as exc:
                return self._link_lost(exc, t, event, stats, latencies, jitters, log, start)
            end = time.perf_counter() - start
            missed = cfg.realtime and end > scheduled + period
            latencies.append(end - wake)
            jitters.append(jitter)
            stats.deadline_misses += missed
            stats.ticks += 1
            if log is not None:
                log.write("/tick", t, {"k": k, "t": t, "braking": braking, "state": _state_record(state),
                                       "command": _command_record(command),
                                       "timing": {"latency": end - wake, "jitter": jitter, "missed": missed},
                                       "backend": backend.diagnostics()})
            k += 1
            slot += 1
            if cfg.realtime and end > slot * period:
                late = math.ceil(end / period) - slot
                stats.skipped_ticks += late
                slot += late
            if braking and t >= brake_end - 1e-9:
                break
        disable = reason in ("fault", "link_lost")
        if disable:
            try:
                backend.disable()
            except WbcError as exc:
                backend.emergency_stop()
                event(t, "disable_failed", str(exc))
        event(t, "stop", f"{reason}: {message}" if message else reason)
        result = self._finish(stats, latencies, jitters, reason, message, disable, log, start)
        if pending_error is not None:
            raise pending_error
        return result

    def _link_lost(self, exc: LinkError, t: float, event: Any, stats: LoopStats, latencies: list[float],
                   jitters: list[float], log: TickLog | None, start: float) -> LoopResult:
        self.backend.emergency_stop()
        event(t, "link_lost", str(exc))
        return self._finish(stats, latencies, jitters, "link_lost", str(exc), True, log, start)

    def _finish(self, stats: LoopStats, latencies: list[float], jitters: list[float], reason: str, message: str,
                disabled: bool, log: TickLog | None, start: float) -> LoopResult:
        stats.wall_time = time.perf_counter() - start
        stats.achieved_rate_hz = stats.ticks / stats.wall_time if stats.wall_time > 0 else 0.0
        stats.latency_ms = _percentiles(latencies)
        stats.jitter_ms = _percentiles(jitters)
        return LoopResult(reason, message, stats, disabled, None if log is None else log.path)

    def _check_command(self, command: Command) -> None:
        n = self.backend.nq
        for name in ("q", "dq"):
            value = np.asarray(getattr(command, name), dtype=float)
            if value.shape != (n,):
                raise InputError(f"command.{name}: shape {value.shape}, expected ({n},)")
        joints = self.backend.joint_index
        q = np.asarray(command.q, dtype=float)
        bad = np.flatnonzero(~np.isfinite(q[joints]))
        if bad.size:
            i = int(joints[bad[0]])
            raise InputError(f"command.q[{self.backend.joint_names[i]!r}] = {q[i]}: not finite")
        if not np.all(np.isfinite(np.asarray(command.wheel_speeds, dtype=float))):
            raise InputError(f"command.wheel_speeds = {command.wheel_speeds!r}: not finite")


def run_loop(backend: Backend, controller: TickController, config: LoopConfig) -> LoopResult:
    """Run ``controller`` on the connected ``backend``; see ``Loop``."""
    return Loop(backend, controller, config).run()
