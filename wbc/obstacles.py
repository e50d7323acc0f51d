"""Obstacle files: the static obstacles of a scene as validated data (P eqs 17, 21; method.md 5, 10).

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

The collision scene built from them, and its distance query, are ``wbc.scene``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from wbc.errors import ConfigError
from wbc.fields import Fields, parse_json, parse_toml, read_text

# Shape name -> (MuJoCo geom type, number of size values).
SHAPES: dict[str, tuple[int, int]] = {
    "box": (mujoco.mjtGeom.mjGEOM_BOX, 3),
    "sphere": (mujoco.mjtGeom.mjGEOM_SPHERE, 1),
    "capsule": (mujoco.mjtGeom.mjGEOM_CAPSULE, 2),
    "cylinder": (mujoco.mjtGeom.mjGEOM_CYLINDER, 2),
}
# Contact bits of the MJCF: obstacles collide with robot geoms (contype 2, conaffinity 1) in simulation.
OBSTACLE_CONTYPE, OBSTACLE_CONAFFINITY = 1, 2
_FIELDS = ("name", "shape", "pos", "size", "quat")


@dataclass(frozen=True)
class Obstacle:
    """A static obstacle: ``shape`` in SHAPES, ``pos`` (3,) m, ``size`` per MuJoCo convention (m),
    ``quat`` (4,) unit quaternion (w, x, y, z), world from obstacle axes."""

    name: str
    shape: str
    pos: np.ndarray
    size: np.ndarray
    quat: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))


def parse_obstacles(data: Any, source: str = "obstacles", key: str = "obstacles") -> list[Obstacle]:
    """Obstacles from parsed JSON/TOML data ``{"obstacles": [...]}`` (the list at ``key``); ``source`` names the
    file in errors."""
    top = Fields(data, source)
    top.keys((key,), required=(key,))
    entries = top.get(key)
    if not isinstance(entries, list):
        raise top.error(key, f"a list of tables (TOML: [[{key}]] tables)")
    out: list[Obstacle] = []
    for i, raw in enumerate(entries):
        entry = Fields(raw, source, f"{key}[{i}]")
        obstacle = parse_obstacle(entry)
        if any(o.name == obstacle.name for o in out):
            raise entry.error("name", "a unique name (duplicate obstacle name)")
        out.append(obstacle)
    return out


def parse_obstacle(entry: Fields, extra: tuple[str, ...] = ()) -> Obstacle:
    """One obstacle from its table (fields ``_FIELDS``, and ``extra`` ones the caller reads)."""
    entry.keys(_FIELDS + extra, required=("name", "shape", "pos", "size"))
    shape = entry.string("shape")
    if shape not in SHAPES:
        raise entry.error("shape", f"one of {sorted(SHAPES)}")
    size = entry.numbers("size", SHAPES[shape][1])
    if np.any(size <= 0):
        raise entry.error("size", "sizes > 0 (metres)")
    quat = entry.numbers("quat", 4) if "quat" in entry.data else np.array([1.0, 0.0, 0.0, 0.0])
    norm = float(np.linalg.norm(quat))
    if abs(norm - 1.0) > 1e-6:
        raise entry.error("quat", f"a unit quaternion (w, x, y, z), norm is {norm:.6g}")
    return Obstacle(entry.string("name"), shape, entry.numbers("pos", 3), size, quat / norm)


def load_obstacles(path: str | Path) -> list[Obstacle]:
    """Read an obstacle file (format in the module docstring); errors name the entry and the field."""
    path = Path(path)
    if path.suffix not in (".json", ".toml"):
        raise ConfigError(f"{path}: unknown obstacle file type {path.suffix!r} (expected .json or .toml)")
    parse = parse_json if path.suffix == ".json" else parse_toml
    return parse_obstacles(parse(read_text(path), str(path)), str(path))
