"""Jerk-limited smoothing of the QP target with Ruckig (architecture.md: one tick, as data).

Each tick one Ruckig update runs from the previous output state (position, velocity, acceleration), with
per-DoF velocity, acceleration and jerk limits; the output after dt is what is commanded.

- ``follow(velocity)`` (what the controller uses): Ruckig's velocity interface toward the QP's target
  velocity Δz/dt. The target velocity is passed through, so a target that moves every tick is tracked
  without stop-and-go (pitfalls.md), and the position is the integral of a jerk-limited velocity.
- ``track(position, velocity)``: the position interface toward the state (z + Δz, Δz/dt). Measured here: a
  target one tick ahead whose acceleration the jerk limit cannot match yet makes the time-optimal profile
  swing back past the start (position steps of alternating sign from rest), so it suits slow targets only.
- ``brake()``: the velocity interface toward zero, a time-optimal jerk-limited stop.

Position limits (Ruckig's community version has none) are kept by a safety filter in ``follow``: after the
update, the time-optimal stop from the new state is computed (one offline Ruckig trajectory); a DoF whose stop
would leave [lower, upper] instead brakes this tick from its previous state. By induction (a stop that was
within the limits stays so as it is followed) the command never crosses a limit
it started inside, and velocity, acceleration and jerk stay Ruckig's, so limits hold for the command itself.
The Ruckig stop is skipped when a closed-form bound on every DoF's stopping excursion already keeps it
strictly inside (``_surely_inside``), so it only runs near a limit; the bound is conservative, so the mask
is the same either way.

A ``guard`` extends the same induction to any other limit on the stop, such as obstacle distances: called
after the update (and after the position filter), it names the DoFs whose stop is unsafe; those brake from
their previous state, and if the guard still objects, every DoF does, which is the stop the previous tick
accepted. ``stop_reach`` bounds each DoF's stop excursion cheaply, so a guard can skip the exact stop when far
from its limit.

Coordinates are whatever the caller chooses (the controller uses [base forward path, base yaw, joints]).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from ruckig import ControlInterface, InputParameter, OutputParameter, Result, Ruckig, Synchronization, Trajectory

from wbc.braking import stop_reach
from wbc.errors import ConfigError

# Ruckig's results that mean the update produced a valid trajectory.
_RUNNING = (Result.Working, Result.Finished)
# Samples of a stop checked by a guard (``stop_path``): the joints' profiles are piecewise cubic with a few
# phases each, so a few samples follow the distance along the stop closely.
STOP_SAMPLES = 8


# guard(smoother, start) -> mask (n,) of the DoFs to brake, or None when the stop from the smoother's state is safe;
# ``start`` (n,) is the position before this step.
Guard = Callable[["Smoother", np.ndarray], "np.ndarray | None"]


class Smoother:
    """Ruckig over ``n`` DoF at period ``dt`` (s); limits (n,) in units of the coordinates per s, s², s³."""

    def __init__(self, dt: float, velocity: np.ndarray, acceleration: np.ndarray, jerk: np.ndarray) -> None:
        limits = [np.asarray(x, dtype=float) for x in (velocity, acceleration, jerk)]
        for label, x in zip(("velocity", "acceleration", "jerk"), limits, strict=True):
            if x.ndim != 1 or x.shape != limits[0].shape or not np.all(np.isfinite(x) & (x > 0)):
                raise ConfigError(f"smoother {label} limits = {x!r}: expected positive finite numbers, one per DoF")
        self.n = limits[0].size
        self.dt = float(dt)
        self.v_max, self.a_max, self.j_max = limits
        self._v_min = -self.v_max
        self._ruckig = Ruckig(self.n, self.dt)
        self._input = InputParameter(self.n)
        self._output = OutputParameter(self.n)
        inp = self._input
        inp.max_velocity, inp.max_acceleration, inp.max_jerk = self.v_max, self.a_max, self.j_max
        # Each DoF reaches its target as fast as it can: only the first dt of the trajectory is used, and
        # time synchronisation would slow every joint down to the slowest one.
        inp.synchronization = Synchronization.No
        inp.target_acceleration = np.zeros(self.n)
        # The offline stop used by the position filter.
        self._stop = InputParameter(self.n)
        stop = self._stop
        stop.max_velocity, stop.max_acceleration, stop.max_jerk = self.v_max, self.a_max, self.j_max
        stop.synchronization = Synchronization.No
        stop.control_interface = ControlInterface.Velocity
        stop.target_velocity = np.zeros(self.n)
        stop.target_acceleration = np.zeros(self.n)
        self._stop_trajectory = Trajectory(self.n)
        self._origin = [0.0] * self.n
        self._offline = Ruckig(self.n)
        # Constants of the stopping-excursion bound of ``_surely_inside``.
        self._inv_2j = 0.5 / self.j_max
        self._reach_a = 1.5 / self.j_max
        self._reach_v = 1.5 / self.a_max
        self._reach_0 = 1.5 * self.a_max / self.j_max
        self._scratch = tuple(np.empty(self.n) for _ in range(3))
        self._inside = np.empty(self.n, dtype=bool)
        self.position = np.zeros(self.n)
        self.velocity = np.zeros(self.n)
        self.acceleration = np.zeros(self.n)
        self._synced = False  # whether the Ruckig input's current state is (position, velocity, acceleration)

    def reset(self, position: np.ndarray, velocity: np.ndarray | None = None) -> None:
        """Start from ``position`` (n,) and ``velocity`` (n,) (default rest), zero acceleration."""
        self.position = np.array(position, dtype=float)
        self.velocity = np.zeros(self.n) if velocity is None else np.array(velocity, dtype=float)
        self.acceleration = np.zeros(self.n)
        self._synced = False

    def _run(self) -> None:
        inp = self._input
        if not self._synced:  # lists: the bindings convert a list ~10x faster than an ndarray
            inp.current_position, inp.current_velocity = self.position.tolist(), self.velocity.tolist()
            inp.current_acceleration = self.acceleration.tolist()
        result = self._ruckig.update(inp, self._output)  # raises RuckigError on invalid input
        if result not in _RUNNING:
            raise RuntimeError(f"ruckig returned {result}")
        out = self._output
        # Fresh arrays every step (callers may keep the previous ones); dtype=float spares numpy's type discovery.
        self.position = np.array(out.new_position, dtype=float)
        self.velocity = np.array(out.new_velocity, dtype=float)
        self.acceleration = np.array(out.new_acceleration, dtype=float)
        out.pass_to_input(inp)  # the new state, copied in C++: cheaper than the three setters
        self._synced = True

    def follow(self, target_velocity: np.ndarray, lower: np.ndarray | None = None,
               upper: np.ndarray | None = None, guard: Guard | None = None) -> np.ndarray:
        """One step toward ``target_velocity`` (n,), clipped into the velocity limits, keeping every DoF's
        time-optimal stop inside [``lower``, ``upper``] (n,) (±inf: unbounded) and, if given, the stop accepted
        by ``guard`` (module docstring). Returns the mask (n,) of the DoFs the filters made brake."""
        inp = self._input
        inp.control_interface = ControlInterface.Velocity
        target = np.minimum(np.maximum(target_velocity, self._v_min), self.v_max)  # np.clip costs 2x more
        inp.target_velocity = target.tolist()
        before = self.position, self.velocity, self.acceleration
        self._run()
        unsafe = np.zeros(self.n, dtype=bool)
        if lower is not None and upper is not None and not self._surely_inside(lower, upper):
            low, high = self.stop_extrema()
            unsafe = (low < lower) | (high > upper)
            if unsafe.any():
                self._brake_from(before, target, unsafe)
        if guard is not None:
            brake = guard(self, before[0])
            if brake is not None:
                unsafe |= brake
                self._brake_from(before, target, unsafe)
                if guard(self, before[0]) is not None:  # braking those DoFs alone is not enough: the whole stop
                    unsafe[:] = True
                    self._brake_from(before, target, unsafe)
        return unsafe

    def _brake_from(self, before: tuple[np.ndarray, np.ndarray, np.ndarray], target: np.ndarray,
                    brake: np.ndarray) -> None:
        """Redo this step from the state ``before`` with the DoFs of the mask ``brake`` (n,) stopping."""
        target[brake] = 0.0
        self._input.target_velocity = target.tolist()
        self.position, self.velocity, self.acceleration = before
        self._synced = False
        self._run()

    def stop_reach(self, out: np.ndarray | None = None) -> np.ndarray:
        """A bound (n,) on the distance each DoF travels (so on its excursion) during the time-optimal stop from
        the current state (``wbc.braking.stop_reach``). ``out``: the array to write (else a new one)."""
        return stop_reach(self.velocity, self.acceleration, self._inv_2j, self._reach_a, self._reach_v,
                          self._reach_0, np.empty(self.n) if out is None else out)

    def _surely_inside(self, lower: np.ndarray, upper: np.ndarray) -> bool:
        """Whether every DoF's time-optimal stop from the current state surely stays strictly inside
        [lower, upper] (n,), by ``stop_reach``."""
        # Every operation writes a reused buffer (no temporaries): this test runs every tick.
        reach, room, other = self._scratch
        self.stop_reach(out=reach)
        # Both sides at once (one comparison, one reduction): reach below the room to the nearer limit.
        np.subtract(self.position, lower, out=room)
        np.minimum(room, np.subtract(upper, self.position, out=other), out=room)
        # count_nonzero: a third of the cost of .all() on a small array; NaN compares False, so not inside.
        return np.count_nonzero(np.less(reach, room, out=self._inside)) == self.n

    def stop_path(self, samples: int = STOP_SAMPLES) -> np.ndarray:
        """Positions (samples + 1, n) along the time-optimal stop from the current state, at evenly spaced times
        of its duration from its start (the current position) to its end."""
        self._plan_stop()
        trajectory = self._stop_trajectory
        times = np.linspace(0.0, trajectory.duration, samples + 1)
        return self.position + np.array([trajectory.at_time(float(t))[0] for t in times], dtype=float)

    def _plan_stop(self) -> None:
        """The time-optimal stop from the current state, planned from position 0: ruckig 0.19's position
        extrema of a velocity-interface trajectory take in position 0 as if it were visited (measured: a stop
        from 0.6 moving up reported a minimum of 0), which a displacement starting at 0 visits anyway."""
        stop = self._stop
        stop.current_position, stop.current_velocity = self._origin, self.velocity.tolist()
        stop.current_acceleration = self.acceleration.tolist()
        self._offline.calculate(stop, self._stop_trajectory)

    def stop_extrema(self) -> tuple[np.ndarray, np.ndarray]:
        """(lowest, highest) position (n,) each of the time-optimal stop from the current state."""
        self._plan_stop()
        extrema = self._stop_trajectory.position_extrema
        return (self.position + np.array([e.min for e in extrema]),
                self.position + np.array([e.max for e in extrema]))

    def track(self, target_position: np.ndarray, target_velocity: np.ndarray) -> None:
        """One step toward the state (``target_position``, ``target_velocity``), both (n,)."""
        inp = self._input
        inp.control_interface = ControlInterface.Position
        inp.target_position = target_position
        inp.target_velocity = np.clip(target_velocity, -self.v_max, self.v_max)
        self._run()

    def brake(self) -> None:
        """One step of a jerk-limited stop (velocity and acceleration toward zero)."""
        self.follow(np.zeros(self.n))


class JointMove:
    """A time-synchronised, jerk-limited move at rest from ``start`` to ``goal`` (n,), planned offline by
    Ruckig within the limits (n,) (units per s, s², s³); ``duration`` s; ``at(t)`` (position, velocity) (n,)
    each at time t (s), held at the ends outside [0, duration]. Used to bring a robot to where a scenario's
    phase starts."""

    def __init__(self, start: np.ndarray, goal: np.ndarray, velocity: np.ndarray, acceleration: np.ndarray,
                 jerk: np.ndarray) -> None:
        start, goal = np.asarray(start, dtype=float), np.asarray(goal, dtype=float)
        n = start.size
        inp = InputParameter(n)
        inp.current_position, inp.target_position = start.tolist(), goal.tolist()
        inp.current_velocity = inp.current_acceleration = inp.target_velocity = inp.target_acceleration = [0.0] * n
        inp.max_velocity, inp.max_acceleration, inp.max_jerk = (np.asarray(x, dtype=float).tolist()
                                                                for x in (velocity, acceleration, jerk))
        self._trajectory = Trajectory(n)
        result = Ruckig(n).calculate(inp, self._trajectory)
        if result not in _RUNNING:
            raise ConfigError(f"JointMove: Ruckig could not plan the move ({result})")
        self.duration = float(self._trajectory.duration)
        self.start, self.goal = start, goal

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(position, velocity) (n,) at time t (s)."""
        position, velocity, _ = self._trajectory.at_time(min(max(float(t), 0.0), self.duration))
        return np.asarray(position, dtype=float), np.asarray(velocity, dtype=float)
