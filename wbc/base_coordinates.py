"""The smoother's coordinates of a robot and their map to and from q-space (architecture.md: one tick, as data).

The QP works in q-space (nv,), where a wheeled base is three DoFs [x, y, ψ]. The smoother (Ruckig) works in
n = nv − 1 coordinates z = [s, ψ, joints]: the base's forward path length s (m, integrated along the
heading), its yaw ψ (rad) and the other joints as they are. A differential-drive base moves only along its
heading, so a command built from z is non-holonomic by construction: (ẋ, ẏ) = ṡ·(cos ψ, sin ψ)
(``wbc.differential_drive.to_world``). A robot without a three-DoF base has z = q.

Maps (``BaseCoordinates``): a state (q, q̇) to z, ż (``to_smoother``); the QP's step Δq to the smoother's
target velocity (``target_velocity``: its forward component along the current heading, the sideways part
being zero under the ``NonHolonomicBase`` row); a smoother state back to the command (q, q̇) (``to_q``: the
path step Δs integrated over the heading at the midpoint of the tick's yaws); paths and ranges of smoother
displacements to q-space (``joint_path``, ``joint_ranges``, ``stop_box``), and the smoother DoF that each
joint moves with (``dof_of_joint``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from wbc.differential_drive import base_speed_limits, to_forward, to_world
from wbc.robot import RobotModel


class BaseCoordinates:
    """The coordinates [s, ψ, joints] (n,) of ``robot``'s smoother and their map to q (nv,) (module docstring).

    Attributes: ``base`` the (x, y, ψ) joint indices as Python ints, or None without a three-DoF base;
    ``joints`` the other joints (a slice when contiguous, else an index array); ``offset`` the first joint's
    smoother coordinate (2 with a base, else 0); ``n`` the number of smoother coordinates; ``dof_of_joint``
    (nv,) the smoother coordinate each joint moves with (x and y: the path s, ψ: the yaw).
    """

    def __init__(self, robot: RobotModel) -> None:
        nv = robot.nv
        base = robot.group_indices.get("base")
        # Python ints: unpacking an index array and indexing with its numpy ints is slower every tick.
        self.base = tuple(int(i) for i in base) if base is not None and base.size == 3 else None
        joints = np.setdiff1d(np.arange(nv), base) if self.base is not None else np.arange(nv)
        # The arm, hip and neck joints: a slice when contiguous (views instead of fancy-index copies).
        contiguous = joints.size > 0 and joints[-1] - joints[0] == joints.size - 1
        self.joints = slice(int(joints[0]), int(joints[-1]) + 1) if contiguous else joints
        self.offset = 2 if self.base is not None else 0
        self.n = self.offset + joints.size
        self.nv = nv
        self.dof_of_joint = np.empty(nv, dtype=int)
        self.dof_of_joint[joints] = np.arange(self.offset, self.n)
        if self.base is not None:
            self.dof_of_joint[list(self.base)] = (0, 0, 1)
        # ``joint_ranges_of``'s index arrays
        self._base_index = np.array(self.base if self.base is not None else (), dtype=np.int64)
        self._joint_index = joints.astype(np.int64)

    def limits(self, robot: RobotModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The smoother's velocity, acceleration and jerk limits (n,) each from robot.toml's: with a base, the
        forward and yaw limits scaled so that the wheels stay within theirs (``base_speed_limits``)."""
        lim = robot.limits
        if self.base is None:
            return lim.velocity, lim.acceleration, lim.jerk
        bx, _, byaw = self.base
        v_fwd, v_yaw = base_speed_limits(lim.velocity[bx], lim.velocity[byaw], robot.description.base)
        v = np.r_[v_fwd, v_yaw, lim.velocity[self.joints]]
        a = np.r_[lim.acceleration[bx], lim.acceleration[byaw], lim.acceleration[self.joints]]
        j = np.r_[lim.jerk[bx], lim.jerk[byaw], lim.jerk[self.joints]]
        return v, a, j

    def to_smoother(self, q: np.ndarray, dq: np.ndarray, path: float) -> tuple[np.ndarray, np.ndarray]:
        """(position, velocity) (n,) of q, dq (nv,) with the base at forward path ``path`` (m); fresh arrays."""
        if self.base is None:
            return q.copy(), dq.copy()
        bx, by, byaw = self.base
        yaw = float(q[byaw])
        z, v = np.empty(self.n), np.empty(self.n)
        z[0], z[1] = path, yaw
        v[0], v[1] = to_forward(yaw, dq[bx], dq[by]), dq[byaw]
        z[2:], v[2:] = q[self.joints], dq[self.joints]
        return z, v

    def target_velocity(self, q: np.ndarray, step: np.ndarray, dt: float, out: np.ndarray) -> np.ndarray:
        """The smoother's target velocity (n,) of the QP step (nv,) over dt (s) at q (nv,): ``to_smoother(q,
        step / dt)[1]``, written to ``out`` (n,) and returned."""
        if self.base is None:
            np.divide(step, dt, out=out)
            return out
        bx, by, byaw = self.base
        out[0] = to_forward(float(q[byaw]), float(step[bx]) / dt, float(step[by]) / dt)
        out[1] = float(step[byaw]) / dt
        np.divide(step[self.joints], dt, out=out[2:])
        return out

    def to_q(self, q: np.ndarray, position: np.ndarray, velocity: np.ndarray, yaw_before: float,
             path_before: float) -> tuple[np.ndarray, np.ndarray]:
        """The command (q, q̇) (nv,) each, fresh, of the smoother state (``position``, ``velocity``) (n,) reached
        from yaw ``yaw_before`` (rad) and path ``path_before`` (m) with the measured q (nv,): the base steps by
        Δs along the heading at the midpoint of the two yaws, from q's (x, y)."""
        q_cmd, dq_cmd = np.empty(self.nv), np.empty(self.nv)
        q_cmd[self.joints] = position[self.offset:]
        dq_cmd[self.joints] = velocity[self.offset:]
        if self.base is not None:  # Python floats: numpy scalar arithmetic costs several times more
            bx, by, byaw = self.base
            yaw = float(position[1])
            dx, dy = to_world(0.5 * (yaw_before + yaw), float(position[0]) - path_before)
            q_cmd[bx], q_cmd[by], q_cmd[byaw] = float(q[bx]) + dx, float(q[by]) + dy, yaw
            fx, fy = to_world(yaw, float(velocity[0]))
            dq_cmd[bx], dq_cmd[by], dq_cmd[byaw] = fx, fy, float(velocity[1])
        return q_cmd, dq_cmd

    def joint_path(self, q: np.ndarray, path: np.ndarray) -> np.ndarray:
        """Joint displacements (k, nv) from q (nv,) of smoother displacements (k, n) along a path from the
        current position (first row: the step to it): the base moves along its path s, integrated over the
        heading at the midpoints as ``to_q`` does per tick, with the yaw of q plus the path's."""
        out = np.empty((path.shape[0], self.nv))
        out[:, self.joints] = path[:, self.offset:]
        if self.base is not None:
            bx, by, byaw = self.base
            yaw = float(q[byaw]) + path[:, 1]
            ds, mid = np.diff(path[:, 0], prepend=0.0), 0.5 * (yaw + np.r_[yaw[0], yaw[:-1]])
            out[:, bx], out[:, by] = np.cumsum(ds * np.cos(mid)), np.cumsum(ds * np.sin(mid))
            out[:, byaw] = path[:, 1]
        return out

    def stop_box(self, q: np.ndarray, start: np.ndarray, position: np.ndarray, lowest: np.ndarray,
                 highest: np.ndarray, travel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Joint displacement ranges (nv,) each from q (nv,) that hold a stop starting at ``position`` (n,), whose
        lowest and highest positions are ``lowest``, ``highest`` (n,) and whose travel is at most ``travel`` (n,),
        the displacements counted from ``start`` (n,), q's coordinates: the yaw and the joints by the extrema
        (their configuration is their position); the base's path by ``position`` ± its travel, since x and y
        integrate the path along a turning heading, so that only the distance travelled bounds their motion
        (``joint_ranges`` then spreads it on x and y)."""
        low, high = lowest - start, highest - start
        if self.base is not None:
            step = position[0] - start[0]
            low[0], high[0] = step - travel[0], step + travel[0]
        return self.joint_ranges(q, low, high)

    def joint_ranges(self, q: np.ndarray, low: np.ndarray, high: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Joint displacement ranges (nv,) each of smoother displacement ranges [low, high] (n,) at q (nv,): the
        base's path range along the heading of q (x and y bounded apart), yaw and joints as they are
        (``joint_ranges_of``)."""
        yaw = float(q[self.base[2]]) if self.base is not None else 0.0
        return joint_ranges_of(yaw, low, high, self._base_index, self._joint_index, self.offset,
                               np.empty(self.nv), np.empty(self.nv))


@njit(cache=True)
def joint_ranges_of(yaw: float, low: np.ndarray, high: np.ndarray, base: np.ndarray, joints: np.ndarray,
                    offset: int, low_q: np.ndarray, high_q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``BaseCoordinates.joint_ranges``: the ranges [low, high] (n,) of smoother displacements as joint ranges
    ``low_q``, ``high_q`` (nv,) (written and returned) at base yaw ``yaw`` (rad), with ``base`` the (x, y, ψ)
    joint indices (3,) (or (0,) without a base), ``joints`` (n − offset,) the other joints' indices. The path
    range [low_0, high_0] goes along the heading, x and y bounded apart."""
    for k in range(joints.size):
        low_q[joints[k]], high_q[joints[k]] = low[offset + k], high[offset + k]
    if base.size == 3:
        for i, axis in ((base[0], math.cos(yaw)), (base[1], math.sin(yaw))):
            a, b = axis * low[0], axis * high[0]
            low_q[i], high_q[i] = (b if b < a else a), (b if b > a else a)  # min(a, b), max(a, b)
        low_q[base[2]], high_q[base[2]] = low[1], high[1]
    return low_q, high_q
