"""The collision scene and the distance query behind the obstacle penalty (P eqs 17, 21; method.md 5, 10).

The obstacles (``wbc.obstacles``) are static world geoms added with ``mujoco.MjSpec`` after the robot, so the
robot stays the first body and qpos keeps the Pinocchio order.

``Scene.query(q)`` runs one ``mj_kinematics`` and one ``mj_collision`` over the scene's pairs declared as
MuJoCo ``<pair>`` elements with margin = ``cutoff`` (MuJoCo's own broadphase and colliders, in C); for
each pair within the cutoff it returns the signed distance (negative when penetrating), the world witness
points, the unit normal and the distance Jacobian ∂d/∂q (1×nv)
= ((p_a − p_b)/d)ᵀ (J_a − J_b), J_a, J_b the 3×nv point Jacobians of the witness points on their bodies
(J_b = 0 for an obstacle), from the robot model's WORLD joint Jacobians; the result keeps compact rows for
the pairs within the cutoff (``DistanceQuery``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import NamedTuple

import mujoco
import numpy as np
import pinocchio as pin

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
    several contacts: ascending, the pairs whose geoms MuJoCo orders (b, a) after the others; see the contact
    codes of ``Scene``).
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
    active_jacobian: np.ndarray
    n_pairs: int
    # behind the points and normals, built on first access: each active contact's column [dist; p; frame]
    # (13, K) with p its midpoint and the frame's first row n its normal (from its geom 1 to its geom 2), and
    # its code (K,) in ``Scene``: below n_pairs when geom 1 is geom a, so that n points from a to b
    _contacts: np.ndarray = field(repr=False)
    _code: np.ndarray = field(repr=False)

    @cached_property
    def active_normal(self) -> np.ndarray:
        sign = np.where(self._code < self.n_pairs, 1.0, -1.0)
        return np.multiply(self._contacts[4:7].T, sign[:, None], order="C")

    @cached_property
    def active_points(self) -> np.ndarray:
        mid = self._contacts[1:4].T
        half = self.active_normal * (0.5 * self.active_distance[:, None])  # p_a = mid − ½d·n, p_b = mid + ½d·n
        return np.hstack((mid - half, mid + half))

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
    def _of(cls, active: np.ndarray, active_distance: np.ndarray, active_jacobian: np.ndarray, n_pairs: int,
            contacts: np.ndarray, code: np.ndarray) -> DistanceQuery:
        """The query of these fields, without the frozen ``__init__`` (one ``object.__setattr__`` per field,
        ~0.4 us per query more)."""
        query = object.__new__(cls)
        query.__dict__.update(active=active, active_distance=active_distance, active_jacobian=active_jacobian,
                              n_pairs=n_pairs, _contacts=contacts, _code=code)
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
        self._check_data = mujoco.MjData(self._collision_model)  # ``pair_distances``, apart from the query's views
        self._qpos = self._collision_data.qpos  # a view: one binding call less per query
        self._contact_values: np.ndarray | None = None  # ``_contact_views``, on the first query with contacts
        self._contact_geoms: np.ndarray | None = None
        self._contact_bytes = 0  # sizeof(mjContact) once the views are built
        self._layouts: dict[bytes, _ContactLayout] = {}  # by the contacts' geom pairs, as bytes
        # MuJoCo orders the compiled pairs and each contact's two geoms by its own rules (body, then geom type),
        # so a contact is identified by its ordered geoms: code k when they come as pair k's (a, b), P + k when
        # as (b, a); 2P for none. The normal n points from the contact's geom 1 to its geom 2.
        P = len(self.pairs)
        code_of = np.full((m.ngeom, m.ngeom), 2 * P, dtype=int)
        code_of[self._geom_a, self._geom_b] = np.arange(P)
        code_of[self._geom_b, self._geom_a] = np.arange(P, 2 * P)
        self._code_flat = code_of.reshape(-1)  # read at geom_1·ngeom + geom_2 (one take, no 2-D fancy index)
        self._geom_stride = np.array([m.ngeom, 1], dtype=np.int32)
        self._code_pair = np.tile(np.arange(P), 2)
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
        # Both witness points lie on one line along the normal, so both carry the same row of J and the
        # pair's Jacobian is that row masked by −(support_1 − support_2) in the contact's order: by code.
        b_minus_a = self._support[slot_b] - self._support[slot_a]
        self._code_support = np.concatenate((b_minus_a, -b_minus_a))

    def query(self, q: np.ndarray) -> DistanceQuery:
        """Distances, witness points, normals and distance Jacobians of the pairs within the cutoff at q (nq,).

        Updates the robot model to q (a no-op if it is already there), then runs ``query_current``.
        """
        self.robot.update(q)
        return self.query_current()

    def query_current(self) -> DistanceQuery:
        """``query`` at the robot model's configuration ``robot.q``, its kinematics already run by the caller:
        one ``mj_kinematics`` and one ``mj_collision`` on the scene's pair model (see ``__init__``)."""
        m, d = self._collision_model, self._collision_data
        self._qpos[:] = self.robot.q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)
        n = d.ncon
        if n == 0:
            return DistanceQuery._of(np.zeros(0, dtype=int), np.zeros(0), np.zeros((0, self.robot.nv)),
                                 len(self.pairs), np.zeros((13, 0)), np.zeros(0, dtype=int))
        # The views rest on MuJoCo writing its contacts at the start of the arena (``_contact_views``): they are
        # rebuilt unless the arena holds just the n contacts. (d.parena is one int; reading a contact through the
        # bindings builds a contact list, ~3 us in the tick.)
        if d.parena != n * self._contact_bytes:
            self._contact_values, self._contact_geoms = _contact_views(d)
            self._contact_bytes = self._contact_values.strides[0]
        geoms = self._contact_geoms[:n]
        key = geoms.tobytes()
        layout = self._layouts.get(key)
        if layout is None:
            if len(self._layouts) >= _LAYOUTS:
                self._layouts.clear()
            layout = self._layouts[key] = self._layout(geoms)
        # C (13, K): the kept contacts' [dist; pos; frame] by rows, copied out of MuJoCo's buffer (rewritten by
        # the next call) in one gather.
        values = self._contact_values[:n].T
        if layout.runs is None:
            C = values.copy()
        else:  # each pair's nearest contact: the first minimum of its run (the padding repeats a later one)
            nearest = values[0].take(layout.runs).argmin(axis=1)
            nearest += layout.offsets
            C = values.take(layout.runs.take(nearest), axis=1)
        # X = [n; p ⊗ n] (12, K), a column per contact with p its midpoint and n its normal: by rows, each
        # product runs along the contacts. M = L J = [J_v; E J_ω] (12, nv), with (p × n)_i = Σ_jk ε_ijk p_j n_k
        # = (p ⊗ n)·E: −(Xᵀ M)·support = −nᵀ(J_1 − J_2) with J_x = J_v − [p]× J_ω, the distance Jacobian, in
        # two products.
        X = C.take(_X_ROWS, axis=0)
        X[3:] *= C.take(_N_ROWS, axis=0)
        jacobian = X.T.dot(_POINT_ROWS.dot(self.robot.data.J))
        jacobian *= layout.support
        return DistanceQuery._of(self._code_pair[layout.code], C[0], jacobian, len(self.pairs), C, layout.code)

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

    def _layout(self, geoms: np.ndarray) -> _ContactLayout:
        """The ``_ContactLayout`` of the contacts between ``geoms`` (ncon, 2), in MuJoCo's order."""
        # (ndarray methods: the np.* wrappers and 2-D fancy indexing cost ~0.5 us more per call at these sizes)
        code = self._code_flat.take(geoms.dot(self._geom_stride))
        # mj_collision runs each pair once, so a pair's contacts are consecutive: one run per pair
        start = np.flatnonzero(np.concatenate(([True], code[1:] != code[:-1])))
        if start.size == code.size:
            return _ContactLayout(code, None, None, self._code_support.take(code, axis=0))
        length = np.diff(start, append=code.size)
        by_code = np.argsort(code[start])
        start, length = start[by_code], length[by_code]
        width = int(length.max())
        runs = start[:, None] + np.minimum(np.arange(width), length[:, None] - 1)
        code = code[start]
        return _ContactLayout(code, runs, width * np.arange(code.size), self._code_support.take(code, axis=0))


class _ContactLayout(NamedTuple):
    """What a query reads off the sequence of its contacts' geom pairs alone, kept per sequence (it changes
    on ~5 % of the bench's ticks). A collider may report several contacts for a pair (box faces): the query
    keeps the nearest of each (ties: the first), the pairs then in ascending code order; with one contact
    per pair it keeps them all in MuJoCo's order.

    code (K,): the kept contacts' codes (``Scene``), in the query's order. runs (K, L): when some pair reported
    several contacts, each kept pair's contact positions in MuJoCo's order, padded with its last one; else
    None. offsets (K,): L·arange(K), the flat index of each row of runs. support (K, nv): the kept pairs'
    Jacobian masks.
    """

    code: np.ndarray
    runs: np.ndarray | None
    offsets: np.ndarray | None
    support: np.ndarray


# Contact layouts a scene keeps (``Scene._layouts``), forgotten all at once when full.
_LAYOUTS = 64


def _contact_views(d: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
    """Views of ``d``'s contact array, which every mj_collision writes at the start of ``d``'s arena
    (``mj_clearEfc``): [dist, pos, frame] (rows, 13) and geom (rows, 2), rows = as many mjContacts as the arena
    holds, sliced to ``d.ncon`` per query (one slice instead of a binding array per field). Built from the
    bindings' own field arrays, so ``d.ncon`` must be > 0."""
    contact = d.contact
    dist, geom = contact.dist, contact.geom
    address = dist.__array_interface__["data"][0]
    size = dist.strides[0]
    if (contact.pos.__array_interface__["data"][0] != address + 8
            or contact.frame.__array_interface__["data"][0] != address + 32):
        raise RuntimeError("mjContact layout: expected dist, pos[3], frame[9] at its start")
    rows = d.narena // size
    values = np.lib.stride_tricks.as_strided(dist, (rows, 13), (size, dist.itemsize), writeable=False)
    geoms = np.lib.stride_tricks.as_strided(geom, (rows, 2), (size, geom.itemsize), writeable=False)
    return values, geoms


# L (12, 6) = blkdiag(I₃, E) with E (9, 3), E[3j + k, i] = ε_ijk, so that (p ⊗ n).reshape(9) · E = p × n.
_POINT_ROWS = np.zeros((12, 6))
_POINT_ROWS[:3, :3] = np.eye(3)
for _i, _j, _k in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
    _POINT_ROWS[3 + 3 * _j + _k, 3 + _i], _POINT_ROWS[3 + 3 * _k + _j, 3 + _i] = 1.0, -1.0
# Rows of C = [dist; pos; frame] gathered into X = [n; p ⊗ n]: n (rows 4:7), then p_j (row 1 + j) three times,
# each multiplied by n_k in row 3 + 3j + k.
_X_ROWS = np.concatenate((np.arange(4, 7), 1 + np.repeat(np.arange(3), 3)))
_N_ROWS = np.tile(np.arange(4, 7), 3)
