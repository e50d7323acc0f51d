"""The collision scene and the distance query behind the obstacle penalty (P eqs 17, 21; method.md 5, 10).

The obstacles (``wbc.obstacles``) are static world geoms added with ``mujoco.MjSpec`` after the robot, so the
robot stays the first body and qpos keeps the Pinocchio order.

``Scene.query(q)`` runs one ``mj_kinematics`` and one ``mj_collision`` over the scene's pairs declared as
MuJoCo ``<pair>`` elements with margin = ``cutoff`` (MuJoCo's own broadphase and colliders, in C); for
each pair within the cutoff it returns the signed distance (negative when penetrating), the world witness
points, the unit normal and the distance Jacobian ∂d/∂q (1×nv)
= ((p_a − p_b)/d)ᵀ (J_a − J_b), J_a, J_b the 3×nv point Jacobians of the witness points on their bodies
(J_b = 0 for an obstacle), from the robot model's WORLD joint Jacobians; the result keeps compact rows for
the pairs within the cutoff (``DistanceQuery``). MuJoCo's contacts are read through its public bindings
(``MjData.contact``) and turned into those rows by one compiled kernel, ``contact_rows``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import mujoco
import numpy as np
import pinocchio as pin
from numba import njit

from wbc.errors import ConfigError
from wbc.obstacles import OBSTACLE_CONAFFINITY, OBSTACLE_CONTYPE, SHAPES, Obstacle
from wbc.robot import RobotModel

# Default distance cutoff, metres: beyond it |f′(d)| < 1e-3 for the default α = 40 1/m, β = 1.
DEFAULT_CUTOFF = 0.3

# Self-collision candidates of a dual-arm robot whose arm geoms are named <side>_<link>: each arm link
# against the other arm, the trunk and its own non-adjacent links. Pairs that overlap by construction
# (adjacent links sharing a joint) are left out.
ARM_LINKS = ("upper_arm", "forearm", "hand")
TRUNK_GEOMS = ("torso", "shoulder_bar", "neck", "head", "base_platform", "base_column")
ADJACENT = {("upper_arm", "shoulder_bar"), ("upper_arm", "forearm"), ("forearm", "hand")}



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

    active (K,): indices of the pairs within the cutoff, each once, in MuJoCo's pair order (when a pair reported
    several contacts: ascending; see ``contact_rows``).
    Compact rows, row r for pair active[r]: active_distance (K,) signed distance in metres (negative when
    penetrating); active_points (K, 6) world witness points p_a on geom a (robot, columns 0:3) and p_b on geom
    b (obstacle or other robot link, 3:6); active_normal (K, 3) unit vector (p_b − p_a)/d, along which moving
    b away from a increases d; active_jacobian (K, nv) ∂d/∂q = −normalᵀ(J_a − J_b). ``distance`` (P,),
    ``witness_a``, ``witness_b``, ``normal`` (P, 3) and ``jacobian`` (P, nv) are the same per pair, built on
    first access: +inf and zeros outside the cutoff. Fresh arrays each query, so a result can be kept across
    ticks.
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

    @classmethod
    def _of(cls, active: np.ndarray, active_distance: np.ndarray, active_points: np.ndarray,
            active_normal: np.ndarray, active_jacobian: np.ndarray, n_pairs: int) -> DistanceQuery:
        """The query of these fields, without the frozen ``__init__`` (it sets each field through
        ``object.__setattr__``, once per query)."""
        query = object.__new__(cls)
        query.__dict__.update(active=active, active_distance=active_distance, active_points=active_points,
                              active_normal=active_normal, active_jacobian=active_jacobian, n_pairs=n_pairs)
        return query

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
        m = self.model
        robot_geoms = [m.geom(i).name for i in range(m.ngeom) if m.geom_bodyid[i] > 0]
        pairs = [(a, ob.name) for a in robot_geoms for ob in self.obstacles]
        self.obstacle_pairs = np.arange(len(pairs))
        self_pairs = default_self_pairs(robot_geoms) if self_collision else []
        self.self_pairs = np.arange(len(pairs), len(pairs) + len(self_pairs))
        self.pairs: tuple[tuple[str, str], ...] = tuple(pairs + self_pairs)
        self._geom_a = np.array([m.geom(a).id for a, _ in self.pairs], dtype=int)
        self._geom_b = np.array([m.geom(b).id for _, b in self.pairs], dtype=int)
        # The query's own model: the same geoms (same ids), every pair declared as a MuJoCo <pair> with margin
        # = cutoff and every other contact filtered out, so one mj_collision runs the broadphase and the
        # narrowphase of exactly these pairs in C and reports each one closer than the cutoff as contacts.
        # A pair's colliders are the ones mj_geomDistance calls with distmax = cutoff, so the distances are the
        # same (tested); ``model`` keeps the MJCF's contact bits for simulation and for other libraries.
        for geom in spec.geoms:
            geom.contype = geom.conaffinity = 0
        for a, b in self.pairs:
            pair = spec.add_pair()
            pair.geomname1, pair.geomname2, pair.margin = a, b, self.cutoff
        self._collision_model = spec.compile()
        self._collision_data = mujoco.MjData(self._collision_model)
        self._check_data = mujoco.MjData(self._collision_model)  # ``pair_distances``, apart from the query's data
        self._qpos = self._collision_data.qpos  # a view: one binding call less per query
        # The rows of a query without contacts: arrays without an element to overwrite, shared by every such query.
        self._no_rows = (np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros((0, 6)), np.zeros((0, 3)),
                         np.zeros((0, robot.nv)))
        # MuJoCo orders the compiled pairs and each contact's two geoms by its own rules (body, then geom type),
        # so a contact is identified by its ordered geoms: code k when they come as pair k's (a, b), P + k when
        # as (b, a); 2P for none. The normal n points from the contact's geom 1 to its geom 2.
        P = len(self.pairs)
        self._code_of = np.full((m.ngeom, m.ngeom), 2 * P, dtype=np.int64)
        self._code_of[self._geom_a, self._geom_b] = np.arange(P)
        self._code_of[self._geom_b, self._geom_a] = np.arange(P, 2 * P)
        self._code_flat = self._code_of.reshape(-1)  # read at geom_1·ngeom + geom_2 (one take, no 2-D fancy index)
        self._geom_stride = np.array([m.ngeom, 1], dtype=np.int32)
        self._code_pair = np.tile(np.arange(P), 2)
        # Witness-point Jacobians come from Pinocchio's WORLD joint Jacobian data.J (filled by robot.update):
        # a point p on body B moves with J_p = (J_v − [p]× J_ω) restricted to the joints supporting B.
        # Row len(bodies) of the support mask is the world (no joint moves it).
        bodies = sorted({int(m.geom_bodyid[g]) for g in np.concatenate([self._geom_a, self._geom_b])} - {0})
        support = np.zeros((len(bodies) + 1, robot.nv))
        for i, body in enumerate(bodies):
            frame = robot.model.frames[robot.model.getFrameId(m.body(body).name, pin.FrameType.BODY)]
            for joint in robot.model.supports[frame.parentJoint][1:]:
                support[i, robot.model.joints[joint].idx_v] = 1.0
        slot = {b: i for i, b in enumerate(bodies)} | {0: len(bodies)}
        slot_a = [slot[int(m.geom_bodyid[g])] for g in self._geom_a]
        slot_b = [slot[int(m.geom_bodyid[g])] for g in self._geom_b]
        # Both witness points lie on one line along the normal, so both carry the same row of J and pair k's
        # Jacobian is that row masked by support_b − support_a (P, nv).
        self._support = support[slot_b] - support[slot_a]

    def query(self, q: np.ndarray) -> DistanceQuery:
        """Distances, witness points, normals and distance Jacobians of the pairs within the cutoff at q (nq,).

        Updates the robot model to q (a no-op if it is already there), then runs ``query_current``.
        """
        self.robot.update(q)
        return self.query_current()

    def query_current(self) -> DistanceQuery:
        """``query`` at the robot model's configuration ``robot.q``, its kinematics already run by the caller:
        one ``mj_kinematics`` and one ``mj_collision`` on the scene's pair model (see ``__init__``), the contacts
        then turned into the query's rows by ``contact_rows``."""
        m, d = self._collision_model, self._collision_data
        self._qpos[:] = self.robot.q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)
        if d.ncon == 0:
            return DistanceQuery._of(*self._no_rows, len(self.pairs))
        # The bindings' contact arrays are views of MuJoCo's buffer, rewritten by the next mj_collision: the
        # kernel copies what it keeps into fresh arrays, allocated here (cheaper than returning arrays from a
        # kernel) for all n contacts and cut to the K kept.
        n, nv = d.ncon, self.robot.nv
        active, distance, points, normal, jacobian = (np.empty(n, dtype=np.int64), np.empty(n), np.empty((n, 6)),
                                                      np.empty((n, 3)), np.empty((n, nv)))
        contact = d.contact
        k = contact_rows(contact.dist, contact.pos, contact.frame, contact.geom, self._code_of, self._support,
                         self.robot.data.J, active, distance, points, normal, jacobian)
        if k < n:
            active, distance, points, normal, jacobian = active[:k], distance[:k], points[:k], normal[:k], jacobian[:k]
        return DistanceQuery._of(active, distance, points, normal, jacobian, len(self.pairs))

    def pair_distances(self, q: np.ndarray) -> np.ndarray:
        """Signed distance (P,) of every pair at q (nq,), +inf beyond the cutoff: the query's mj_collision without
        witness points or Jacobians, and without touching the robot model (checks of configurations ahead)."""
        m, d = self._collision_model, self._check_data
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)
        out = np.full(len(self.pairs), np.inf)
        if d.ncon:
            contact = d.contact
            codes = self._code_pair.take(self._code_flat.take(contact.geom.dot(self._geom_stride)))
            np.minimum.at(out, codes, contact.dist)
        return out


@njit(cache=True)
def contact_rows(dist: np.ndarray, pos: np.ndarray, frame: np.ndarray, geom: np.ndarray, code_of: np.ndarray,
                 support: np.ndarray, J: np.ndarray, active: np.ndarray, distance: np.ndarray, points: np.ndarray,
                 normal: np.ndarray, jacobian: np.ndarray) -> int:
    """The query's rows (``DistanceQuery``) from n MuJoCo contacts between P pairs into the first K rows of
    active (n,), distance (n,), points (n, 6), normal (n, 3) and jacobian (n, nv); returns K.

    dist (n,), midpoint pos (n, 3), frame (n, 9) whose first row is the normal from the contact's geom 1 to its
    geom 2, geom (n, 2): the contacts; code_of (ngeom, ngeom) the contact codes of ``Scene``; support (P, nv)
    pair k's Jacobian mask support_b − support_a; J (6, nv) Pinocchio's WORLD joint Jacobians [J_v; J_ω].
    A collider may report several contacts for a pair (box faces; mj_collision runs each pair once, so they
    are consecutive): then each pair's nearest contact is kept (ties and NaN as ``np.argmin``: the first), the
    pairs in ascending code order; with one contact per pair all are kept in MuJoCo's order. With n the kept
    contact's normal oriented from a to b and p its midpoint, p_a = p − ½d·n, p_b = p + ½d·n, and the row is
    ∂d/∂q = nᵀ(J_b − J_a) = (nᵀ J_v + (p × n)ᵀ J_ω)·support (J_x = J_v − [p]× J_ω at either witness point, both
    on one line along n). Compiled (numba); ``.py_func`` is the same code in Python."""
    n_pairs = support.shape[0]
    n = dist.shape[0]
    code = np.empty(n, dtype=np.int64)
    for i in range(n):
        code[i] = code_of[geom[i, 0], geom[i, 1]]
        if code[i] == 2 * n_pairs:
            raise ValueError("a contact between geoms of no declared pair")
    runs = 1
    for i in range(1, n):
        if code[i] != code[i - 1]:
            runs += 1
    kept = np.empty(runs, dtype=np.int64)
    if runs == n:
        for i in range(n):
            kept[i] = i
    else:
        nearest = np.empty(runs, dtype=np.int64)
        r = 0
        nearest[0] = 0
        for i in range(1, n):
            if code[i] != code[i - 1]:
                r += 1
                nearest[r] = i
            else:
                best = dist[nearest[r]]
                if best == best and (dist[i] < best or dist[i] != dist[i]):
                    nearest[r] = i
        order = np.argsort(code[nearest])
        for r in range(runs):
            kept[r] = nearest[order[r]]
    for r in range(runs):
        c = kept[r]
        k = code[c]
        sign = 1.0
        if k >= n_pairs:
            k -= n_pairs
            sign = -1.0
        d = dist[c]
        active[r] = k
        distance[r] = d
        n0, n1, n2 = frame[c, 0] * sign, frame[c, 1] * sign, frame[c, 2] * sign
        normal[r, 0], normal[r, 1], normal[r, 2] = n0, n1, n2
        p0, p1, p2 = pos[c, 0], pos[c, 1], pos[c, 2]
        half = 0.5 * d
        points[r, 0], points[r, 1], points[r, 2] = p0 - n0 * half, p1 - n1 * half, p2 - n2 * half
        points[r, 3], points[r, 4], points[r, 5] = p0 + n0 * half, p1 + n1 * half, p2 + n2 * half
        c0, c1, c2 = p1 * n2 - p2 * n1, p2 * n0 - p0 * n2, p0 * n1 - p1 * n0  # p × n
        for j in range(J.shape[1]):
            jacobian[r, j] = (n0 * J[0, j] + n1 * J[1, j] + n2 * J[2, j] + c0 * J[3, j] + c1 * J[4, j]
                              + c2 * J[5, j]) * support[k, j]
    return runs
