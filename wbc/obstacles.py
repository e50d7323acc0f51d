"""Obstacles, the collision scene and the distance query behind the obstacle penalty (P eqs 17, 21; method.md 5, 10).

Obstacle file (JSON or TOML, chosen by the suffix ``.json`` / ``.toml``): a list ``obstacles`` of tables,

    [[obstacles]]
    name = "table"                 # unique, not a robot geom's name
    shape = "box"                  # box | sphere | capsule | cylinder
    pos = [0.70, 0.0, 0.78]        # centre in world axes, metres
    size = [0.30, 0.60, 0.02]      # MuJoCo convention, metres: box half-extents (3); sphere radius (1);
                                   # capsule and cylinder [radius, half-length] along the local z axis (2)
    quat = [1.0, 0.0, 0.0, 0.0]    # optional orientation, unit quaternion (w, x, y, z), world from obstacle

(JSON: ``{"obstacles": [{"name": ..., ...}]}``.) Obstacles are static world geoms added with ``mujoco.MjSpec``
after the robot, so the robot stays the first body and qpos keeps the Pinocchio order.

``Scene.query(q)`` runs one ``mj_kinematics`` and one ``mj_geomDistance`` per pair that temporal coherence
cannot rule out within ``cutoff`` (a sound lower bound: the pair's exact distance at its last look minus
how far any point of its geoms can have moved since, Σ_j |Δq_j|·L_j; see ``Scene.query_current``); for
each pair it returns the signed distance (negative when penetrating), the world witness points, the unit
normal and the distance Jacobian ∂d/∂q (1×nv)
= ((p_a − p_b)/d)ᵀ (J_a − J_b), J_a, J_b the 3×nv point Jacobians of the witness points on their bodies
(J_b = 0 for an obstacle), from the robot model's WORLD joint Jacobians; the result keeps compact rows for
the pairs within the cutoff (``DistanceQuery``).
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from itertools import compress
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import pinocchio as pin

from wbc.errors import ConfigError
from wbc.robot import RobotModel

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

# Shape name -> (MuJoCo geom type, number of size values).
SHAPES: dict[str, tuple[int, int]] = {
    "box": (mujoco.mjtGeom.mjGEOM_BOX, 3),
    "sphere": (mujoco.mjtGeom.mjGEOM_SPHERE, 1),
    "capsule": (mujoco.mjtGeom.mjGEOM_CAPSULE, 2),
    "cylinder": (mujoco.mjtGeom.mjGEOM_CYLINDER, 2),
}
# Contact bits of the MJCF: obstacles collide with robot geoms (contype 2, conaffinity 1) in simulation.
OBSTACLE_CONTYPE, OBSTACLE_CONAFFINITY = 1, 2
# Default distance cutoff, metres: beyond it |f′(d)| < 1e-3 for the default α = 40 1/m, β = 1.
DEFAULT_CUTOFF = 0.3

# Self-collision candidates of a dual-arm robot whose arm geoms are named <side>_<link>: each arm link
# against the other arm, the trunk and its own non-adjacent links. Pairs that overlap by construction
# (adjacent links sharing a joint) are left out.
ARM_LINKS = ("upper_arm", "forearm", "hand")
TRUNK_GEOMS = ("torso", "shoulder_bar", "neck", "head", "base_platform", "base_column")
ADJACENT = {("upper_arm", "shoulder_bar"), ("upper_arm", "forearm"), ("forearm", "hand")}

_FIELDS = {"name", "shape", "pos", "size", "quat"}


@dataclass(frozen=True)
class Obstacle:
    """A static obstacle: ``shape`` in SHAPES, ``pos`` (3,) m, ``size`` per MuJoCo convention (m),
    ``quat`` (4,) unit quaternion (w, x, y, z), world from obstacle axes."""

    name: str
    shape: str
    pos: np.ndarray
    size: np.ndarray
    quat: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))


def _vector(entry: Mapping[str, Any], key: str, length: int, where: str) -> np.ndarray:
    value = entry[key]
    if (isinstance(value, (str, bytes, Mapping)) or not isinstance(value, Sequence) or len(value) != length
            or any(isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) for v in value)):
        raise ConfigError(f"{where}: field {key} = {value!r}: expected {length} finite numbers")
    return np.array(value, dtype=float)


def parse_obstacles(data: Any, source: str = "obstacles") -> list[Obstacle]:
    """Obstacles from parsed JSON/TOML data ``{"obstacles": [...]}``; ``source`` names the file in errors."""
    if not isinstance(data, Mapping) or "obstacles" not in data:
        raise ConfigError(f"{source}: expected a top-level list 'obstacles' (TOML: [[obstacles]] tables)")
    entries = data["obstacles"]
    if not isinstance(entries, list):
        raise ConfigError(f"{source}: field obstacles = {entries!r}: expected a list of tables")
    out: list[Obstacle] = []
    for i, entry in enumerate(entries):
        where = f"{source}: obstacles[{i}]"
        if not isinstance(entry, Mapping):
            raise ConfigError(f"{where} = {entry!r}: expected a table")
        if isinstance(entry.get("name"), str):
            where += f" ({entry['name']!r})"
        unknown = sorted(set(entry) - _FIELDS)
        if unknown:
            raise ConfigError(f"{where}: unknown field(s) {unknown} (fields: {sorted(_FIELDS)})")
        for key in ("name", "shape", "pos", "size"):
            if key not in entry:
                raise ConfigError(f"{where}: missing field {key}")
        name = entry["name"]
        if not isinstance(name, str) or not name:
            raise ConfigError(f"{where}: field name = {name!r}: expected a non-empty string")
        if any(o.name == name for o in out):
            raise ConfigError(f"{where}: field name = {name!r}: duplicate obstacle name")
        shape = entry["shape"]
        if shape not in SHAPES:
            raise ConfigError(f"{where}: field shape = {shape!r}: expected one of {sorted(SHAPES)}")
        size = _vector(entry, "size", SHAPES[shape][1], where)
        if np.any(size <= 0):
            raise ConfigError(f"{where}: field size = {entry['size']!r}: every value must be > 0 (metres)")
        quat = _vector(entry, "quat", 4, where) if "quat" in entry else np.array([1.0, 0.0, 0.0, 0.0])
        norm = float(np.linalg.norm(quat))
        if abs(norm - 1.0) > 1e-6:
            raise ConfigError(f"{where}: field quat = {entry['quat']!r}: expected a unit quaternion (w, x, y, z), "
                              f"norm is {norm:.6g}")
        out.append(Obstacle(name, shape, _vector(entry, "pos", 3, where), size, quat / norm))
    return out


def load_obstacles(path: str | Path) -> list[Obstacle]:
    """Read an obstacle file (format in the module docstring); errors name the entry and the field."""
    path = Path(path)
    if path.suffix not in (".json", ".toml"):
        raise ConfigError(f"{path}: unknown obstacle file type {path.suffix!r} (expected .json or .toml)")
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read obstacle file: {exc.strerror}") from exc
    try:
        data = json.loads(text) if path.suffix == ".json" else tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"{path}: invalid {path.suffix[1:].upper()}: {exc}") from exc
    return parse_obstacles(data, str(path))


def default_self_pairs(geom_names: Sequence[str]) -> list[tuple[str, str]]:
    """Self-collision candidate pairs among ``geom_names`` (arm links vs the other arm, trunk, own far links)."""
    present = set(geom_names)
    pairs = []
    for side, other in (("left", "right"), ("right", "left")):
        for link in ARM_LINKS:
            a = f"{side}_{link}"
            if a not in present:
                continue
            partners = [f"{other}_{o}" for o in ARM_LINKS] if side == "left" else []
            partners += [t for t in TRUNK_GEOMS if (link, t) not in ADJACENT]
            partners += [f"{side}_{o}" for o in ARM_LINKS[ARM_LINKS.index(link) + 1:] if (link, o) not in ADJACENT]
            pairs += [(a, b) for b in partners if b in present]
    return pairs


@dataclass(frozen=True)
class DistanceQuery:
    """Result of ``Scene.query`` for P = len(``Scene.pairs``) pairs, nv joints.

    active (K,): ascending indices of the pairs within the cutoff. Compact rows, row r for pair active[r]:
    active_distance (K,) signed distance in metres (negative when penetrating); active_points (K, 6) world
    witness points p_a on geom a (robot, columns 0:3) and p_b on geom b (obstacle or other robot link, 3:6);
    active_normal (K, 3) unit vector (p_b − p_a)/d, along which moving b away from a increases d;
    active_jacobian (K, nv) ∂d/∂q = −normalᵀ(J_a − J_b). ``distance`` (P,), ``witness_a``, ``witness_b``,
    ``normal`` (P, 3) and ``jacobian`` (P, nv) are the same per pair, built on first access: +inf and zeros
    outside the cutoff. Fresh arrays each query, so a result can be kept across ticks.
    """

    active: np.ndarray
    active_distance: np.ndarray
    active_points: np.ndarray
    active_normal: np.ndarray
    active_jacobian: np.ndarray
    n_pairs: int

    def _full(self, rows: np.ndarray, fill: float = 0.0) -> np.ndarray:
        out = np.full((self.n_pairs, *rows.shape[1:]), fill)
        out[self.active] = rows
        return out

    @cached_property
    def distance(self) -> np.ndarray:
        return self._full(self.active_distance, np.inf)

    @cached_property
    def witness_a(self) -> np.ndarray:
        return self._full(self.active_points[:, :3])

    @cached_property
    def witness_b(self) -> np.ndarray:
        return self._full(self.active_points[:, 3:])

    @cached_property
    def normal(self) -> np.ndarray:
        return self._full(self.active_normal)

    @cached_property
    def jacobian(self) -> np.ndarray:
        return self._full(self.active_jacobian)

    def nearest(self, among: np.ndarray | None = None) -> int | None:
        """Index of the nearest pair (among the pair indices ``among`` if given), None if none is in the cutoff."""
        rows = np.arange(self.active.size) if among is None else np.flatnonzero(np.isin(self.active, among))
        return None if rows.size == 0 else int(self.active[rows[np.argmin(self.active_distance[rows])]])


class Scene:
    """The robot's MuJoCo model plus obstacle geoms, and distance queries for the penalties and constraints.

    pairs: (geom_a, geom_b) names; ``obstacle_pairs`` and ``self_pairs`` index into it. Every robot collision
    geom (a geom on a body other than the world) is paired with every obstacle.
    """

    def __init__(self, robot: RobotModel, obstacles: Sequence[Obstacle] = (), cutoff: float = DEFAULT_CUTOFF,
                 self_collision: bool = True) -> None:
        if not (math.isfinite(cutoff) and cutoff > 0):
            raise ConfigError(f"cutoff = {cutoff!r}: expected a positive distance in metres")
        self.robot = robot
        self.cutoff = float(cutoff)
        self.obstacles = tuple(obstacles)
        spec = mujoco.MjSpec.from_file(str(robot.description.mjcf_path))
        existing = {g.name for g in spec.geoms}
        for ob in self.obstacles:
            if ob.name in existing:
                raise ConfigError(f"obstacle {ob.name!r}: name already used by a geom of the robot model")
            geom = spec.worldbody.add_geom()
            geom.name, geom.type = ob.name, SHAPES[ob.shape][0]
            geom.size[: ob.size.size] = ob.size
            geom.pos, geom.quat = ob.pos, ob.quat
            geom.contype, geom.conaffinity = OBSTACLE_CONTYPE, OBSTACLE_CONAFFINITY
            geom.rgba = [0.8, 0.5, 0.3, 0.6]
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        m = self.model
        robot_geoms = [m.geom(i).name for i in range(m.ngeom) if m.geom_bodyid[i] > 0]
        pairs = [(a, ob.name) for a in robot_geoms for ob in self.obstacles]
        self.obstacle_pairs = np.arange(len(pairs))
        self_pairs = default_self_pairs(robot_geoms) if self_collision else []
        self.self_pairs = np.arange(len(pairs), len(pairs) + len(self_pairs))
        self.pairs: tuple[tuple[str, str], ...] = tuple(pairs + self_pairs)
        self._geom_a = np.array([m.geom(a).id for a, _ in self.pairs], dtype=int)
        self._geom_b = np.array([m.geom(b).id for _, b in self.pairs], dtype=int)
        # Witness-point Jacobians come from Pinocchio's WORLD joint Jacobian data.J (filled by robot.update):
        # a point p on body B moves with J_p = (J_v − [p]× J_ω) restricted to the joints supporting B.
        # Row len(bodies) of the support mask is the world (no joint moves it).
        bodies = sorted({int(m.geom_bodyid[g]) for g in np.concatenate([self._geom_a, self._geom_b])} - {0})
        self._support = np.zeros((len(bodies) + 1, robot.nv))
        for i, body in enumerate(bodies):
            frame = robot.model.frames[robot.model.getFrameId(m.body(body).name, pin.FrameType.BODY)]
            for joint in robot.model.supports[frame.parentJoint][1:]:
                self._support[i, robot.model.joints[joint].idx_v] = 1.0
        slot = {b: i for i, b in enumerate(bodies)} | {0: len(bodies)}
        slot_a = [slot[int(m.geom_bodyid[g])] for g in self._geom_a]
        slot_b = [slot[int(m.geom_bodyid[g])] for g in self._geom_b]
        # Both witness points lie on one line along the normal, so both carry the same 6-vector row
        # [u, −(u × p)] and the pair's Jacobian is that row times J masked by support_a − support_b.
        self._support_diff = self._support[slot_a] - self._support[slot_b]
        P = len(self.pairs)
        self._fromto = np.zeros((P, 6))
        # Temporal coherence (skipping far pairs without a call): a point of geom g moves by at most
        # Σ_j |Δq_j|·L_gj when q changes by Δq, with L_gj = 1 for a slide joint and, for a hinge, a
        # configuration-independent bound of the distance from the joint's anchor to any point of g (the chain
        # of rigid offsets down to the geom plus its bounding radius). A joint supporting both geoms of a pair
        # moves them rigidly together and leaves their distance unchanged, so it is left out of the pair's
        # bound: d(q) ≥ d_ref − Σ_j |q_j − q_ref,j|·(L_aj + L_bj) over the joints supporting one geom only.
        reach = np.array([_motion_bound(m, g) for g in range(m.ngeom)])
        moves = reach > 0.0
        only_one = moves[self._geom_a] != moves[self._geom_b]
        self._lipschitz = np.where(only_one, reach[self._geom_a] + reach[self._geom_b], 0.0)
        # |q − q_ref| ≤ the path length S (nq,) travelled since q_ref over the queried configurations, so with
        # S accumulated over every query, d(q) ≥ d_ref − L_k·(S − S_ref) = _level[k] − L_k·S: one matvec per
        # query. _level[k] = d_ref + L_k·S_ref is set at each exact look; −inf forces a look at the first query.
        self._level = np.full(P, -np.inf)
        self._path = np.zeros(m.nq)
        self._q_last = np.zeros(m.nq)
        self._step = np.zeros(m.nq)
        self._calls = [(int(a), int(b), self._fromto[k]) for k, (a, b) in enumerate(zip(self._geom_a, self._geom_b,
                                                                                       strict=True))]

    def query(self, q: np.ndarray) -> DistanceQuery:
        """Distances, witness points, normals and distance Jacobians of the pairs within the cutoff at q (nq,).

        Updates the robot model to q (a no-op if it is already there) and runs one mj_kinematics.
        """
        self.robot.update(q)
        return self.query_current()

    def query_current(self) -> DistanceQuery:
        """``query`` at the robot model's configuration ``robot.q``, its kinematics already run by the caller.

        Every reported distance is an exact ``mj_geomDistance`` at this q; only the decision to skip a pair
        (report it outside the cutoff without a call) uses the coherence bound, which is sound for any
        sequence of queried configurations.
        """
        m, d, cutoff, q = self.model, self.data, self.cutoff, self.robot.q
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        step = np.subtract(q, self._q_last, out=self._step)
        np.abs(step, out=step)
        self._path += step
        self._q_last[:] = q
        moved = self._lipschitz @ self._path
        # Only pairs whose lower bound from their last exact look has fallen below the cutoff are looked at
        # again; written as "not ≥" so that an unbounded joint (inf · 0 = nan) always forces a look.
        look = ~(np.subtract(self._level, moved) >= cutoff + _SLACK)
        looked = look.nonzero()[0]  # flatnonzero's wrapper costs as much again
        # The distance is asked up to cutoff + _HORIZON so that a pair outside the cutoff keeps a bound that
        # lets it be skipped for the next ticks (distmax does not change the work of a call). Each call writes
        # its witness points into the pair's row of _fromto; the loop does nothing else, as every
        # per-iteration Python operation costs about as much as a call.
        distance, horizon = mujoco.mj_geomDistance, cutoff + _HORIZON
        r = np.array([distance(m, d, ga, gb, horizon, row) for ga, gb, row in compress(self._calls, look.tolist())])
        self._level[looked] = r + moved[looked]  # r exact below the horizon; r = horizon means d ≥ horizon
        within = r < cutoff
        idx = looked[within]
        dist = r[within]
        K = idx.size
        if K == 0:
            return DistanceQuery(idx, dist, np.zeros((0, 6)), np.zeros((0, 3)), np.zeros((0, self.robot.nv)),
                                 len(self.pairs))
        ft = self._fromto[idx]
        # w = [e, p_b × p_a] / d = [u, −(u × p_a)] with e = p_a − p_b, u = e/d: the gradient direction for
        # either sign of d (MuJoCo's segment runs from geom a to geom b, |e| = |d|). Computed as w.T (6, K)
        # from the points' columns pts = ft.T: every operand is then a contiguous block of rows, several times
        # cheaper per numpy call than the strided column slices of (K, 6).
        pts = ft.T.copy()
        w = np.empty((6, K))
        np.subtract(pts[:3], pts[3:], out=w[:3])
        g = np.multiply(pts[_CROSS_B], pts[_CROSS_A])
        np.subtract(g[:3], g[3:], out=w[3:])
        if dist.min() > 1e-9:  # the common case, one scalar test: no pair touches or penetrates
            w /= dist
        else:
            touching = np.abs(dist) <= 1e-9
            if touching.any():
                # The geoms just touch: use the direction between the centres, through the contact point.
                c = d.geom_xpos[self._geom_a[idx]] - d.geom_xpos[self._geom_b[idx]]
                c /= np.maximum(np.linalg.norm(c, axis=1, keepdims=True), 1e-12)
                p_a = ft[:, :3]
                cross = c[:, _NEXT] * p_a[:, _PREV] - c[:, _PREV] * p_a[:, _NEXT]
                w[:, touching] = np.hstack([c, -cross])[touching].T
                w[:, ~touching] /= dist[~touching]
            else:
                w /= dist
        # ∂d/∂q = uᵀ(J_a − J_b) with J_p = (J_v − [p]× J_ω)·support(body), from Pinocchio's WORLD data.J.
        jacobian = w.T @ self.robot.data.J
        jacobian *= self._support_diff[idx]
        return DistanceQuery(idx, dist, ft, np.negative(w[:3].T), jacobian, len(self.pairs))


# Tolerance of the skip test, m: well above mj_geomDistance's round-off, far below any margin.
_SLACK = 1e-6
# How far beyond the cutoff an exact query measures, m (see Scene.query_current).
_HORIZON = 0.2


def _motion_bound(m: mujoco.MjModel, geom: int) -> np.ndarray:
    """L (nq,): how far any point of ``geom`` can move per unit change of each qpos coordinate (m per rad
    for a hinge, 1 for a slide; 0 for the joints not supporting it). Inf for joint types without a bound."""
    out = np.zeros(m.nq)
    body = int(m.geom_bodyid[geom])
    reach = float(np.linalg.norm(m.geom_pos[geom]) + m.geom_rbound[geom])  # from the body origin
    while body > 0:
        for j in range(m.body_jntadr[body], m.body_jntadr[body] + m.body_jntnum[body]):
            kind, adr = m.jnt_type[j], m.jnt_qposadr[j]
            if kind == mujoco.mjtJoint.mjJNT_HINGE:
                out[adr] = reach + float(np.linalg.norm(m.jnt_pos[j]))
            elif kind == mujoco.mjtJoint.mjJNT_SLIDE:
                out[adr] = 1.0
            else:  # free or ball joint: quaternion coordinates, no per-coordinate bound here
                out[adr:adr + (7 if kind == mujoco.mjtJoint.mjJNT_FREE else 4)] = np.inf
        reach += float(np.linalg.norm(m.body_pos[body]))
        body = int(m.body_parentid[body])
    return out


# Coordinates of a fromto row (p_a, p_b) for (p_b × p_a)_i = pb_{i+1} pa_{i+2} − pb_{i+2} pa_{i+1}: the
# products _CROSS_B · _CROSS_A hold both terms, the first in entries 0:3 and the second in 3:6.
_CROSS_B = np.array([4, 5, 3, 5, 3, 4])
_CROSS_A = np.array([2, 0, 1, 1, 2, 0])
# Index rotations for a row-wise cross product: (a × b)_i = a_{i+1} b_{i+2} − a_{i+2} b_{i+1}.
_NEXT = np.array([1, 2, 0])
_PREV = np.array([2, 0, 1])
