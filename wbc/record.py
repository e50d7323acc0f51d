"""What a scenario run records per tick, for its metrics and plots (``wbc.run``, ``wbc.plots``).

Arrays are over the run's T ticks; a hand without a target in a phase has NaN rows there (its target, desired
axis and S), so every array keeps the run's time axis. Positions in the world frame, m; angles rad.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

SIDES = ("left", "right")


@dataclass
class HandRecord:
    """One hand over the run (T ticks).

    position, target (T, 3): the measured hand and its target (NaN without one), m. axis (T, 3): the desired
    major axis (unit, NaN without one). s_index, anisotropy (T,): S against the axis (method.md 7; NaN without
    an axis) and λ₂/λ₁ of the hip + arm translational ellipsoid. manipulability_conventional,
    manipulability_proposed (T,): translational, without and with the joint-limit and obstacle penalties
    (method.md 2, 6). t_ceiling, s_ceiling (K,): the static ceiling S* of the hand's path (empty without one).
    """

    position: np.ndarray
    target: np.ndarray
    axis: np.ndarray
    s_index: np.ndarray
    anisotropy: np.ndarray
    manipulability_conventional: np.ndarray
    manipulability_proposed: np.ndarray
    t_ceiling: np.ndarray = field(default_factory=lambda: np.zeros(0))
    s_ceiling: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def error(self) -> np.ndarray:
        """The distance of the hand to its target (T,), m (NaN without a target)."""
        return np.linalg.norm(self.position - self.target, axis=1)


@dataclass
class RunRecord:
    """A scenario run, tick by tick (T ticks).

    t (T,): s since the start. joint_names (nq,). q, q_command (T, nq): measured and commanded joints (the
    base's x, y, yaw first when the robot has a base). phase (T,): index into ``phases`` (names). hands:
    'left' / 'right' -> ``HandRecord``. obstacle_distance, self_distance (T,): the smallest robot-obstacle and
    robot-robot pair distance, m (NaN without such pairs). base_velocity (T, 2): the base's forward and
    lateral velocity in its own frame, m/s (zeros without a base). tick_time_us (T,): the controller's
    compute time per tick. braking (T,): the tick's command was a brake. objects: name -> (T, 3) position of
    each free object in the scene (NaN where the backend cannot say); object_orientation: name -> (T, 4) its
    orientation quaternion [w, x, y, z] (for rendering; empty in records written before it was kept).
    """

    t: np.ndarray
    joint_names: list[str]
    q: np.ndarray
    q_command: np.ndarray
    phase: np.ndarray
    phases: list[str]
    hands: dict[str, HandRecord]
    obstacle_distance: np.ndarray
    self_distance: np.ndarray
    base_velocity: np.ndarray
    tick_time_us: np.ndarray
    braking: np.ndarray
    objects: dict[str, np.ndarray] = field(default_factory=dict)
    object_orientation: dict[str, np.ndarray] = field(default_factory=dict)

    def save(self, path: str | Path) -> None:
        """Write the record as compressed NumPy arrays (``load_record`` reads it back)."""
        arrays: dict[str, Any] = {"t": self.t, "q": self.q, "q_command": self.q_command, "phase": self.phase,
                                  "obstacle_distance": self.obstacle_distance, "self_distance": self.self_distance,
                                  "base_velocity": self.base_velocity, "tick_time_us": self.tick_time_us,
                                  "braking": self.braking}
        for side, hand in self.hands.items():
            for name, value in vars(hand).items():
                arrays[f"hand.{side}.{name}"] = value
        for name, value in self.objects.items():
            arrays[f"object.{name}"] = value
        for name, value in self.object_orientation.items():
            arrays[f"object_quat.{name}"] = value
        meta = {"joint_names": self.joint_names, "phases": self.phases}
        np.savez_compressed(path, meta=np.array(json.dumps(meta)), **arrays)


def load_record(path: str | Path) -> RunRecord:
    """A ``RunRecord`` written by ``RunRecord.save``."""
    with np.load(path) as data:
        meta = json.loads(str(data["meta"]))
        hands: dict[str, dict[str, np.ndarray]] = {}
        objects: dict[str, np.ndarray] = {}
        orientation: dict[str, np.ndarray] = {}
        for key in data.files:
            if key.startswith("hand."):
                _, side, name = key.split(".", 2)
                hands.setdefault(side, {})[name] = data[key]
            elif key.startswith("object."):
                objects[key.removeprefix("object.")] = data[key]
            elif key.startswith("object_quat."):
                orientation[key.removeprefix("object_quat.")] = data[key]
        plain = {k: data[k] for k in ("t", "q", "q_command", "phase", "obstacle_distance", "self_distance",
                                      "base_velocity", "tick_time_us", "braking")}
    return RunRecord(joint_names=list(meta["joint_names"]), phases=list(meta["phases"]),
                     hands={side: HandRecord(**values) for side, values in hands.items()}, objects=objects,
                     object_orientation=orientation, **plain)
