"""The scene decorations of a run at one instant, shared by the video renderer (``wbc.video``) and the live
viewer (``wbc run --viewer``): per hand its translational velocity ellipsoid (and, optionally, its force
ellipsoid), its major axis, the desired major axis as an arrow, the path it has travelled (the trail) and the
path it is to follow (the planned path); and the closest robot-obstacle pair as a line between its witness
points while that distance is small.

The shapes come from the analysis functions, not from a second derivation: ``velocity_ellipsoid`` and
``force_ellipsoid`` (``wbc.analysis.manipulability``) and ``major_axis`` (``wbc.analysis.similarity``) of the
hand's hip + arm translational Jacobian (the chain whose S and anisotropy ``wbc.run`` records), at the
measured configuration. An ellipsoid is one ``mjGEOM_ELLIPSOID``: semi-axes ``axes × scale`` (each at least
``MIN_SEMI_AXIS``; a force semi-axis at most ``FORCE_CLIP``), orientation the ellipsoid's ``directions``
(made right-handed: a flipped column describes the same ellipsoid). The arrow is ``mjGEOM_ARROW`` through
``mjv_connector``, lines ``mjGEOM_LINE`` (width in pixels). ``draw`` appends them to any ``MjvScene``:
``mujoco.Renderer.scene`` after ``update_scene``, or the passive viewer's ``user_scn``.

Drawn sizes: a velocity semi-axis of a m/s (per rad/s of joint speed) is ``VELOCITY_SCALE``·a m long (the hand's
displacement in that many seconds at unit joint speed); a force semi-axis of f N (per N·m of joint torque)
is ``FORCE_SCALE``·f m.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import mujoco
import numpy as np

from wbc.analysis.manipulability import Ellipsoid, force_ellipsoid, velocity_ellipsoid
from wbc.analysis.similarity import MajorAxis, major_axis, similarity_index
from wbc.record import RunRecord
from wbc.robot import Chain, RobotModel
from wbc.scene import Scene

VELOCITY_SCALE = 0.15  # s: drawn velocity semi-axis (m) per m/s of the ellipsoid's
FORCE_SCALE = 0.03  # m/N: drawn force semi-axis (m) per N of the ellipsoid's
FORCE_CLIP = 0.15  # m: longest drawn force semi-axis (the force ellipsoid is unbounded at a singularity)
MIN_SEMI_AXIS = 2e-3  # m: shortest drawn semi-axis (a flat ellipsoid would not show)
ARROW_LENGTH = 0.15  # m: the desired major axis's arrow
ARROW_WIDTH = 0.01  # m
LINE_WIDTH = 3.0  # px
TRAIL_POINTS = 150  # at most this many points of a trail or a planned path (evenly thinned)
DISTANCE_SHOWN = 0.10  # m: the closest obstacle's distance line is drawn while the distance is below this

HAND_RGBA = {"left": (0.12, 0.47, 0.71, 1.0), "right": (1.0, 0.5, 0.05, 1.0)}  # matplotlib's C0, C1 (wbc.plots)
VELOCITY_RGBA = (0.17, 0.63, 0.17, 0.35)  # C2, translucent
FORCE_RGBA = (0.84, 0.15, 0.16, 0.22)  # C3, translucent
MAJOR_RGBA = (0.05, 0.35, 0.05, 1.0)  # the obtained major axis, a dark green line through the ellipsoid
DESIRED_RGBA = (1.0, 0.8, 0.0, 1.0)  # the desired major axis, a gold arrow
DISTANCE_RGBA = (0.9, 0.0, 0.6, 1.0)
PLANNED_ALPHA = 0.45


@dataclass(frozen=True)
class OverlayOptions:
    """What ``draw`` shows: ``force`` adds the force ellipsoids; ``trail`` and ``planned`` the hand paths (the
    trail over the last ``trail_seconds`` s, all of it when None; each thinned to ``path_points`` points); the
    distance line below ``distance_below`` m."""

    force: bool = False
    trail: bool = True
    planned: bool = True
    trail_seconds: float | None = None
    path_points: int = TRAIL_POINTS
    distance_below: float = DISTANCE_SHOWN
    velocity_scale: float = VELOCITY_SCALE
    force_scale: float = FORCE_SCALE
    force_clip: float = FORCE_CLIP


@dataclass(frozen=True)
class HandView:
    """One hand at one instant: ``position`` (3,) m; its ``velocity`` and ``force`` ellipsoids and ``major`` axis
    (of the hip + arm translational Jacobian); ``desired_axis`` (3,) unit or None; ``s_index`` against it or
    None; ``trail`` (K, 3) and ``planned`` (M, 3) m, world (either may be empty)."""

    side: str
    position: np.ndarray
    velocity: Ellipsoid
    force: Ellipsoid
    major: MajorAxis
    desired_axis: np.ndarray | None
    s_index: float | None
    trail: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    planned: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))


@dataclass(frozen=True)
class DistanceView:
    """The closest robot-obstacle pair: ``distance`` m, witness points ``robot_point`` and ``obstacle_point``
    (3,) m, the geoms' names ``pair``."""

    distance: float
    robot_point: np.ndarray
    obstacle_point: np.ndarray
    pair: tuple[str, str]


@dataclass(frozen=True)
class OverlayFrame:
    """The decorations of one instant: time ``t`` s, the stage's name, the hands, the closest obstacle pair."""

    t: float
    stage: str
    hands: tuple[HandView, ...]
    distance: DistanceView | None = None


def hand_view(robot: RobotModel, side: str, desired_axis: np.ndarray | None = None,
              trail: np.ndarray | None = None, planned: np.ndarray | None = None) -> HandView:
    """The ``side`` hand at the robot model's configuration (``robot.update`` done): ellipsoids and major axis
    of its hip + arm translational Jacobian, S against ``desired_axis`` (3,) (None or non-finite: no axis)."""
    J_v = robot.hand_jacobian(side, Chain.HIP_ARM)[:3]
    axis = None
    if desired_axis is not None and np.all(np.isfinite(desired_axis)) and np.linalg.norm(desired_axis) > 0:
        axis = np.asarray(desired_axis, dtype=float) / np.linalg.norm(desired_axis)
    major = major_axis(J_v, axis)
    return HandView(side, robot.position(robot.hand_frame(side)), velocity_ellipsoid(J_v), force_ellipsoid(J_v),
                    major, axis, None if axis is None else similarity_index(axis, major.direction),
                    _finite_rows(trail), _finite_rows(planned))


def closest_obstacle(scene: Scene | None, q: np.ndarray) -> DistanceView | None:
    """The closest robot-obstacle pair within the scene's cutoff at q (nq,) (``Scene.query``), or None."""
    if scene is None or scene.obstacle_pairs.size == 0:
        return None
    query = scene.query(q)
    k = query.nearest(scene.obstacle_pairs)
    if k is None:
        return None
    return DistanceView(float(query.distance[k]), query.witness_a[k].copy(), query.witness_b[k].copy(),
                        scene.pairs[k])


def _finite_rows(points: np.ndarray | None) -> np.ndarray:
    if points is None:
        return np.zeros((0, 3))
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    return points[np.isfinite(points).all(axis=1)]


def thinned(points: np.ndarray, at_most: int = TRAIL_POINTS) -> np.ndarray:
    """At most ``at_most`` of ``points`` (N, 3), evenly spaced, the last one kept."""
    if len(points) <= at_most:
        return points
    return points[np.unique(np.linspace(0, len(points) - 1, at_most).round().astype(int))]


def right_handed(directions: np.ndarray) -> np.ndarray:
    """``directions`` (3, 3) with its last column negated if needed so that det = +1 (the same ellipsoid)."""
    rotation = np.array(directions, dtype=float)
    if np.linalg.det(rotation) < 0:
        rotation[:, -1] = -rotation[:, -1]
    return rotation


def drawn_semi_axes(ellipsoid: Ellipsoid, scale: float, clip: float = np.inf) -> np.ndarray:
    """The semi-axes (3,) m an ellipsoid is drawn with: ``axes × scale``, within [``MIN_SEMI_AXIS``, clip]."""
    return np.clip(np.nan_to_num(ellipsoid.axes * scale, posinf=clip), MIN_SEMI_AXIS, clip)


_ZERO3, _EYE9 = np.zeros(3), np.eye(3).ravel()


class _Writer:
    """Appends geoms to an ``MjvScene`` while it has room, naming each in ``index``. The bindings' calls are
    cheap (~1-3 µs) with arrays of the right type made once; a new array per call made them ~10x costlier."""

    def __init__(self, scene: mujoco.MjvScene) -> None:
        self.scene, self.index, self.dropped = scene, {}, 0
        self._rgba: dict[tuple[float, ...], np.ndarray] = {}

    def rgba(self, colour: Sequence[float]) -> np.ndarray:
        key = tuple(colour)
        if key not in self._rgba:
            self._rgba[key] = np.asarray(colour, dtype=np.float32)
        return self._rgba[key]

    def _next(self) -> mujoco.MjvGeom | None:
        if self.scene.ngeom >= self.scene.maxgeom:
            self.dropped += 1
            return None
        return self.scene.geoms[self.scene.ngeom]

    def _added(self, name: str | None) -> None:
        if name is not None:
            self.index[name] = self.scene.ngeom
        self.scene.ngeom += 1

    def geom(self, kind: int, size: np.ndarray, pos: np.ndarray, mat: np.ndarray, rgba: Sequence[float],
             name: str | None = None) -> None:
        geom = self._next()
        if geom is None:
            return
        mujoco.mjv_initGeom(geom, kind, np.asarray(size, dtype=float), np.asarray(pos, dtype=float),
                            np.asarray(mat, dtype=float).ravel(), self.rgba(rgba))
        geom.castshadow = False
        self._added(name)

    def connector(self, kind: int, width: float, start: np.ndarray, end: np.ndarray, rgba: Sequence[float],
                  name: str | None = None) -> None:
        geom = self._next()
        if geom is None:
            return
        mujoco.mjv_initGeom(geom, kind, _ZERO3, _ZERO3, _EYE9, self.rgba(rgba))
        mujoco.mjv_connector(geom, kind, width, start, end)
        geom.castshadow = False
        if kind == mujoco.mjtGeom.mjGEOM_LINE:  # a line has no surface to light: its own colour, no highlight
            geom.specular, geom.shininess, geom.emission = 0.0, 0.0, 0.0
        self._added(name)

    def polyline(self, points: np.ndarray, rgba: Sequence[float], width: float, name: str,
                 at_most: int = TRAIL_POINTS) -> None:
        points = np.ascontiguousarray(thinned(points, at_most), dtype=float)
        keep = np.flatnonzero(np.linalg.norm(np.diff(points, axis=0), axis=1) > 1e-6)
        for n, i in enumerate(keep):
            self.connector(mujoco.mjtGeom.mjGEOM_LINE, width, points[i], points[i + 1], rgba, name if n == 0 else None)


def draw(scene: mujoco.MjvScene, frame: OverlayFrame, options: OverlayOptions | None = None) -> dict[str, int]:
    """Append ``frame``'s decorations to ``scene`` (after its model geoms, as far as ``maxgeom`` allows); returns
    the index in ``scene.geoms`` of each named one: ``SIDE.velocity``, ``SIDE.force`` (with ``options.force``),
    ``SIDE.major``, ``SIDE.desired``, ``SIDE.trail`` and ``SIDE.planned`` (their first segment), ``distance``."""
    options = options if options is not None else OverlayOptions()
    out = _Writer(scene)
    geom_type = mujoco.mjtGeom
    for hand in frame.hands:
        side, centre = hand.side, hand.position
        colour = HAND_RGBA.get(hand.side, (0.5, 0.5, 0.5, 1.0))
        if options.planned and len(hand.planned) > 1:
            out.polyline(hand.planned, (*colour[:3], PLANNED_ALPHA), LINE_WIDTH - 1.0, f"{side}.planned",
                         options.path_points)
        if options.trail and len(hand.trail) > 1:
            out.polyline(hand.trail, colour, LINE_WIDTH, f"{side}.trail", options.path_points)
        out.geom(geom_type.mjGEOM_ELLIPSOID, drawn_semi_axes(hand.velocity, options.velocity_scale), centre,
                 right_handed(hand.velocity.directions), VELOCITY_RGBA, f"{side}.velocity")
        if options.force:
            out.geom(geom_type.mjGEOM_ELLIPSOID, drawn_semi_axes(hand.force, options.force_scale, options.force_clip),
                     centre, right_handed(hand.force.directions), FORCE_RGBA, f"{side}.force")
        semi = drawn_semi_axes(hand.velocity, options.velocity_scale)[0] * hand.major.direction
        out.connector(geom_type.mjGEOM_LINE, LINE_WIDTH, centre - semi, centre + semi, MAJOR_RGBA, f"{side}.major")
        if hand.desired_axis is not None:
            out.connector(geom_type.mjGEOM_ARROW, ARROW_WIDTH, centre, centre + ARROW_LENGTH * hand.desired_axis,
                          DESIRED_RGBA, f"{side}.desired")
    near = frame.distance
    if near is not None and near.distance < options.distance_below:
        out.connector(geom_type.mjGEOM_LINE, LINE_WIDTH, near.robot_point, near.obstacle_point, DISTANCE_RGBA,
                      "distance")
        for point in (near.robot_point, near.obstacle_point):
            out.geom(geom_type.mjGEOM_SPHERE, np.full(3, 0.006), point, np.eye(3), DISTANCE_RGBA)
    return out.index


def full_q(record: RunRecord, robot: RobotModel) -> np.ndarray:
    """The record's q in the robot's joint order, (T, nq); joints the record lacks stay at home, and a tick
    with a non-finite reading (a fault) shows the last finite one."""
    q = np.tile(robot.q_home, (record.t.size, 1))
    q[:, robot.indices(record.joint_names)] = record.q
    last = robot.q_home
    for i in range(q.shape[0]):
        if np.isfinite(q[i]).all():
            last = q[i]
        else:
            q[i] = last
    return q


class RecordOverlays:
    """The ``OverlayFrame`` of any tick of a ``RunRecord``: the hands at the recorded (measured) q, their desired
    axes as recorded, the trail up to the tick, the planned path the hand's target takes over the tick's stage,
    and the closest obstacle pair from ``scene`` (None: no distance line)."""

    def __init__(self, record: RunRecord, robot: RobotModel, scene: Scene | None = None,
                 options: OverlayOptions | None = None) -> None:
        self.record, self.robot, self.scene = record, robot, scene
        self.options = options if options is not None else OverlayOptions()
        self.q = full_q(record, robot)

    def frame(self, tick: int) -> OverlayFrame:
        record, robot = self.record, self.robot
        tick = int(np.clip(tick, 0, record.t.size - 1))
        q = self.q[tick]
        robot.update(q)
        start = 0
        if self.options.trail_seconds is not None:
            start = int(np.searchsorted(record.t, record.t[tick] - self.options.trail_seconds))
        stage = record.phase == record.phase[tick]
        hands = []
        for side, hand in record.hands.items():
            axis = hand.axis[tick]
            planned = hand.target[stage] if np.isfinite(hand.axis[tick]).all() else np.zeros((0, 3))
            hands.append(hand_view(robot, side, axis, hand.position[start: tick + 1], planned))
        k = int(record.phase[tick])
        name = record.phases[k] if 0 <= k < len(record.phases) else f"phase {k}"
        return OverlayFrame(float(record.t[tick]), name, tuple(hands), closest_obstacle(self.scene, q))
