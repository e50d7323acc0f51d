"""The real-time loop: a controller and a backend at a fixed rate, with deadline stats, watchdog and tick log.

One tick (period ``1 / rate_hz``)::

    backend.advance(t); state = backend.read_state()    t: loop time, s since start
    watchdog(state)                                      may switch the loop to braking
    command = controller.tick(state)  (or the brake command)
    backend.send(command); log (state, command, timing, diagnostics)

``realtime=True`` sleeps to each tick's deadline on the wall clock and stamps the tick with the wall time of
its wake-up (after an overrun, the periods already past are skipped); ``realtime=False`` runs as fast as the
backend allows with ``t = k / rate_hz`` (a simulator, or a servo emulator in lock-step).

Watchdog: a state with non-finite values, a servo hardware error, a backend health fault, a state that has
not been fresh for more than ``max_stale_ticks`` periods of loop time (the one staleness threshold, see
``WatchdogConfig``), an invalid command, or an exception from the backend or the controller (any type, from
``advance``, ``read_state``, ``tick`` or ``send``), stops the controller. The loop then brakes: it sends the
last measured good position with zero velocity and stopped wheels for ``brake_time`` s, and then disables
torque (the robot can no longer be trusted). A ``LinkError`` (port gone) cannot be braked through, so the
loop calls ``emergency_stop()`` at once; so it does when the brake command itself cannot be sent, or when
``disable()`` fails. An exception from ``enable()`` cuts torque the same way (some servos may be on).
The cause is in the log's ``/event`` channel and in ``LoopResult`` (``reason``, ``message``, ``error``).

Stopping on request: Ctrl-C (SIGINT) brakes the same way but leaves torque on, holding position; a second
Ctrl-C cuts torque at once. Python delivers signals to the main thread only, so SIGINT is handled only when
``run`` is called from the main thread; from any thread, ``Loop.stop()`` (or setting the ``stop`` event given
to ``run_loop``) brakes like Ctrl-C, and ``Loop.stop(disable=True)`` then turns torque off. The end of
``duration`` leaves the robot on its last command, wheel speeds included, unless
``WatchdogConfig.brake_at_end`` brakes it like Ctrl-C first (the run then ends 'completed', holding).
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

from wbc.backends.backend import Backend
from wbc.errors import InputError, LinkError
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
    """When the loop stops trusting the robot (see the module docstring).

    max_stale_ticks: the one staleness threshold. The loop trips when its state has not been fresh for more
    than ``max_stale_ticks`` periods of loop time, i.e. ``max_stale_ticks / rate_hz`` s. In lock-step this is
    the (max_stale_ticks + 1)-th stale reading in a row; paced, a stale reading that took a timeout to fail
    uses up more than one period, so fewer stale readings trip it (time without a fresh state is what
    matters to a moving robot, not the number of attempts). brake_time: s of braking before torque off.
    brake_at_end: brake for ``brake_time`` when ``duration`` is reached, then hold (torque stays on); off by
    default so a run lasts exactly ``duration`` (on the servo bus the bus watchdog stops the wheels anyway).
    """

    max_stale_ticks: int = 5
    brake_time: float = 0.3
    brake_at_end: bool = False

    def __post_init__(self) -> None:
        if isinstance(self.max_stale_ticks, bool) or not isinstance(self.max_stale_ticks, int) \
                or self.max_stale_ticks < 0:
            raise InputError(f"watchdog.max_stale_ticks = {self.max_stale_ticks!r}: expected an integer >= 0")
        if not (math.isfinite(self.brake_time) and self.brake_time >= 0):
            raise InputError(f"watchdog.brake_time = {self.brake_time!r}: expected a non-negative number of s")

    def stale_limit(self, rate_hz: float) -> float:
        """The staleness threshold in s of loop time at ``rate_hz``."""
        return self.max_stale_ticks / rate_hz


@dataclass(frozen=True)
class LoopConfig:
    """rate_hz: tick rate (Hz). duration: s of loop time to run (None: until Ctrl-C, ``stop`` or a fault).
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
    """How a run ended.

    reason: 'completed' (duration reached) | 'interrupted' (Ctrl-C) | 'stopped' (``Loop.stop``) | 'fault' |
    'link_lost'. message: the cause, naming the call that failed. torque_disabled: torque is off at the end
    (False after 'completed', a Ctrl-C or a plain ``stop()``: the robot holds; False after a fault only when
    even ``emergency_stop`` raised, and ``message`` says so). error: the exception that stopped the run, if
    any (re-raise it for its traceback).
    """

    reason: str
    message: str
    stats: LoopStats
    torque_disabled: bool
    log_path: Path | None
    error: BaseException | None = None


def _percentiles(values: list[float]) -> dict[str, float]:
    if not values:
        return {}
    ms = np.asarray(values) * 1e3
    p50, p95, p99 = np.percentile(ms, [50, 95, 99])
    return {"p50": float(p50), "p95": float(p95), "p99": float(p99), "max": float(ms.max())}


def _state_record(state: RobotState | None) -> dict[str, Any] | None:
    if state is None:
        return None  # the reading itself failed (the cause is in /event)
    return {"t": state.t, "q": state.q, "dq": state.dq, "base_twist": state.base_twist,
            "health": asdict(state.health)}


def _command_record(command: Command) -> dict[str, Any]:
    return {"t": command.t, "q": command.q, "dq": command.dq, "wheel_speeds": command.wheel_speeds,
            "braking": command.braking, "diagnostics": command.diagnostics}


def _describe(where: str, exc: BaseException) -> str:
    return f"{where}: {type(exc).__name__}: {exc}"


_NOT_INSTALLED = object()  # signal.signal returns None for a handler not installed from Python


class Loop:
    """Runs ``controller`` on ``backend`` (connected by the caller) as ``config`` says; see ``run``.

    ``stop``: an event another thread may set to stop the run like ``Loop.stop()``.
    """

    def __init__(self, backend: Backend, controller: TickController, config: LoopConfig,
                 stop: threading.Event | None = None) -> None:
        if not isinstance(controller, TickController):
            raise InputError(f"controller {type(controller).__name__}: has no tick(state) method")
        self.backend = backend
        self.controller = controller
        self.config = config
        self._sigints = 0
        self._stop_event = stop if stop is not None else threading.Event()
        self._stop_disables = False
        self._log: TickLog | None = None
        self._k = 0

    # -- public --------------------------------------------------------------------------------------

    def run(self) -> LoopResult:
        """Enable torque, tick until the duration, Ctrl-C, ``stop`` or a fault, stop safely; return how it
        ended. Nothing the backend or the controller raises escapes (see the module docstring)."""
        cfg = self.config
        log = None
        if cfg.log_path is not None:
            log = self._log = TickLog(cfg.log_path, {"rate_hz": cfg.rate_hz, "realtime": cfg.realtime,
                                               "backend": type(self.backend).__name__,
                                               "joint_names": list(self.backend.joint_names),
                                               "watchdog": {**asdict(cfg.watchdog),
                                                            "stale_limit": cfg.watchdog.stale_limit(cfg.rate_hz)}})
        previous = self._install_sigint()
        try:
            return self._run()
        except BaseException as exc:  # a bug of the loop itself, or KeyboardInterrupt from a foreign handler
            self._cut_torque(0.0, _describe("loop", exc))
            raise
        finally:
            if previous is not _NOT_INSTALLED:
                signal.signal(signal.SIGINT, signal.SIG_DFL if previous is None else previous)
            if log is not None:
                try:
                    log.close()
                except OSError:
                    pass  # every record is flushed already; only the summary is lost (read_log copes)

    def stop(self, disable: bool = False) -> None:
        """Stop the run from any thread: at its next tick the loop brakes for ``brake_time``, then holds with
        torque on (reason 'stopped'), or with ``disable=True`` turns torque off. A stop asked before ``run``
        stops the run at its first tick."""
        self._stop_disables = self._stop_disables or disable
        self._stop_event.set()

    # -- internals -----------------------------------------------------------------------------------

    def _install_sigint(self) -> Any:
        if threading.current_thread() is not threading.main_thread():
            return _NOT_INSTALLED  # signal handlers can only be set in the main thread: use stop()

        def on_sigint(signum: int, frame: Any) -> None:
            self._sigints += 1

        return signal.signal(signal.SIGINT, on_sigint)

    def _event(self, t: float, kind: str, text: str) -> None:
        """Log an event; a log that cannot be written is dropped (the cause stays in the result)."""
        if self._log is None:
            return
        try:
            self._log.write("/event", t, {"k": self._k, "t": t, "event": kind, "message": text})
        except Exception:  # the log must never stop the robot from stopping
            self._log = None

    def _cut_torque(self, t: float, why: str) -> bool:
        """Torque off by ``disable()``, else ``emergency_stop()``; False when both raised."""
        try:
            self.backend.disable()
            return True
        except Exception as exc:  # fall through to the emergency stop
            self._event(t, "disable_failed", f"{why}; {_describe('disable', exc)}")
        try:
            self.backend.emergency_stop()
            return True
        except Exception as exc:
            self._event(t, "emergency_stop_failed", f"{why}; {_describe('emergency_stop', exc)}")
            return False

    def _run(self) -> LoopResult:
        cfg, wd, backend = self.config, self.config.watchdog, self.backend
        period = 1.0 / cfg.rate_hz
        stale_limit = wd.stale_limit(cfg.rate_hz)
        stats = LoopStats()
        latencies: list[float] = []
        jitters: list[float] = []
        start = time.perf_counter()

        def finish(reason: str, message: str, disabled: bool, error: BaseException | None = None) -> LoopResult:
            stats.wall_time = time.perf_counter() - start
            stats.achieved_rate_hz = stats.ticks / stats.wall_time if stats.wall_time > 0 else 0.0
            stats.latency_ms = _percentiles(latencies)
            stats.jitter_ms = _percentiles(jitters)
            log_path = None if self.config.log_path is None else Path(self.config.log_path)
            return LoopResult(reason, message, stats, disabled, log_path, error)

        def emergency(t: float, reason: str, message: str, error: BaseException | None) -> LoopResult:
            try:
                backend.emergency_stop()
                disabled = True
            except Exception as exc:
                disabled = False
                message = f"{message}; {_describe('emergency_stop', exc)}: torque may still be on"
            self._event(t, reason, message)
            return finish(reason, message, disabled, error)

        try:
            reset = getattr(self.controller, "reset", None)
            if callable(reset):
                reset()
        except Exception as exc:  # torque is still off: nothing to stop
            message = _describe("controller.reset", exc)
            self._event(0.0, "fault", message)
            return finish("fault", message, True, exc)
        try:
            backend.enable()
        except LinkError as exc:
            return emergency(0.0, "link_lost", _describe("enable", exc), exc)
        except Exception as exc:  # some servos may be on: cut them all
            message = _describe("enable", exc)
            disabled = self._cut_torque(0.0, message)
            self._event(0.0, "fault", message)
            return finish("fault", message if disabled else f"{message}: torque may still be on", disabled, exc)

        hold_q: np.ndarray | None = None
        last_fresh, stale_run = 0.0, 0
        braking, brake_end = False, math.inf
        reason, message = "completed", ""
        error: BaseException | None = None
        slot = 0  # schedule index: ticks that could not start in their period are skipped, not bunched

        def start_braking(t: float, why: str, text: str, exc: BaseException | None = None) -> None:
            nonlocal braking, brake_end, reason, message, error
            braking, brake_end, reason, message, error = True, t + wd.brake_time, why, text, exc
            self._event(t, why, text)

        self._event(0.0, "start", f"{cfg.rate_hz} Hz, realtime={cfg.realtime}")
        t = 0.0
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
                if not wd.brake_at_end:
                    break
                start_braking(t, "completed", "")  # a moving robot is not left on its last command
            if self._sigints >= 2:
                return emergency(t, "interrupted", "second Ctrl-C: torque cut", None)

            state: RobotState | None = None
            call = "advance"
            try:
                backend.advance(t)
                call = "read_state"
                state = backend.read_state()
            except LinkError as exc:
                return emergency(t, "link_lost", str(exc), exc)
            except Exception as exc:  # brake on the last good reading
                if not braking:
                    start_braking(t, "fault", _describe(call, exc), exc)
            if state is not None:
                stats.comm_errors = max(stats.comm_errors, state.health.comm_errors)
                finite = bool(np.all(np.isfinite(state.q)) and np.all(np.isfinite(state.dq)))
                servo_faults = {j: e for j, e in state.health.servo_errors.items() if e}
                if finite and not state.health.stale and not servo_faults:
                    stale_run, last_fresh = 0, t
                    if not braking:  # the brake holds one position, the last good one before it started
                        hold_q = state.q.copy()
                elif state.health.stale:
                    stale_run += 1
                    stats.stale_ticks += 1
                if not braking:
                    if not finite:
                        start_braking(t, "fault", "non-finite state (NaN or inf)")
                    elif servo_faults:
                        start_braking(t, "fault", f"servo hardware error {servo_faults}")
                    elif t - last_fresh > stale_limit + 1e-9:
                        start_braking(t, "link_lost", f"no fresh state for {t - last_fresh:.3f} s ({stale_run} stale "
                                                      f"readings; limit {stale_limit:.3f} s = max_stale_ticks "
                                                      f"{wd.max_stale_ticks} periods): {state.health.message}")
                    elif not state.health.ok and not state.health.stale:
                        start_braking(t, "fault", f"backend health: {state.health.message}")
            if self._sigints and not braking:
                start_braking(t, "interrupted", "Ctrl-C")
            if self._stop_event.is_set() and not braking:
                start_braking(t, "stopped", "stop requested" + (" (torque off)" if self._stop_disables else ""))
            command = None
            if not braking:
                try:
                    command = self.controller.tick(state)
                    self._check_command(command)
                except Exception as exc:  # a controller bug must not leave the robot moving
                    start_braking(t, "fault", _describe("controller", exc), exc)
            brake_command = braking  # False on the tick whose own command failed to send (it starts the brake)
            if braking:
                if hold_q is None and state is not None:
                    hold_q = np.where(np.isfinite(state.q), state.q, 0.0)
                if hold_q is None:
                    break  # nothing ever measured to hold: torque off at once
                command = Command(t=t, q=hold_q.copy(), dq=np.zeros_like(hold_q), wheel_speeds=np.zeros(2),
                                  braking=True)
            sent = True
            try:
                backend.send(command)
            except LinkError as exc:
                return emergency(t, "link_lost", str(exc), exc)
            except Exception as exc:
                sent = False
                if brake_command:  # the brake cannot be sent: no point waiting out brake_time
                    self._event(t, "brake_failed", _describe("send", exc))
                else:
                    start_braking(t, "fault", _describe("send", exc), exc)
            end = time.perf_counter() - start
            missed = cfg.realtime and end > scheduled + period
            latencies.append(end - wake)
            jitters.append(jitter)
            stats.deadline_misses += missed
            stats.ticks += 1
            if self._log is not None:
                try:
                    self._log.write("/tick", t, {"k": self._k, "t": t, "braking": brake_command,
                                                 "state": _state_record(state), "command": _command_record(command),
                                                 "sent": sent,
                                                 "timing": {"latency": end - wake, "jitter": jitter,
                                                            "missed": missed},
                                                 "backend": backend.diagnostics()})
                except Exception as exc:  # a full disk must not keep the robot moving
                    self._log = None
                    if not braking:
                        start_braking(t, "fault", _describe("tick log", exc), exc)
            self._k += 1
            slot += 1
            if cfg.realtime and end > slot * period:
                late = math.ceil(end / period) - slot
                stats.skipped_ticks += late
                slot += late
            if braking and ((brake_command and not sent) or t >= brake_end - 1e-9):
                break
        disable = reason in ("fault", "link_lost") or (reason == "stopped" and self._stop_disables)
        disabled = self._cut_torque(t, message or reason) if disable else False
        if disable and not disabled:
            message = f"{message}; disable and emergency_stop failed: torque may still be on"
        self._event(t, "stop", f"{reason}: {message}" if message else reason)
        return finish(reason, message, disabled, error)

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


def run_loop(backend: Backend, controller: TickController, config: LoopConfig,
             stop: threading.Event | None = None) -> LoopResult:
    """Run ``controller`` on the connected ``backend``; see ``Loop``. Setting ``stop`` (from any thread) stops
    the run like ``Loop.stop()``."""
    return Loop(backend, controller, config, stop).run()
