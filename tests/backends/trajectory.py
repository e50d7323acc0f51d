"""A small stand-in controller for backend and loop tests: a smooth joint trajectory within limits."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from wbc.backends.backend import Backend
from wbc.state import Command, RobotState

# Per-joint amplitude pattern over the 15 revolute joints (hip, neck, right arm, left arm), rad.
PATTERN = np.array([0.3, 0.2, 0.15, 0.5, 0.3, -0.6, 0.5, 0.4, 0.6, 0.4, -0.6, 0.5, 0.4, 0.6, 0.4])


class TrajectoryController:
    """q(t) = centre + scale·PATTERN·sin(2π f t), kept 0.05 rad inside the backend's limits; fixed wheel speeds.

    The command depends on ``state.t`` only, so two backends given the same clock get the same commands.
    ``hook(k, state)`` runs at each tick (fault injection from inside the loop).
    """

    def __init__(self, backend: Backend, scale: float = 1.0, frequency: float = 1.0,
                 wheels: tuple[float, float] = (2.0, 3.0), hook: Callable[[int, RobotState], None] | None = None):
        self.joints = backend.joint_index
        self.lo = backend.q_min[self.joints] + 0.05
        self.hi = backend.q_max[self.joints] - 0.05
        self.centre = np.clip(backend.robot.q_home[self.joints], self.lo, self.hi)
        self.amplitude = scale * PATTERN
        self.omega = 2 * np.pi * frequency
        self.wheels = np.asarray(wheels, dtype=float)
        self.hook = hook
        self.nq = backend.nq
        self.resets = 0
        self.k = 0

    def reset(self) -> None:
        self.resets += 1
        self.k = 0

    def target(self, t: float) -> np.ndarray:
        q = np.zeros(self.nq)
        q[self.joints] = np.clip(self.centre + self.amplitude * np.sin(self.omega * t), self.lo, self.hi)
        return q

    def tick(self, state: RobotState) -> Command:
        if self.hook is not None:
            self.hook(self.k, state)
        self.k += 1
        q = self.target(state.t)
        dq = np.zeros(self.nq)
        dq[self.joints] = self.amplitude * self.omega * np.cos(self.omega * state.t)
        return Command(t=state.t, q=q, dq=dq, wheel_speeds=self.wheels.copy())
