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

``Scene.query(q)`` runs one ``mj_kinematics`` and one ``mj_geomDistance`` per pair that a bounding-sphere
test cannot rule out within ``cutoff``; for each pair it returns the signed distance (negative when
penetrating), the world witness points, the unit normal and the distance Jacobian ∂d/∂q (1×nv)
= ((p_a − p_b)/d)ᵀ (J_a − J_b), J_a, J_b the 3×nv point Jacobians of the witness points on their bodies
(J_b = 0 for an obstacle), from the robot model's LOCAL_WORLD_ALIGNED body Jacobians.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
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
    """Result of ``Scene.query``: one row per pair of ``Scene.pairs`` (P pairs, nv joints).

    active (K,): indices of the pairs within the cutoff; the other rows hold distance +inf and zeros.
    distance (P,): signed distance in metres (negative when penetrating). witness_a, witness_b (P, 3): world
    witness points on geom a (robot) and geom b (obstacle or other robot link). normal (P, 3): unit vector
    (p_b − p_a)/d, along which moving b away from a increases d. jacobian (P, nv): ∂d/∂q = −normalᵀ(J_a − J_b).
    Fresh arrays each query, so a result can be kept across ticks.
    """

    distance: np.ndarray
    witness_a: np.ndarray
    witness_b: np.ndarray
    normal: np.ndarray
    jacobian: np.ndarray
    active: np.ndarray

    def nearest(self, among: np.ndarray | None = None) -> int | None:
        """Index of the nearest pair (among the pair indices ``among`` if given), None if none is in the cutoff."""
        idx = self.active if among is None else self.active[np.isin(self.active, among)]
        return None if idx.size == 0 else int(idx[np.argmin(self.distance[idx])])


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
        self._slot_a = np.array([slot[int(m.geom_bodyid[g])] for g in self._geom_a], dtype=int)
        self._slot_b = np.array([slot[int(m.geom_bodyid[g])] for g in self._geom_b], dtype=int)
        # Broad phase: a lower bound on each pair's distance from the robot geom's bounding sphere and, for a
        # static obstacle, its world-axes bounding box (the loose bounding sphere of a flat table would
        # keep every robot geom a candidate).
        self.data.qpos[:] = robot.q_home
        mujoco.mj_kinematics(m, self.data)
        static = m.geom_bodyid[self._geom_b] == 0
        R_b = self.data.geom_xmat[self._geom_b].reshape(-1, 3, 3)
        self._half_b = np.where(static[:, None], np.einsum("kij,kj->ki", np.abs(R_b), m.geom_aabb[self._geom_b, 3:]),
                                0.0)
        self._radius = m.geom_rbound[self._geom_a] + np.where(static, 0.0, m.geom_rbound[self._geom_b])
        self._xpos = self.data.geom_xpos
        P = len(self.pairs)
        self._fromto = np.zeros((P, 6))
        self._rows = [self._fromto[k] for k in range(P)]
        self._ids = list(zip(self._geom_a.tolist(), self._geom_b.tolist(), strict=True))
        self._raw = np.zeros(P)

    def query(self, q: np.ndarray) -> DistanceQuery:
        """Distances, witness points, normals and distance Jacobians of every pair at q (nq,).

        Updates the robot model to q (a no-op if it is already there) and runs one mj_kinematics.
        """
        self.robot.update(q)
        m, d = self.model, self.data
        d.qpos[:] = self.robot.q
        mujoco.mj_kinematics(m, d)
        gap = np.maximum(np.abs(self._xpos[self._geom_a] - self._xpos[self._geom_b]) - self._half_b, 0.0)
        lower = np.sqrt(np.einsum("ki,ki->k", gap, gap)) - self._radius
        candidates = np.flatnonzero(lower < self.cutoff)
        fromto, raw, rows, ids, cutoff = self._fromto, self._raw, self._rows, self._ids, self.cutoff
        for k in candidates.tolist():
            ga, gb = ids[k]
            raw[k] = mujoco.mj_geomDistance(m, d, ga, gb, cutoff, rows[k])
        active = candidates[raw[candidates] < cutoff]
        ft, dist = fromto[active], raw[active]
        e = ft[:, :3] - ft[:, 3:]
        # (p_a − p_b)/d is the gradient direction for either sign of d (MuJoCo's segment runs from geom a
        # to geom b, |p_a − p_b| = |d|); when the geoms just touch, use the direction between the centres.
        touching = np.abs(dist) <= 1e-9
        if touching.any():
            c = self._xpos[self._geom_a[active]] - self._xpos[self._geom_b[active]]
            c /= np.maximum(np.linalg.norm(c, axis=1, keepdims=True), 1e-12)
            e = np.where(touching[:, None], c, e)
            dist = np.where(touching, 1.0, dist)
        u = e / dist[:, None]
        # ∂d/∂q = uᵀ(J_a − J_b) with J_p = (J_v − [p]× J_ω)·support(body): rows uᵀJ_v − (u × p)ᵀ J_ω.
        J_world = self.robot.data.J
        points = ft.reshape(-1, 2, 3)
        u2 = u[:, None, :]
        u_cross_p = u2[..., _NEXT] * points[..., _PREV] - u2[..., _PREV] * points[..., _NEXT]
        linear = u @ J_world[:3]
        angular = (u_cross_p.reshape(-1, 3) @ J_world[3:]).reshape(active.size, 2, self.robot.nv)
        jacobian = ((linear - angular[:, 0]) * self._support[self._slot_a[active]]
                    - (linear - angular[:, 1]) * self._support[self._slot_b[active]])
        P, nv = len(self.pairs), self.robot.nv
        out = DistanceQuery(np.full(P, np.inf), np.zeros((P, 3)), np.zeros((P, 3)), np.zeros((P, 3)),
                            np.zeros((P, nv)), active)
        out.distance[active], out.witness_a[active], out.witness_b[active] = raw[active], ft[:, :3], ft[:, 3:]
        out.normal[active], out.jacobian[active] = -u, jacobian
        return out


# Index rotations for a row-wise cross product: (a × b)_i = a_{i+1} b_{i+2} − a_{i+2} b_{i+1}.
_NEXT = np.array([1, 2, 0])
_PREV = np.array([2, 0, 1])
