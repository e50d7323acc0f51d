"""Shared fixtures: the robot model, random configurations within limits, central finite differences."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import settings

from wbc.obstacles import Obstacle
from wbc.robot import RobotModel
from wbc.scene import Scene

# Property tests draw the same examples on every run and machine (no example database, derandomised):
# CI must not fail by chance, and a failure found once must reproduce from the test alone.
settings.register_profile("wbc", derandomize=True, database=None, print_blob=True)
settings.load_profile("wbc")


@pytest.fixture(scope="session")
def robot() -> RobotModel:
    return RobotModel("humanoid15")


@pytest.fixture(scope="session")
def table_scene(robot) -> Scene:
    """A table 15 cm below and ahead of the left hand at home (the controller tests' obstacle)."""
    robot.update(robot.q_home)
    p = robot.position(robot.hand_frame("left"))
    table = Obstacle("table", "box", np.array([p[0] + 0.15, 0.0, p[2] - 0.15]), np.array([0.25, 0.5, 0.02]))
    return Scene(robot, [table])


def random_q(robot: RobotModel, rng: np.random.Generator, margin: float = 0.05) -> np.ndarray:
    """A configuration strictly inside the joint limits (base pose within ±2 m and ±π)."""
    lo = np.where(np.isfinite(robot.limits.q_min), robot.limits.q_min + margin, -2.0)
    hi = np.where(np.isfinite(robot.limits.q_max), robot.limits.q_max - margin, 2.0)
    lo[2], hi[2] = -np.pi, np.pi
    return rng.uniform(lo, hi)


def at_columns(robot, q0: np.ndarray, cols: np.ndarray,
               f: Callable[[], np.ndarray]) -> Callable[[np.ndarray], np.ndarray]:
    """x ↦ f() evaluated after ``robot.update`` at q0 with the entries ``cols`` replaced by x (for
    ``central_difference`` over a chain's joints)."""

    def at(x: np.ndarray) -> np.ndarray:
        q = q0.copy()
        q[cols] = x
        robot.update(q)
        return f()

    return at


def central_difference(f: Callable[[np.ndarray], np.ndarray], x: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """∂f/∂x by central differences; output shape f(x).shape + (len(x),)."""
    x = np.asarray(x, dtype=float)
    columns = []
    for k in range(x.size):
        e = np.zeros_like(x)
        e[k] = h
        columns.append((np.asarray(f(x + e)) - np.asarray(f(x - e))) / (2 * h))
    return np.stack(columns, axis=-1)
