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

Coordinates are whatever the caller chooses (the controller uses [base forward path, base yaw, joints]).
"""

from __future__ import annotations

import numpy as np
from ruckig import ControlInterface, InputParameter, OutputParameter, Result, Ruckig, Synchronization

from wbc.errors import ConfigError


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
        self._ruckig = Ruckig(self.n, self.dt)
        self._input = InputParameter(self.n)
        self._output = OutputParameter(self.n)
        inp = self._input
        inp.max_velocity, inp.max_acceleration, inp.max_jerk = self.v_max, self.a_max, self.j_max
        # Each DoF reaches its target as fast as it can: only the first dt of the trajectory is used, and
        # time synchronisation would slow every joint down to the slowest one.
        inp.synchronization = Synchronization.No
        inp.target_acceleration = np.zeros(self.n)
        self.position = np.zeros(self.n)
        self.velocity = np.zeros(self.n)
        self.acceleration = np.zeros(self.n)

    def reset(self, position: np.ndarray, velocity: np.ndarray | None = None) -> None:
        """Start from ``position`` (n,) and ``velocity`` (n,) (default rest), zero acceleration."""
        self.position = np.array(position, dtype=float)
        self.velocity = np.zeros(self.n) if velocity is None else np.array(velocity, dtype=float)
        self.acceleration = np.zeros(self.n)

    def _run(self) -> None:
        inp = self._input
        inp.current_position, inp.current_velocity = self.position, self.velocity
        inp.current_acceleration = self.acceleration
        result = self._ruckig.update(inp, self._output)  # raises RuckigError on invalid input
        if result not in (Result.Working, Result.Finished):
            raise RuntimeError(f"ruckig returned {result}")
        out = self._output
        self.position = np.array(out.new_position)
        self.velocity = np.array(out.new_velocity)
        self.acceleration = np.array(out.new_acceleration)

    def follow(self, target_velocity: np.ndarray) -> None:
        """One step toward ``target_velocity`` (n,), clipped into the velocity limits."""
        inp = self._input
        inp.control_interface = ControlInterface.Velocity
        inp.target_velocity = np.clip(target_velocity, -self.v_max, self.v_max)
        self._run()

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

    def hold(self, index: np.ndarray, position: np.ndarray) -> None:
        """Put DoFs ``index`` at rest at ``position`` (the controller's last guard at a hard limit)."""
        self.position[index] = position
        self.velocity[index] = 0.0
        self.acceleration[index] = 0.0
