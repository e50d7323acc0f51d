"""Hand paths for the planner and the tracker (method.md 7, 13): time-scaled splines and rounded polylines, the
desired major axis along them, path files, the obstacle detour and the reachability check.

A path is a ``PathSamples``: one hand's positions, velocities, accelerations and desired major axes in world
axes (m, s), at a uniform period dt from t = 0.

Geometry first, then time. A curve p(s) parametrised by its arc length s ∈ [0, L] (m) is either a cubic spline
through waypoints (scipy ``CubicSpline`` over the chord-length parameter, not-a-knot ends) or straight segments
whose interior corners are circular arcs tangent to both segments. Its speed profile v(s) = ṡ (m/s) lives on an
arc-length grid of step ≤ ``PROFILE_STEP``:

    v ≤ speed,   v ≤ sqrt(acceleration / κ)   (κ the largest curvature of the grid point's cells, 1/m),
    v(0) = v(L) = 0,   |d(v²)/ds| ≤ 2·acceleration   (one forward and one backward pass),

with s̈ constant within each grid cell, so ṡ ≤ speed, |s̈| ≤ acceleration (tangential) and κṡ² ≤ acceleration
(centripetal) hold at every instant, not only at the grid points; the total acceleration is at most
√2·acceleration. The duration is rounded up to whole periods by slowing the profile uniformly (by less than one
period in the duration), so the last sample is the path's end, at rest. Then ṗ = p′(s)ṡ and
p̈ = p′(s)s̈ + p″(s)ṡ², p′ the unit tangent and p″ the curvature vector.

Desired axis (method.md 7, decision 11.6): the unit tangent ṗ/‖ṗ‖ by default (at rest, the curve's tangent, or
for sampled paths the nearest moving sample's), or given per waypoint and interpolated along the arc length by
normalised linear interpolation, or per sample in a file. An axis has no sign: each sample's is flipped to agree
with the previous one, so the axis is continuous, and ``axis_rate`` is its numerical derivative.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import mujoco
import numpy as np
from scipy.integrate import cumulative_trapezoid
from scipy.interpolate import CubicSpline

from wbc.errors import ConfigError, InputError
from wbc.fields import Fields, integer, number, numbers_of, parse_json, read_text, shown
from wbc.ik import HandProblem, solve_ik
from wbc.obstacles import SHAPES, Obstacle
from wbc.robot import RobotModel

PROFILE_STEP = 1e-4  # m: the largest arc-length step of the speed profile's grid
PROFILE_CELLS = 2000  # the fewest cells of that grid
REST_SPEED = 1e-9  # m/s: a sample slower than this is at rest (it has no tangent of its own)
PROBE_RADIUS = 1e-3  # m: the probe sphere of the point distance queries (added back to their distances)
CSV_COLUMNS = ("t", "x", "y", "z", "ax", "ay", "az")
# The hand workspace of ``random_path``: x forward, the lateral coordinate (y for the left hand, −y for the
# right), z up; metres, world axes (at home the hands are at x = 0.41, |y| = 0.20, z = 1.01).
WORKSPACE = ((0.25, 0.55), (0.0, 0.45), (0.85, 1.25))


@dataclass(frozen=True)
class PathSamples:
    """A hand path sampled at a uniform period: N samples, M blended corners.

    t (N,) s, k·dt from 0; ``dt`` s; position (N, 3) m, velocity (N, 3) m/s, acceleration (N, 3) m/s², world
    axes; axis (N, 3) unit desired major axis, sign-continuous; axis_rate (N, 3) 1/s, d axis/dt; corners (M,) s,
    the times of the blended corners' arc midpoints (empty for none); name, for messages.
    """

    t: np.ndarray
    dt: float
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    axis: np.ndarray
    axis_rate: np.ndarray
    corners: np.ndarray
    name: str

    def __post_init__(self) -> None:
        n = self.t.shape[0] if self.t.ndim == 1 else 0
        for field in ("position", "velocity", "acceleration", "axis", "axis_rate"):
            if getattr(self, field).shape != (n, 3) or n < 2:
                raise InputError(f"{self.name}: {field} has shape {getattr(self, field).shape}, expected "
                                 f"({n}, 3) with at least 2 samples (t has shape {self.t.shape})")

    @property
    def duration(self) -> float:
        """The time of the last sample, s."""
        return float(self.t[-1])

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(position (3,) m, velocity (3,) m/s, unit axis (3,)) at time t (s), linearly interpolated between
        samples (position error ≤ |p̈|dt²/8); before the start and after the end, the end's position and axis
        at zero velocity."""
        t = number(t, "t", finite=True, error=InputError)
        x = t / self.dt
        last = self.t.size - 1
        if x < 0.0 or x >= last:
            end = 0 if x < 0.0 else last
            return self.position[end].copy(), np.zeros(3), self.axis[end].copy()
        i = int(x)
        w = x - i
        return ((1.0 - w) * self.position[i] + w * self.position[i + 1],
                (1.0 - w) * self.velocity[i] + w * self.velocity[i + 1], _nlerp(self.t, self.axis, np.array([t]))[0])

    def window(self, t: float, horizon: float) -> np.ndarray:
        """The desired axes (H, 3) at t + k·dt, k = 1..H, H = round(horizon/dt) (s): the preview of the
        alignment task (``EllipsoidAlignmentTask.set_direction``), clamped at the end."""
        count = round(number(horizon, "horizon", at_least=0.0, error=InputError) / self.dt)
        return np.array([self.at(t + k * self.dt)[2] for k in range(1, count + 1)]).reshape(count, 3)


# -- curves by arc length -------------------------------------------------------------------------------

Piece = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]


class _SplineCurve:
    """The not-a-knot ``CubicSpline`` p(u) through waypoints (K, 3) m over the chord-length parameter u, by arc
    length: ``length`` L m, ``knots`` (K,) the waypoints' arc lengths, ``corners`` (0,); ``evaluate``."""

    def __init__(self, waypoints: np.ndarray) -> None:
        knots_u = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(waypoints, axis=0), axis=1))))
        self.spline = CubicSpline(knots_u, waypoints, bc_type="not-a-knot")
        self._u = np.linspace(0.0, knots_u[-1], max(PROFILE_CELLS, math.ceil(knots_u[-1] / PROFILE_STEP)) + 1)
        rate = np.linalg.norm(self.spline(self._u, 1), axis=1)  # ds/du
        if rate.min() < 1e-6:
            raise InputError(f"waypoints: the spline through them has a cusp at "
                             f"{self.spline(self._u[rate.argmin()]).round(4).tolist()} (ds/du = {rate.min():.2g})")
        self._s = cumulative_trapezoid(rate, self._u, initial=0.0)
        self.length = float(self._s[-1])
        self.knots = np.interp(knots_u, self._u, self._s)
        self.corners = np.zeros(0)

    def evaluate(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """p (n, 3) m, the unit tangent dp/ds (n, 3) and the curvature vector d²p/ds² (n, 3) 1/m at s (n,) m."""
        u = np.interp(s, self._s, self._u)
        d1, d2 = self.spline(u, 1), self.spline(u, 2)
        rate = np.linalg.norm(d1, axis=1, keepdims=True)
        tangent = d1 / rate
        return self.spline(u), tangent, (d2 - tangent * np.sum(tangent * d2, axis=1, keepdims=True)) / rate**2


def _line(start: np.ndarray, direction: np.ndarray) -> Piece:
    def piece(sigma: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = sigma.size
        return start + sigma[:, None] * direction, np.tile(direction, (n, 1)), np.zeros((n, 3))

    return piece


def _arc(start: np.ndarray, d_in: np.ndarray, normal: np.ndarray, radius: float) -> Piece:
    """The arc from ``start`` leaving along the unit ``d_in`` and bending toward the unit ``normal`` ⊥ d_in:
    p(σ) = c + r(d_in sin θ − n cos θ), θ = σ/r, c = start + r·n."""
    centre = start + radius * normal

    def piece(sigma: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        theta = (sigma / radius)[:, None]
        c, s = np.cos(theta), np.sin(theta)
        return (centre + radius * (d_in * s - normal * c), d_in * c + normal * s,
                (normal * c - d_in * s) / radius)

    return piece


class _PolylineCurve:
    """Straight segments through waypoints (K, 3) m with each interior corner replaced by a circular arc of
    ``radius`` m tangent to both segments, by arc length: ``length``, ``knots`` (K,) the ends' and the arcs'
    midpoints' arc lengths, ``corners`` (M,) the arcs' midpoints' (straight-through waypoints have no arc);
    ``evaluate``."""

    def __init__(self, waypoints: np.ndarray, radius: float) -> None:
        segment = np.diff(waypoints, axis=0)
        lengths = np.linalg.norm(segment, axis=1)
        direction = segment / lengths[:, None]
        K = len(waypoints)
        turn = np.zeros(K)  # the turn angle at each waypoint, rad (0 at the ends)
        turn[1:-1] = np.arccos(np.clip(np.sum(direction[:-1] * direction[1:], axis=1), -1.0, 1.0))
        reverse = np.flatnonzero(turn > math.pi - 1e-6)
        if reverse.size:
            k = int(reverse[0])
            raise InputError(f"waypoints[{k}] = {waypoints[k].tolist()}: the path reverses there; no arc blends "
                             f"a 180° turn")
        tangent_length = radius * np.tan(turn / 2.0)  # from the corner to each end of its arc, m
        for i in range(K - 1):  # segment i runs from waypoint i to i + 1 and must hold both ends' arcs
            if tangent_length[i] + tangent_length[i + 1] > lengths[i] + 1e-12:
                k = i if tangent_length[i] >= tangent_length[i + 1] else i + 1
                raise InputError(f"blend_radius = {radius}: does not fit at corner {k} (waypoints[{k}] = "
                                 f"{waypoints[k].tolist()}, turn {math.degrees(turn[k]):.1f}°): segment "
                                 f"{i}-{i + 1} is {lengths[i]:.4g} m long, its corners' arcs need "
                                 f"{tangent_length[i]:.4g} + {tangent_length[i + 1]:.4g} m of it")
        self._starts: list[float] = []
        self._pieces: list[Piece] = []
        knots, corners = [0.0], []
        s = 0.0
        for i in range(K - 1):
            start = waypoints[i] + direction[i] * tangent_length[i]
            straight = lengths[i] - tangent_length[i] - tangent_length[i + 1]
            self._starts.append(s)
            self._pieces.append(_line(start, direction[i]))
            s += straight
            k = i + 1
            if k < K - 1 and turn[k] >= 1e-9:
                bend = direction[k] - direction[i] * (direction[k] @ direction[i])
                self._starts.append(s)
                self._pieces.append(_arc(start + straight * direction[i], direction[i],
                                         bend / np.linalg.norm(bend), radius))
                corners.append(s + radius * turn[k] / 2.0)
                knots.append(corners[-1])
                s += radius * turn[k]
            elif k < K - 1:  # straight through: no arc
                knots.append(s)
        self.length = s
        self.knots = np.array([*knots, s])
        self.corners = np.array(corners)

    def evaluate(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """p (n, 3) m, the unit tangent (n, 3) and the curvature vector (n, 3) 1/m at s (n,) m."""
        s = np.asarray(s, dtype=float)
        index = np.clip(np.searchsorted(self._starts, s, side="right") - 1, 0, len(self._pieces) - 1)
        out = np.zeros((3, s.size, 3))
        for k, (start, piece) in enumerate(zip(self._starts, self._pieces, strict=True)):
            mask = index == k
            out[:, mask] = piece(s[mask] - start)
        return out[0], out[1], out[2]


Curve = _SplineCurve | _PolylineCurve


# -- time scaling ---------------------------------------------------------------------------------------

class _Profile:
    """The speed profile of a curve (module docstring) on its arc-length grid ``s`` (n,) m: ``v`` (n,) m/s, the
    cell accelerations ``a`` (n − 1,) m/s², the grid's times ``time`` (n,) s of the unslowed profile, and the
    slow-down ``scale`` ≤ 1 that puts the end on a whole period: profile time = scale·path time."""

    def __init__(self, curve: Curve, speed: float, acceleration: float, dt: float) -> None:
        self.s = np.linspace(0.0, curve.length, max(PROFILE_CELLS, math.ceil(curve.length / PROFILE_STEP)) + 1)
        kappa = np.linalg.norm(curve.evaluate(self.s)[2], axis=1)
        cell = np.maximum(kappa[:-1], kappa[1:])
        kappa = np.maximum(np.concatenate((cell[:1], cell)), np.concatenate((cell, cell[-1:])))
        # min(speed, sqrt(a/κ)) without dividing by κ = 0
        v = np.sqrt(acceleration / np.maximum(kappa, acceleration / speed**2)).tolist()
        v[0] = v[-1] = 0.0
        reach = 2.0 * acceleration * (self.s[1] - self.s[0])  # the most v² may change over a cell
        for i in range(1, len(v)):
            v[i] = min(v[i], math.sqrt(v[i - 1] ** 2 + reach))
        for i in range(len(v) - 2, -1, -1):
            v[i] = min(v[i], math.sqrt(v[i + 1] ** 2 + reach))
        self.v = np.array(v)
        ds = np.diff(self.s)
        self.a = (self.v[1:] ** 2 - self.v[:-1] ** 2) / (2.0 * ds)
        self.time = np.concatenate(([0.0], np.cumsum(2.0 * ds / (self.v[:-1] + self.v[1:]))))
        periods = max(1, math.ceil(self.time[-1] / dt - 1e-9))
        self.t = np.arange(periods + 1) * dt
        self.scale = self.time[-1] / (periods * dt)

    def along(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """s (N,) m, ṡ (N,) m/s, s̈ (N,) m/s² at the sample times ``t``."""
        tau = self.t * self.scale
        i = np.clip(np.searchsorted(self.time, tau, side="right") - 1, 0, self.a.size - 1)
        tau = tau - self.time[i]
        s = np.clip(self.s[i] + self.v[i] * tau + 0.5 * self.a[i] * tau**2, 0.0, self.s[-1])
        rate = np.maximum(self.v[i] + self.a[i] * tau, 0.0)
        return s, self.scale * rate, self.scale**2 * self.a[i]

    def time_at(self, s: np.ndarray) -> np.ndarray:
        """The path times (n,) s at which the profile passes the arc lengths s (n,) m (0 < s)."""
        i = np.clip(np.searchsorted(self.s, s, side="right") - 1, 0, self.a.size - 1)
        ds = s - self.s[i]
        tau = 2.0 * ds / (self.v[i] + np.sqrt(self.v[i] ** 2 + 2.0 * self.a[i] * ds))
        return (self.time[i] + tau) / self.scale


# -- axes -----------------------------------------------------------------------------------------------

def _continuous(axis: np.ndarray) -> np.ndarray:
    """The unit axes (N, 3), each flipped to agree with the one before (axes have no sign)."""
    agree = np.sign(np.sum(axis[1:] * axis[:-1], axis=1))
    flips = np.cumprod(np.concatenate(([1.0], np.where(agree == 0.0, 1.0, agree))))
    return axis * flips[:, None]


def _unit_rows(vectors: np.ndarray, label: Callable[[int], str], error: type[Exception]) -> np.ndarray:
    """The rows of ``vectors`` (n, 3) normalised; a zero row i is an ``error`` naming ``label(i)``."""
    norm = np.linalg.norm(vectors, axis=1)
    zero = np.flatnonzero(~(norm > 1e-12))
    if zero.size:
        i = int(zero[0])
        raise error(f"{label(i)} = {vectors[i].tolist()}: a zero-length axis has no direction")
    return vectors / norm[:, None]


def _nlerp(knots: np.ndarray, axes: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Normalised linear interpolation (n, 3) at x (n,) of the unit, sign-continuous ``axes`` (K, 3) at the
    increasing ``knots`` (K,), clamped at the ends (neighbours agree in sign, so no blend is near zero)."""
    i = np.clip(np.searchsorted(knots, x, side="right") - 1, 0, knots.size - 2)
    w = np.clip((x - knots[i]) / (knots[i + 1] - knots[i]), 0.0, 1.0)[:, None]
    blend = (1.0 - w) * axes[i] + w * axes[i + 1]
    return blend / np.linalg.norm(blend, axis=1, keepdims=True)


def _tangent(velocity: np.ndarray) -> np.ndarray:
    """ṗ/‖ṗ‖ (N, 3) of sampled velocities (N, 3) m/s; a sample at rest takes its nearest moving sample's."""
    speed = np.linalg.norm(velocity, axis=1)
    moving = np.flatnonzero(speed > REST_SPEED)
    if moving.size == 0:
        raise InputError("the path never moves: it has no tangent for a desired axis")
    index = np.arange(speed.size)
    j = np.searchsorted(moving, index)
    left, right = moving[np.maximum(j - 1, 0)], moving[np.minimum(j, moving.size - 1)]
    nearest = np.where(np.abs(index - left) <= np.abs(right - index), left, right)
    return velocity[nearest] / speed[nearest, None]


def _samples(t: np.ndarray, dt: float, position: np.ndarray, velocity: np.ndarray, acceleration: np.ndarray,
             axis: np.ndarray, corners: np.ndarray, name: str) -> PathSamples:
    """The ``PathSamples`` of these arrays, the axis made sign-continuous and differentiated."""
    axis = _continuous(axis)
    return PathSamples(t, dt, position, velocity, acceleration, axis, np.gradient(axis, dt, axis=0), corners, name)


# -- paths from waypoints -------------------------------------------------------------------------------

def _waypoints(waypoints: Any) -> np.ndarray:
    """``waypoints`` as a finite (K, 3) array, K ≥ 2, no two consecutive ones equal; else ``InputError``."""
    points = np.asarray(waypoints, dtype=float)
    if points.ndim != 2 or points.shape[1] != 3 or points.shape[0] < 2:
        raise InputError(f"waypoints: shape {points.shape}, expected (K, 3) with K ≥ 2 (m)")
    bad = np.flatnonzero(~np.all(np.isfinite(points), axis=1))
    if bad.size:
        raise InputError(f"waypoints[{bad[0]}] = {points[bad[0]].tolist()}: not finite")
    same = np.flatnonzero(np.linalg.norm(np.diff(points, axis=0), axis=1) < 1e-9)
    if same.size:
        k = int(same[0]) + 1
        raise InputError(f"waypoints[{k}] = {points[k].tolist()}: equals waypoints[{k - 1}]")
    return points


def _path(curve: Curve, speed: float, acceleration: float, dt: float, axes: Any, name: str) -> PathSamples:
    """The time-scaled samples of ``curve`` (module docstring), axes per waypoint (K, 3) or None (tangent)."""
    speed = number(speed, "speed", above=0.0, error=InputError)
    acceleration = number(acceleration, "acceleration", above=0.0, error=InputError)
    dt = number(dt, "dt", above=0.0, error=InputError)
    profile = _Profile(curve, speed, acceleration, dt)
    s, rate, rate_dot = profile.along()
    position, tangent, curvature = curve.evaluate(s)
    if axes is None:
        axis = tangent
    else:
        given = np.asarray(axes, dtype=float)
        if given.shape != (curve.knots.size, 3) or not np.all(np.isfinite(given)):
            raise InputError(f"axes: shape {given.shape}, expected ({curve.knots.size}, 3) finite (one per waypoint)")
        axis = _nlerp(curve.knots, _continuous(_unit_rows(given, lambda i: f"axes[{i}]", InputError)), s)
    return _samples(profile.t, dt, position, tangent * rate[:, None],
                    tangent * rate_dot[:, None] + curvature * rate[:, None] ** 2, axis,
                    profile.time_at(curve.corners), name)


def spline_path(waypoints: np.ndarray, speed: float = 0.1, acceleration: float = 0.5, dt: float = 0.01,
                axes: np.ndarray | None = None, name: str = "spline") -> PathSamples:
    """The not-a-knot cubic spline through ``waypoints`` (K, 3) m over the chord-length parameter, time-scaled
    with cruise ``speed`` m/s and ``acceleration`` m/s² from rest to rest, sampled every ``dt`` s (module
    docstring); ``axes`` (K, 3): desired axes at the waypoints (default: the tangent)."""
    return _path(_SplineCurve(_waypoints(waypoints)), speed, acceleration, dt, axes, name)


def polyline_path(waypoints: np.ndarray, blend_radius: float = 0.02, speed: float = 0.1, acceleration: float = 0.5,
                  dt: float = 0.01, axes: np.ndarray | None = None, name: str = "polyline") -> PathSamples:
    """Straight segments through ``waypoints`` (K, 3) m, each interior corner replaced by a circular arc of
    ``blend_radius`` m tangent to both segments (``InputError`` naming the corner if it does not fit), time-scaled
    like ``spline_path``; ``corners`` are the times of the arcs' midpoints, where ``axes`` (K, 3) sit for the
    interior waypoints."""
    radius = number(blend_radius, "blend_radius", above=0.0, error=InputError)
    return _path(_PolylineCurve(_waypoints(waypoints), radius), speed, acceleration, dt, axes, name)


# -- files ----------------------------------------------------------------------------------------------

Place = Callable[[str, int], str]  # (field, sample index) -> where it is in the file, e.g. 'line 3: t' or 't[1]'


def _dense(path: str, t: np.ndarray, position: np.ndarray, axis: np.ndarray | None, place: Place,
           dt: float, name: str) -> PathSamples:
    """The samples of a file's dense path t (N,) s, positions (N, 3) m, axes (N, 3) or None (``load_path``);
    ``path`` names the file in messages."""
    if t.size < 2:
        raise ConfigError(f"{path}: {t.size} sample(s): a path needs at least 2")
    if t[0] != 0.0:
        raise ConfigError(f"{path}: {place('t', 0)} = {float(t[0])!r}: the first sample must be at t = 0")
    back = np.flatnonzero(np.diff(t) <= 0.0)
    if back.size:
        i = int(back[0]) + 1
        raise ConfigError(f"{path}: {place('t', i)} = {float(t[i])!r}: not after {place('t', i - 1)} = "
                          f"{float(t[i - 1])!r} (t must increase strictly)")
    if axis is not None:
        axis = _continuous(_unit_rows(axis, lambda i: f"{path}: {place('axis', i)}", ConfigError))
    spline = CubicSpline(t, position, bc_type="not-a-knot")
    grid = np.arange(max(1, math.ceil(t[-1] / dt - 1e-9)) + 1) * dt
    at = np.minimum(grid, t[-1])
    velocity = spline(at, 1)
    try:
        axis = _tangent(velocity) if axis is None else _nlerp(t, axis, at)
    except InputError as exc:
        raise ConfigError(f"{path}: {exc}") from None
    return _samples(grid, dt, spline(at), velocity, spline(at, 2), axis, np.zeros(0), name)


def _read_csv(path: Path, text: str, dt: float) -> PathSamples:
    """A CSV path file (``load_path``)."""
    lines = text.splitlines()
    header = lines[0].strip() if lines else ""
    columns = tuple(header.split(","))
    if columns not in (CSV_COLUMNS[:4], CSV_COLUMNS):
        raise ConfigError(f"{path}: line 1: header {shown(header)}: expected exactly "
                          f"{','.join(CSV_COLUMNS[:4])!r} or {','.join(CSV_COLUMNS)!r}")
    rows, line_of = [], []
    for line_number, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        cells = line.split(",")
        if len(cells) != len(columns):
            raise ConfigError(f"{path}: line {line_number}: {len(cells)} values {shown(line)}, expected "
                              f"{len(columns)} ({header})")
        row = []
        for column, cell in zip(columns, cells, strict=True):
            try:
                value = float(cell)
            except ValueError:
                value = math.nan
            if not math.isfinite(value):
                raise ConfigError(f"{path}: line {line_number}: {column} = {shown(cell.strip())}: "
                                  f"expected a finite number")
            row.append(value)
        rows.append(row)
        line_of.append(line_number)
    data = np.array(rows).reshape(len(rows), len(columns))
    return _dense(str(path), data[:, 0], data[:, 1:4], data[:, 4:] if len(columns) == 7 else None,
                  lambda field, i: f"line {line_of[i]}: {field}", dt, path.stem)


def _read_json(path: Path, text: str, dt: float) -> PathSamples:
    """A JSON path file, dense or of waypoints (``load_path``)."""
    return parse_path(parse_json(text, str(path)), str(path), path.stem, dt)


def parse_path(data: Any, source: str, name: str, dt: float = 0.01) -> PathSamples:
    """A path from parsed data laid out as a JSON path file (``load_path``), e.g. a table of a scenario file;
    ``source`` names where it is in messages, ``name`` names the path."""
    top = Fields(data, source)
    path = source

    def vectors(key: str) -> np.ndarray:
        value = top.get(key)
        if not isinstance(value, list) or not value:
            raise top.error(key, "a non-empty list of [x, y, z] lists")
        return np.array([numbers_of(v, f"{top.label(key)}[{i}]", 3) for i, v in enumerate(value)])

    if "waypoints" in top.data:
        top.keys(("waypoints", "speed", "acceleration", "blend_radius", "axes"), required=("waypoints",))
        waypoints = vectors("waypoints")
        axes = vectors("axes") if "axes" in top.data else None
        speed = top.number("speed", 0.1, above=0.0)
        acceleration = top.number("acceleration", 0.5, above=0.0)
        try:
            if "blend_radius" in top.data:
                return polyline_path(waypoints, top.number("blend_radius", above=0.0), speed, acceleration, dt,
                                     axes, name)
            return spline_path(waypoints, speed, acceleration, dt, axes, name)
        except InputError as exc:
            raise ConfigError(f"{path}: {exc}") from None
    top.keys(("t", "position", "axis"), required=("t", "position"))
    times = top.get("t")
    if not isinstance(times, list):
        raise top.error("t", "a list of times (s)")
    t = np.array([number(v, f"{top.label('t')}[{i}]") for i, v in enumerate(times)])
    position = vectors("position")
    axis = vectors("axis") if "axis" in top.data else None
    for key, value in (("position", position), ("axis", axis)):
        if value is not None and len(value) != t.size:
            raise ConfigError(f"{top.label(key)}: {len(value)} samples, expected {t.size} (one per t)")
    return _dense(path, t, position, axis, lambda field, i: f"{field}[{i}]", dt, name)


def load_path(path_file: str | Path, dt: float = 0.01) -> PathSamples:
    """A path from a file, named after its stem, sampled every ``dt`` s.

    CSV: the header exactly ``t,x,y,z`` or ``t,x,y,z,ax,ay,az``, then one sample a line (s, m, world axes;
    the optional desired axis of any length). JSON: ``{"t": [...], "position": [[x, y, z], ...], "axis":
    [[...], ...]}`` (axis optional), or a waypoint path ``{"waypoints": [[x, y, z], ...], "speed": 0.1,
    "acceleration": 0.5, "blend_radius": 0.02, "axes": [...]}`` (all but waypoints optional; with a
    blend_radius a ``polyline_path``, else a ``spline_path``). Dense samples need t strictly increasing from 0;
    they are resampled on the uniform grid by a not-a-knot ``CubicSpline`` (velocity and acceleration its
    derivatives; a final piece shorter than dt ends in a sample at the last position), the axes by normalised
    interpolation in t (default: the tangent). Blended corners are not stored in a file. Every malformed input
    is a ``ConfigError`` naming the file, the line, sample or field, and the value.
    """
    path = Path(path_file)
    dt = number(dt, "dt", above=0.0, error=InputError)
    if path.suffix not in (".csv", ".json"):
        raise ConfigError(f"{path}: unknown path file type {path.suffix!r} (expected .csv or .json)")
    read = _read_csv if path.suffix == ".csv" else _read_json
    return read(path, read_text(path), dt)


def save_path(samples: PathSamples, path_file: str | Path) -> None:
    """Write t, position and axis of ``samples`` to a ``.csv`` (header ``t,x,y,z,ax,ay,az``) or ``.json`` file
    that ``load_path`` reads back (same t, positions and axes; velocities re-derived, corners not stored)."""
    path = Path(path_file)
    if path.suffix == ".csv":
        rows = np.column_stack((samples.t, samples.position, samples.axis)).tolist()
        path.write_text("\n".join([",".join(CSV_COLUMNS), *(",".join(map(repr, row)) for row in rows)]) + "\n")
    elif path.suffix == ".json":
        path.write_text(json.dumps({"t": samples.t.tolist(), "position": samples.position.tolist(),
                                    "axis": samples.axis.tolist()}))
    else:
        raise InputError(f"{path}: unknown path file type {path.suffix!r} (expected .csv or .json)")


# -- obstacles ------------------------------------------------------------------------------------------

class _Probe:
    """Signed distances of free points to obstacles: the obstacles as world geoms and a sphere of
    ``PROBE_RADIUS`` on a mocap body in a MuJoCo model of their own, measured by ``mj_geomDistance``."""

    def __init__(self, obstacles: Sequence[Obstacle]) -> None:
        self.obstacles = tuple(obstacles)
        spec = mujoco.MjSpec()
        for ob in self.obstacles:
            geom = spec.worldbody.add_geom()
            geom.type = SHAPES[ob.shape][0]
            geom.size[: ob.size.size] = ob.size
            geom.pos, geom.quat = ob.pos, ob.quat
        body = spec.worldbody.add_body()
        body.mocap = True
        sphere = body.add_geom()
        sphere.type, sphere.size[0] = mujoco.mjtGeom.mjGEOM_SPHERE, PROBE_RADIUS
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        self._sphere = len(self.obstacles)  # geoms are numbered in the order they were added
        self._fromto = np.zeros(6)

    def distance(self, point: np.ndarray, reach: float = 1.0) -> tuple[float, int, np.ndarray]:
        """(signed distance m of ``point`` (3,) to the nearest obstacle (negative inside; ``reach`` if none is
        nearer), that obstacle's index (−1 if none), the unit direction (3,) in which the distance grows)."""
        self.data.mocap_pos[0] = point
        mujoco.mj_kinematics(self.model, self.data)
        best, index, normal = reach, -1, np.array([0.0, 0.0, 1.0])
        for k in range(len(self.obstacles)):
            d = mujoco.mj_geomDistance(self.model, self.data, self._sphere, k, reach, self._fromto) + PROBE_RADIUS
            if d < best:
                # the sphere's witness point lies on it opposite the normal, inside or out (never at its centre)
                away = point - self._fromto[:3]
                best, index, normal = d, k, away / np.linalg.norm(away)
        return best, index, normal


def check_clearance(samples: PathSamples, obstacles: Sequence[Obstacle], clearance: float) -> None:
    """``InputError`` naming the first sample (index, time, position) closer than ``clearance`` m to an obstacle
    (a path through an obstacle or its inflated shape); nothing if every sample keeps it."""
    clearance = number(clearance, "clearance", at_least=0.0, error=InputError)
    probe = _Probe(obstacles)
    for i, p in enumerate(samples.position):
        d, k, _ = probe.distance(p, clearance + 1.0)
        if d < clearance:
            raise InputError(f"{samples.name}: sample {i} (t = {samples.t[i]:.3f} s, position "
                             f"{p.round(4).tolist()}) is {d:.6f} m from obstacle {probe.obstacles[k].name!r}, "
                             f"inside its clearance {clearance} m: a path through an obstacle")


def detour(waypoints: np.ndarray, obstacles: Sequence[Obstacle], clearance: float = 0.05,
           max_rounds: int = 30) -> np.ndarray:
    """Waypoints (K', 3) m whose ``spline_path`` keeps ``clearance`` m from every obstacle (P Fig. 5).

    Each round samples the spline through the waypoints every ``step`` = min(clearance/5, 5 mm) of arc length
    and finds the runs of samples nearer than clearance + step/2 (the distance is 1-Lipschitz, so the samples
    of any time scaling then keep the clearance). For each run, the deepest sample is pushed out, across the
    path, along the distance's normal with its component along the tangent removed (if little is left: up,
    over the top), until it clears by a further clearance/2; the pushed point is inserted as a via point, or
    replaces the waypoint it is next to. ``InputError`` if an end waypoint is too close, or after ``max_rounds``.
    """
    points = _waypoints(waypoints).copy()
    clearance = number(clearance, "clearance", above=0.0, error=InputError)
    probe = _Probe(obstacles)
    step = min(clearance / 5.0, 0.005)
    need, target = clearance + step / 2.0, 1.5 * clearance + step / 2.0
    for end in (0, len(points) - 1):
        d, k, _ = probe.distance(points[end])
        if d < need:
            raise InputError(f"waypoints[{end}] = {points[end].tolist()}: {d:.4f} m from obstacle "
                             f"{probe.obstacles[k].name!r}, inside the clearance {clearance} m: no detour")
    for _ in range(max_rounds):
        curve = _SplineCurve(points)
        s = np.linspace(0.0, curve.length, math.ceil(curve.length / step) + 1)
        position, tangent, _ = curve.evaluate(s)
        found = [probe.distance(p, target + 1.0) for p in position]
        distance = np.array([d for d, _, _ in found])
        bad = distance < need
        if not bad.any():
            return points
        starts = np.flatnonzero(bad & ~np.concatenate(([False], bad[:-1])))
        ends = np.flatnonzero(bad & ~np.concatenate((bad[1:], [False])))
        for first, last in zip(starts[::-1], ends[::-1], strict=True):  # from the end: indices stay valid
            j = first + int(np.argmin(distance[first:last + 1]))
            across = found[j][2] - tangent[j] * (found[j][2] @ tangent[j])
            if np.linalg.norm(across) < 0.3:  # the normal runs along the path: over the top (or sideways)
                up = np.eye(3)[2 if abs(tangent[j][2]) < 0.9 else 0]
                across = up - tangent[j] * (up @ tangent[j])
            across /= np.linalg.norm(across)
            via, d = position[j].copy(), distance[j]
            while d < target:  # sphere tracing: a step of the missing distance cannot cross the surface twice
                via += max(target - d, step) * across
                d = probe.distance(via, target + 1.0)[0]
            k = int(np.argmin(np.abs(curve.knots - s[j])))
            if 0 < k < len(points) - 1 and abs(curve.knots[k] - s[j]) < clearance:
                points[k] = via
            else:
                points = np.insert(points, int(np.searchsorted(curve.knots, s[j])), via, axis=0)
    worst = int(np.argmin(distance))
    raise InputError(f"detour: after {max_rounds} rounds the spline still passes {distance[worst]:.4f} m from "
                     f"obstacle {probe.obstacles[found[worst][1]].name!r} at {position[worst].round(4).tolist()} "
                     f"(clearance {clearance} m): cannot route around it")


# -- reachability ---------------------------------------------------------------------------------------

class Reach(NamedTuple):
    """IK of a path's samples: ``index`` (n,) the samples checked, ``q`` (n, nq) their configurations,
    ``error`` (n,) m their hand position errors."""

    index: np.ndarray
    q: np.ndarray
    error: np.ndarray


def check_reachable(samples: PathSamples, robot: RobotModel, side: str, q_seed: np.ndarray | None = None,
                    tolerance: float = 1e-3, stride: int = 1, scene: object | None = None, d_min: float = 0.02,
                    restarts: int = 2, warm_evaluations: int = 20) -> Reach:
    """Position IK (``wbc.ik.solve_ik`` on the hip + arm chain, other joints at ``q_seed``, default home) of every
    ``stride``-th sample and the last, each warm-started from the previous solution with ``warm_evaluations``
    evaluations (scipy's reflective trust region converges only linearly on this redundant chain: ~20 reach
    5e-5 m over 5 mm), then, where that fails, with solve_ik's full budget from the best point so far, from
    ``q_seed``, the middle of the joint box and ``restarts`` random seeds (deterministic per sample). With a
    ``scene`` every configuration must also keep ``d_min`` m. ``InputError`` naming the first unreachable
    sample (index, time, position, the best residual error m)."""
    q0 = robot.q_home if q_seed is None else robot.check_q(q_seed, "q_seed")
    stride = integer(stride, "stride", at_least=1, error=InputError)
    problem = HandProblem(robot, side, q0, scene=scene, d_min=d_min)
    index = np.unique(np.append(np.arange(0, samples.t.size, stride), samples.t.size - 1))
    x = problem.x(q0)
    qs, errors = [], []
    for i in index:
        target = samples.position[i]
        best = solve_ik(problem, target, x, tolerance=tolerance, max_evaluations=warm_evaluations)
        if not best.success:
            rng = np.random.default_rng(int(i))
            seeds = [problem.x(best.q), problem.x(q0), 0.5 * (problem.lower + problem.upper),
                     *rng.uniform(problem.lower, problem.upper, (restarts, problem.lower.size))]
            for seed in seeds:
                solution = solve_ik(problem, target, seed, tolerance=tolerance)
                if solution.success or solution.error < best.error:
                    best = solution
                if best.success:
                    break
        if not best.success:
            clear = f", clearance beyond d_min {best.clearance:.4f} m" if scene is not None else ""
            raise InputError(f"{samples.name}: sample {i} (t = {samples.t[i]:.3f} s, position "
                             f"{target.round(4).tolist()}) is not reachable by the {side} hand: best IK error "
                             f"{best.error:.2e} m (tolerance {tolerance} m){clear}")
        x = problem.x(best.q)
        qs.append(best.q)
        errors.append(best.error)
    return Reach(index, np.array(qs), np.array(errors))


def random_path(robot: RobotModel, side: str, seed: int, n_waypoints: int = 4, speed: float = 0.1,
                acceleration: float = 0.5, dt: float = 0.01, margin: float = 0.1,
                step: tuple[float, float] = (0.08, 0.20), scene: object | None = None, d_min: float = 0.02,
                stride: int = 5, attempts: int = 20) -> tuple[PathSamples, Reach]:
    """A seeded random smooth path of the ``side`` hand and its IK (``check_reachable`` every ``stride``-th
    sample), deterministic for ``seed``.

    Waypoints are the hand positions of random hip + arm configurations (other joints at home) within the joint
    limits shrunk by ``margin`` rad, inside ``WORKSPACE``, ``step`` m apart (consecutive; min, max), and with a
    ``scene`` keeping ``d_min`` m; the ``spline_path`` through them must be reachable (with the scene: clear),
    else the whole path is drawn again, up to ``attempts`` times (then ``InputError``).
    """
    n_waypoints = integer(n_waypoints, "n_waypoints", at_least=2, error=InputError)
    rng = np.random.default_rng(seed)
    columns = robot.chain_indices(side)
    frame = robot.hand_frame(side)
    lower, upper = robot.limits.q_min[columns] + margin, robot.limits.q_max[columns] - margin
    box = np.array(WORKSPACE)
    box[1] = box[1] if side == "left" else -box[1][::-1]
    failure = ""
    for _ in range(attempts):
        points: list[np.ndarray] = []
        q_start = robot.q_home
        for _ in range(100000):
            q = robot.q_home.copy()
            q[columns] = rng.uniform(lower, upper)
            robot.update(q)
            p = robot.position(frame).copy()
            hop = np.linalg.norm(p - points[-1]) if points else step[0]
            if (np.all((box[:, 0] <= p) & (p <= box[:, 1])) and step[0] <= hop <= step[1]
                    and (scene is None or np.min(scene.pair_distances(q), initial=np.inf) >= d_min)):
                if not points:
                    q_start = q
                points.append(p)
                if len(points) == n_waypoints:
                    break
        else:
            raise InputError(f"random_path(seed={seed}): no {n_waypoints} waypoints found in {WORKSPACE} with "
                             f"steps {step} m")
        path = spline_path(np.array(points), speed, acceleration, dt, name=f"random_path(seed={seed})")
        try:
            return path, check_reachable(path, robot, side, q_start, stride=stride, scene=scene, d_min=d_min)
        except InputError as exc:
            failure = str(exc)
    raise InputError(f"random_path(seed={seed}): no reachable path in {attempts} attempts; last: {failure}")
