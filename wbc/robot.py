"""The robot model: one Pinocchio model loaded from the robot's MJCF, plus the data the controller needs.

``RobotDescription`` is the robot folder as data (``robots/<name>/robot.toml`` next to the MJCF).
``RobotModel`` owns the Pinocchio model and data: ``update(q)`` runs one kinematics pass, after which
placements and Jacobians of any frame are read from a per-configuration cache.

Joint order is Pinocchio's (depth-first over the MJCF tree), identical to MuJoCo's ``qpos`` order; for
humanoid15: ``q = [base_x, base_y, base_yaw, hip(3), neck(2), right_arm(5), left_arm(5)]`` (nq = nv = 18).
Units: metres and radians. Twists are ordered linear first, ``[v; ω]`` (method.md 0).
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from wbc.errors import ConfigError, InputError
from wbc.fields import Fields, number, read_text, read_toml

_REFERENCES = {
    "world": pin.ReferenceFrame.WORLD,
    "local_world_aligned": pin.ReferenceFrame.LOCAL_WORLD_ALIGNED,
    "local": pin.ReferenceFrame.LOCAL,
}
# robot.toml: its top-level fields, the frames and groups every robot needs (the hands' tasks and chains use
# them), the base geometry and the per-joint limits.
_TOP_FIELDS = ("name", "mjcf", "home_keyframe", "frames", "chains", "base", "limits")
HAND_FRAMES = ("left_hand", "right_hand")
_ARM_GROUPS = ("left_arm", "right_arm")
_BASE_FIELDS = ("wheel_radius", "track_width", "max_wheel_speed")
LIMIT_FIELDS = ("velocity", "acceleration", "jerk")


class Chain(str, Enum):
    """Which joints form a hand's Jacobian columns (method.md 11.1; default ``HIP_ARM``, 8 columns)."""

    ARM = "arm"
    HIP_ARM = "hip_arm"
    BASE_HIP_ARM = "base_hip_arm"

    def groups(self, side: str) -> tuple[str, ...]:
        arm = f"{side}_arm"
        return {Chain.ARM: (arm,), Chain.HIP_ARM: ("hip", arm), Chain.BASE_HIP_ARM: ("base", "hip", arm)}[self]


def data_directory(name: str) -> Path:
    """The package's data folder ``name`` ('robots', 'scenarios'): a wheel's bundled copy ``wbc/_name``, else
    the source tree's ``name/``."""
    here = Path(__file__).resolve().parent
    for candidate in (here / f"_{name}", here.parent / name):
        if candidate.is_dir():
            return candidate
    raise ConfigError(f"no {name} folder found next to {here}")


def robots_directory() -> Path:
    """The folder holding the robot descriptions (``data_directory``)."""
    return data_directory("robots")


@dataclass(frozen=True)
class KinematicLimits:
    """Per-joint limits over the velocity vector, shapes (nv,). Position limits are ±inf where unbounded."""

    q_min: np.ndarray
    q_max: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray


@dataclass(frozen=True)
class BaseGeometry:
    """Differential-drive base: two driven wheels a ``track_width`` apart, ``wheel_radius`` in metres."""

    wheel_radius: float
    track_width: float
    max_wheel_speed: float


@dataclass(frozen=True)
class RobotDescription:
    """A robot folder as data: its MJCF path, frames, joint groups, kinematic limits and base geometry."""

    name: str
    directory: Path
    mjcf_path: Path
    home_keyframe: str
    frames: Mapping[str, str]
    groups: Mapping[str, tuple[str, ...]]
    base: BaseGeometry
    # the limits as written, checked positive: {"group": {group: {field: (1 or len(group),)}},
    # "joint": {joint: {field: value}}}; RobotModel checks the joint names and fills (nv,) arrays
    raw_limits: Mapping[str, Mapping[str, Mapping[str, Any]]] = field(repr=False)

    @classmethod
    def load(cls, robot: str | Path = "humanoid15") -> RobotDescription:
        """Load ``robot.toml`` from a robot folder, given a robot name (``robots/<name>``) or a folder path.

        Every field is checked here (types, ranges, the required frames and groups); the joint and frame
        names and the MJCF itself are checked by ``RobotModel``. Errors are ``ConfigError`` naming the field.
        """
        path = Path(robot)
        directory = path if path.is_dir() else robots_directory() / str(robot)
        toml_path = directory / "robot.toml"
        if not toml_path.is_file():
            known = sorted(p.name for p in robots_directory().iterdir() if (p / "robot.toml").is_file())
            raise ConfigError(f"robot {str(robot)!r}: no robot.toml in {directory} (known robots: {known})")
        data = Fields(read_toml(toml_path), str(toml_path))
        data.keys(_TOP_FIELDS, required=("mjcf", "frames", "chains", "base", "limits"))
        mjcf_path = directory / data.string("mjcf")
        if not mjcf_path.is_file():
            raise data.error("mjcf", "the name of an MJCF file next to robot.toml")
        frames = data.table("frames")
        frames.keys(required=HAND_FRAMES)
        chains = data.table("chains")
        chains.keys(required=_ARM_GROUPS)
        groups = {group: chains.strings(group) for group, _ in chains.items()}
        base = data.table("base")
        base.keys(_BASE_FIELDS, required=_BASE_FIELDS)
        limits = data.table("limits")
        limits.keys(("group", "joint"))
        return cls(
            name=data.string("name", directory.name),
            directory=directory,
            mjcf_path=mjcf_path,
            home_keyframe=data.string("home_keyframe", "home"),
            frames={key: frames.string(key) for key, _ in frames.items()},
            groups=groups,
            base=BaseGeometry(*(base.number(key, above=0) for key in _BASE_FIELDS)),
            raw_limits={"group": _group_limits(limits.table("group", {}), groups),
                        "joint": _joint_limits(limits.table("joint", {}))},
        )


def _group_limits(table: Fields, groups: Mapping[str, tuple[str, ...]]) -> dict[str, dict[str, np.ndarray]]:
    """[limits.group.*]: each a known group's velocity, acceleration and jerk, a positive number or one per joint."""
    out = {}
    for group, _ in table.items():
        if group not in groups:
            raise ConfigError(f"{table.label(group)}: no such group in [chains] (groups: {list(groups)})")
        spec = table.table(group)
        spec.keys(LIMIT_FIELDS, required=LIMIT_FIELDS)
        size = len(groups[group])
        row = {}
        for key, value in spec.items():
            values = value if isinstance(value, list) else [value]
            if len(values) not in (1, size):
                raise spec.error(key, f"a number or {size} numbers (one per joint of the group)")
            row[key] = np.array([number(v, spec.label(key), above=0) for v in values])
        out[group] = row
    return out


def _joint_limits(table: Fields) -> dict[str, dict[str, float]]:
    """[limits.joint.*]: per-joint overrides, each a table of positive velocity, acceleration or jerk."""
    out = {}
    for joint, _ in table.items():
        spec = table.table(joint)
        spec.keys(LIMIT_FIELDS)
        out[joint] = {key: spec.number(key, above=0) for key, _ in spec.items()}
    return out


class RobotModel:
    """The Pinocchio model of a robot and a kinematics cache for one configuration.

    Call ``update(q)`` once per configuration; ``placement`` and ``jacobian`` then read from a cache, so
    every task and constraint of a tick shares one kinematics pass.

    Attributes:
        model, data: Pinocchio ``Model`` and ``Data``.
        joint_names: names in q order, length nq (= nv: every joint is a 1-DoF slide or hinge).
        limits: ``KinematicLimits`` (position limits from the MJCF, the rest from robot.toml).
        q_home: the home keyframe, shape (nq,).
    """

    def __init__(self, description: RobotDescription | str | Path = "humanoid15") -> None:
        if not isinstance(description, RobotDescription):
            description = RobotDescription.load(description)
        self.description = description
        read_text(description.mjcf_path)  # a non-UTF-8 byte: a ConfigError naming the file, not the parser's
        try:
            self.model: pin.Model = pin.buildModelFromMJCF(str(description.mjcf_path))
        except (RuntimeError, ValueError) as exc:
            # Pinocchio's text: a C++ location then "message:", or an XML error "<path>(<line>): ..."; one line
            detail = " ".join(str(exc).split("message:")[-1].split())
            detail = re.sub(re.escape(str(description.mjcf_path)) + r"\((\d+)\)", r"line \1", detail)
            raise ConfigError(f"{description.mjcf_path}: not a valid MJCF model: {detail}") from None
        self.data: pin.Data = self.model.createData()
        if self.model.nq != self.model.nv:
            raise ConfigError(f"{description.mjcf_path}: only 1-DoF slide/hinge joints are supported "
                              f"(nq={self.model.nq}, nv={self.model.nv})")
        self.nq: int = self.model.nq
        self.nv: int = self.model.nv
        self.joint_names: tuple[str, ...] = tuple(self.model.names[1:])
        self._joint_index = {name: i for i, name in enumerate(self.joint_names)}
        toml_path = description.directory / "robot.toml"
        self.group_indices: dict[str, np.ndarray] = {
            group: self.indices(joints, field=f"{toml_path}: chains.{group}")
            for group, joints in description.groups.items()
        }
        self.limits = self._load_limits()
        self.q_home = self._home()
        self._frame_ids: dict[str, int] = {}
        for key, frame in description.frames.items():
            if not self.model.existFrame(frame):
                raise ConfigError(f"{toml_path}: frames.{key} = {frame!r}: not a frame "
                                  f"(body, site or joint) of {description.mjcf_path.name}")
        self.q = np.full(self.nq, np.nan)
        self._q_key = b""
        self._jacobians: dict[tuple[str, str], np.ndarray] = {}
        self.update(self.q_home)

    # -- configuration -------------------------------------------------------------------------------

    def indices(self, joints: Sequence[str], field: str = "joints") -> np.ndarray:
        """Velocity indices of the named joints, shape (len(joints),)."""
        out = []
        for name in joints:
            if name not in self._joint_index:
                raise ConfigError(f"{field}: unknown joint {name!r} (joints: {list(self.joint_names)})")
            out.append(self._joint_index[name])
        return np.asarray(out, dtype=int)

    def chain_indices(self, side: str, chain: Chain | str = Chain.HIP_ARM) -> np.ndarray:
        """Columns of the hand Jacobian for ``side`` ('left' or 'right') over ``chain``, ascending."""
        if side not in ("left", "right"):
            raise InputError(f"side = {side!r}: expected 'left' or 'right'")
        chain = Chain(chain)
        missing = [g for g in chain.groups(side) if g not in self.group_indices]
        if missing:
            raise ConfigError(f"{self.description.name}: robot.toml [chains] lacks group(s) {missing}")
        return np.concatenate([self.group_indices[g] for g in chain.groups(side)])

    def q_from_dict(self, values: Mapping[str, float], base: np.ndarray | None = None) -> np.ndarray:
        """A configuration from ``{joint name: radians or metres}``; unnamed joints keep ``base`` (default 0)."""
        q = np.zeros(self.nq) if base is None else np.array(base, dtype=float)
        for name, value in values.items():
            if name not in self._joint_index:
                raise InputError(f"q: unknown joint {name!r} (joints: {list(self.joint_names)})")
            q[self._joint_index[name]] = number(value, f"q[{name!r}]", error=InputError)
        return q

    def check_q(self, q: np.ndarray, name: str = "q") -> np.ndarray:
        """``q`` as a float array of shape (nq,), or an ``InputError`` naming the bad entry."""
        q = np.asarray(q, dtype=float)
        if q.shape != (self.nq,):
            raise InputError(f"{name}: shape {q.shape}, expected ({self.nq},)")
        # A finite sum proves every entry finite; an overflowing sum falls through to the exact scan. Summed as
        # Python floats: half the cost of a numpy reduction on a vector this short.
        if math.isfinite(sum(q.tolist())):
            return q
        bad = np.flatnonzero(~np.isfinite(q))
        if bad.size:
            i = int(bad[0])
            raise InputError(f"{name}[{self.joint_names[i]!r}] = {q[i]}: not finite")
        return q

    # -- kinematics ----------------------------------------------------------------------------------

    def update(self, q: np.ndarray) -> None:
        """One kinematics pass at ``q`` (nq,): joint placements, frame placements and joint Jacobians."""
        self.update_checked(self.check_q(q))

    def update_checked(self, q: np.ndarray) -> None:
        """``update`` for a ``q`` that ``check_q`` already returned (the controller validates once per tick)."""
        key = q.tobytes()  # byte equality: cheaper than array_equal, and a -0.0 only costs a recompute
        if key == self._q_key:
            return
        self._q_key = key
        self.q = q.copy()
        pin.computeJointJacobians(self.model, self.data, self.q)  # also runs forward kinematics
        pin.updateFramePlacements(self.model, self.data)
        self._jacobians.clear()

    def frame_id(self, frame: str) -> int:
        """Pinocchio frame index of a frame name (an MJCF body, site or joint name)."""
        frame_id = self._frame_ids.get(frame)
        if frame_id is None:
            if not self.model.existFrame(frame):
                raise InputError(f"frame {frame!r}: not a frame of {self.description.name}")
            frame_id = self._frame_ids[frame] = self.model.getFrameId(frame)
        return frame_id

    def hand_frame(self, side: str) -> str:
        """Name of the hand-tip frame of ``side`` ('left' or 'right'), from robot.toml [frames]."""
        if side not in ("left", "right"):
            raise InputError(f"side = {side!r}: expected 'left' or 'right'")
        return self.description.frames[f"{side}_hand"]

    def placement(self, frame: str) -> pin.SE3:
        """World placement T_world_frame of a frame at the last ``update``.

        It is the element of ``data.oMf`` itself, not a copy (as Pinocchio hands it out), so it and its
        ``rotation`` and ``translation`` follow every later ``update``: ``copy()`` it to keep a pose.
        """
        return self.data.oMf[self.frame_id(frame)]

    def position(self, frame: str) -> np.ndarray:
        """World position p_world_frame, shape (3,), metres."""
        return self.placement(frame).translation.copy()

    def jacobian(self, frame: str, reference: str = "local_world_aligned") -> np.ndarray:
        """Frame Jacobian over all joints, shape (6, nv), rows [v; ω].

        ``reference``: 'local_world_aligned' (the working Jacobian: velocity of the frame origin in world
        axes, method.md 0), 'world' (the paper's space Jacobian, velocity of the point at the world origin)
        or 'local' (body Jacobian). The returned array is cached: copy it before writing into it.
        """
        key = (frame, reference)  # by name: a hit costs no frame_id lookup and no validation
        J = self._jacobians.get(key)
        if J is None:
            if reference not in _REFERENCES:
                raise InputError(f"reference = {reference!r}: expected one of {list(_REFERENCES)}")
            J = pin.getFrameJacobian(self.model, self.data, self.frame_id(frame), _REFERENCES[reference])
            J.setflags(write=False)
            self._jacobians[key] = J
        return J

    def hand_jacobian(
        self, side: str, chain: Chain | str = Chain.HIP_ARM, reference: str = "local_world_aligned"
    ) -> np.ndarray:
        """Hand-tip Jacobian over ``chain`` columns, shape (6, k) with k = 5, 8 or 11 for humanoid15."""
        return self.jacobian(self.hand_frame(side), reference)[:, self.chain_indices(side, chain)]

    # -- construction helpers ------------------------------------------------------------------------

    def _load_limits(self) -> KinematicLimits:
        raw = self.description.raw_limits
        where = f"{self.description.directory / 'robot.toml'}: limits"
        arrays = {key: np.full(self.nv, np.nan) for key in LIMIT_FIELDS}
        for group, spec in raw["group"].items():
            for key, values in spec.items():
                arrays[key][self.group_indices[group]] = values
        for joint, spec in raw["joint"].items():
            i = self.indices([joint], field=f"{where}.joint")[0]
            for key, value in spec.items():
                arrays[key][i] = value
        for key, arr in arrays.items():
            bad = np.flatnonzero(np.isnan(arr))
            if bad.size:
                raise ConfigError(f"{where}: no {key} for joint {self.joint_names[bad[0]]!r} (every joint needs "
                                  f"one, from [limits.group] or [limits.joint])")
        q_min = self.model.lowerPositionLimit.copy()
        q_max = self.model.upperPositionLimit.copy()
        bad = np.flatnonzero(q_min >= q_max)
        if bad.size:
            raise ConfigError(f"{self.description.mjcf_path}: joint {self.joint_names[bad[0]]!r} has range "
                              f"[{q_min[bad[0]]}, {q_max[bad[0]]}]")
        return KinematicLimits(q_min, q_max, arrays["velocity"], arrays["acceleration"], arrays["jerk"])

    def _home(self) -> np.ndarray:
        key = self.description.home_keyframe
        refs = self.model.referenceConfigurations
        if key not in refs:
            raise ConfigError(f"{self.description.directory / 'robot.toml'}: home_keyframe = {key!r}: no such "
                              f"keyframe in {self.description.mjcf_path.name} (keyframes: {[e.key() for e in refs]})")
        return np.array(refs[key], dtype=float)
