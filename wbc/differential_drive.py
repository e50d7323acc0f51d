"""Differential-drive kinematics of the wheeled base (two driven wheels, two passive casters).

The base frame has x forward and the wheels on its y axis. A planar base velocity in world axes
(ẋ, ẏ, ψ̇) is admissible only if its lateral component in the base frame is zero:
``-sin(ψ)·ẋ + cos(ψ)·ẏ = 0`` (the non-holonomic constraint).
"""

from __future__ import annotations

import math

import numpy as np

from wbc.robot import BaseGeometry


def heading(yaw: float) -> tuple[float, float]:
    """The base's forward axis (cos ψ, sin ψ) in world axes at yaw ψ (rad)."""
    return math.cos(yaw), math.sin(yaw)


def to_forward(yaw: float, x: float, y: float) -> float:
    """The forward component cos ψ·x + sin ψ·y of a world-frame planar vector (x, y) (a velocity or a step)."""
    c, s = heading(yaw)
    return c * x + s * y


def to_world(yaw: float, forward: float) -> tuple[float, float]:
    """The world-frame (x, y) of ``forward`` along the heading ψ: (forward·cos ψ, forward·sin ψ)."""
    c, s = heading(yaw)
    return forward * c, forward * s


def base_twist_from_world(yaw: float | np.ndarray, dxy_yaw: np.ndarray) -> np.ndarray:
    """Base-frame [forward, lateral, yaw rate] from world-frame [ẋ, ẏ, ψ̇]: yaw a float and (3,) -> (3,), or
    yaw (k,) and (3, k) -> (3, k)."""
    c, s = np.cos(yaw), np.sin(yaw)
    dx, dy, dyaw = dxy_yaw
    return np.array([c * dx + s * dy, -s * dx + c * dy, dyaw])


def lateral_row(yaw: float) -> np.ndarray:
    """Row a (3,) with a·[ẋ, ẏ, ψ̇] = lateral velocity of the base in its own frame (must be 0)."""
    c, s = heading(yaw)
    return np.array([-s, c, 0.0])


def wheel_speeds(forward: float, yaw_rate: float, base: BaseGeometry) -> np.ndarray:
    """[left, right] wheel angular speeds (rad/s) for a forward speed (m/s) and a yaw rate (rad/s)."""
    half, radius = 0.5 * base.track_width, base.wheel_radius
    # Divided before the array is built: for floats, one numpy call instead of two.
    return np.array([(forward - half * yaw_rate) / radius, (forward + half * yaw_rate) / radius])


def twist_from_wheel_speeds(wheels: np.ndarray, base: BaseGeometry) -> np.ndarray:
    """[forward speed (m/s), yaw rate (rad/s)] from [left, right] wheel speeds (rad/s)."""
    left, right = np.asarray(wheels, dtype=float) * base.wheel_radius
    return np.array([0.5 * (left + right), (right - left) / base.track_width])


def base_speed_limits(forward_max: float, yaw_rate_max: float, base: BaseGeometry) -> tuple[float, float]:
    """The largest box |v| ≤ v_max, |ω| ≤ ω_max (m/s, rad/s) inside both the given limits and the wheels' limit.

    A wheel turns at (v ∓ (b/2)ω)/r, so every corner of the box is within the wheel speed limit iff
    v_max + (b/2)·ω_max ≤ r·ω_wheel (pitfalls.md: two limits each within it can still add up beyond it). Both
    limits are scaled down by the same factor until that holds, keeping their ratio."""
    wheel = base.wheel_radius * base.max_wheel_speed
    scale = min(1.0, wheel / (forward_max + 0.5 * base.track_width * yaw_rate_max))
    return forward_max * scale, yaw_rate_max * scale
