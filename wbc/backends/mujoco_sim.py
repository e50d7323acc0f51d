"""MuJoCo simulation backend for a robot folder's MJCF (default ``robots/humanoid15``).

Joints: position actuators (``<actuator>`` of the MJCF, one per revolute joint) track ``Command.q``;
``Command.dq`` is not used, as on a position-mode servo.

Base (a documented kinematic model, no wheel contact): before every physics step the two wheel speeds are
turned into the twist of a rolling differential drive, ``v = r (ω_l + ω_r) / 2``, ``ω = r (ω_r - ω_l) / b``,
and into the world velocity ``(v cos ψ, v sin ψ, ω)`` of the planar joints base_x, base_y, base_yaw, which
stiff velocity actuators track. So the base obeys the non-holonomic constraint up to the actuators' lag
(a few ms) and the casters are passive by construction (visual geoms only).

Obstacles are added to the world as static geoms (contype 1, conaffinity 2: they collide with the robot).
The simulation runs headless; ``viewer=True`` opens ``mujoco.viewer`` in passive mode and draws each hand's
translational velocity-manipulability ellipsoid.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import mujoco
import numpy as np

from wbc.backends.base import Backend
from wbc.base_kinematics import base_twist_from_world, twist_from_wheel_speeds
from wbc.errors import ConfigError, InputError
from wbc.robot import RobotModel
from wbc.state import Command, Health, RobotState

_SHAPES = {
    "box": mujoco.mjtGeom.mjGEOM_BOX,
    "sphere": mujoco.mjtGeom.mjGEOM_SPHERE,
    "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE,
    "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER,
}
_SIZE_LEN = {"box": 3, "sphere": 1, "capsule": 2, "cylinder": 2}
_VIEWER_PERIOD = 1.0 / 60.0  # s between viewer refreshes
ELLIPSOID_SCALE = 0.15  # m of drawn radius per (m/s) of hand speed at unit joint speed


def _field(obstacle: Any, key: str, default: Any = None) -> Any:
    if isinstance(obstacle, Mapping):
        return obstacle.get(key, default)
    return getattr(obstacle, key, default)


def add_obstacles(spec: mujoco.MjSpec, obstacles: Iterable[Any]) -> None:
    """Add static obstacle geoms to ``spec``'s world body.

    Each obstacle is a mapping or an object with ``shape`` (or ``type``): 'box' | 'sphere' | 'capsule' |
    'cylinder', ``size`` (MuJoCo half-sizes in m: 3, 1, 2, 2 numbers), ``pos`` (3,) in m, optional ``quat``
    (4,) [w, x, y, z] and ``name``.
    """
    for i, obstacle in enumerate(obstacles):
        name = str(_field(obstacle, "name", f"obstacle_{i}"))
        shape = _field(obstacle, "shape", _field(obstacle, "type"))
        if shape not in _SHAPES:
            raise InputError(f"obstacle {name!r}: shape = {shape!r}, expected one of {sorted(_SHAPES)}")
        size = np.asarray(_field(obstacle, "size", ()), dtype=float).ravel()
        if size.size != _SIZE_LEN[shape] or not np.all(np.isfinite(size) & (size > 0)):
            raise InputError(f"obstacle {name!r}: size = {size.tolist()}, expected {_SIZE_LEN[shape]} "
                             f"positive numbers for a {shape}")
        pos = np.asarray(_field(obstacle, "pos", ()), dtype=float).ravel()
        if pos.shape != (3,) or not np.all(np.isfinite(pos)):
            raise InputError(f"obstacle {name!r}: pos = {pos.tolist()}, expected 3 finite numbers")
        geom = spec.worldbody.add_geom()
        geom.name = name
        geom.type = _SHAPES[shape]
        geom.size = np.resize(size, 3)
        geom.pos = pos
        quat = _field(obstacle, "quat")
        if quat is not None:
            geom.quat = np.asarray(quat, dtype=float)
        geom.contype, geom.conaffinity = 1, 2
        geom.rgba = [0.85, 0.35, 0.3, 0.6]


def hand_ellipsoids(
    model: mujoco.MjModel, data: mujoco.MjData, sites: Sequence[str], dofs: np.ndarray
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Translational velocity-manipulability ellipsoid of each site over the columns ``dofs``.

    Returns ``(centre (3,) m, radii (3,) m/s per rad/s, axes (3, 3) columns)`` per site, from the eigen
    decomposition of ``J_p J_pᵀ`` (J_p: the site's 3 x len(dofs) world-frame position Jacobian).
    Needs ``mj_forward`` (or a step) to have run at the current state.
    """
    out = []
    jacp = np.zeros((3, model.nv))
    for site in sites:
        sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, site)
        if sid < 0:
            raise InputError(f"site {site!r}: not in the model")
        mujoco.mj_jacSite(model, data, jacp, None, sid)
        J = jacp[:, dofs]
        eigval, eigvec = np.linalg.eigh(J @ J.T)
        out.append((data.site_xpos[sid].copy(), np.sqrt(np.clip(eigval, 0.0, None)), eigvec))
    return out


class MujocoBackend(Backend):
    """The robot simulated by MuJoCo, stepped at the model's own timestep (2 ms for humanoid15).

    Args:
        robot: a ``RobotModel`` or a robot name / folder (its ``mjcf`` is simulated).
        obstacles: static obstacles to add to the scene (see ``add_obstacles``).
        viewer: open an interactive passive viewer (needs a display).
        velocity_feedforward: the servos also take the command's velocity (``send``): kp(q* − q) + kv(q̇* − q̇)
            instead of kp(q* − q) − kv·q̇, which lags a moving target by kv/kp seconds of its motion (20 ms on
            the arms, 38 ms on the hip of humanoid15). Off by default: a position-mode servo bus takes positions
            only, and the two backends then behave alike.
    """

    simulated = True

    def __init__(
        self, robot: RobotModel | str = "humanoid15", obstacles: Iterable[Any] = (), viewer: bool = False,
        velocity_feedforward: bool = False,
    ) -> None:
        robot = robot if isinstance(robot, RobotModel) else RobotModel(robot)
        super().__init__(robot, robot.limits.q_min, robot.limits.q_max)
        self.obstacles = list(obstacles)
        self.use_viewer = viewer
        self.velocity_feedforward = velocity_feedforward
        self.model: mujoco.MjModel | None = None
        self.data: mujoco.MjData | None = None
        self._viewer = None

    # -- lifecycle -----------------------------------------------------------------------------------

    def connect(self) -> None:
        """Compile the scene, put the robot at its home keyframe, torque off."""
        spec = mujoco.MjSpec.from_file(str(self.robot.description.mjcf_path))
        add_obstacles(spec, self.obstacles)
        self.model = model = spec.compile()
        self.data = data = mujoco.MjData(model)
        names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(model.njnt)]
        if tuple(names) != self.joint_names:
            raise ConfigError(f"{self.robot.description.mjcf_path}: MuJoCo joints {names} differ from the "
                              f"robot's q order {list(self.joint_names)}")
        actuated = {int(model.actuator_trnid[a, 0]): a for a in range(model.nu)}
        missing = [self.joint_names[j] for j in range(self.nq) if j not in actuated]
        if missing:
            raise ConfigError(f"{self.robot.description.mjcf_path}: joints {missing} have no actuator")
        self._actuator = np.array([actuated[j] for j in range(self.nq)])  # q index -> actuator index
        self._gain0 = model.actuator_gainprm.copy()
        self._bias0 = model.actuator_biasprm.copy()
        # With velocity_feedforward the position servo's kp(ctrl − q) − kv·q̇ gets ctrl = q* + (kv/kp)·q̇*.
        acts = self._actuator[self.joint_index]
        self._lead = -self._bias0[acts, 2] / self._gain0[acts, 0]
        key = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_KEY, self.robot.description.home_keyframe)
        if key < 0:
            raise ConfigError(f"{self.robot.description.mjcf_path}: no keyframe "
                              f"{self.robot.description.home_keyframe!r} (home_keyframe)")
        mujoco.mj_resetDataKeyframe(model, data, key)
        self._steps = 0
        self._wheels = np.zeros(2)
        self._hold()
        self.set_torque(False)
        mujoco.mj_forward(model, data)
        if self.use_viewer:
            from mujoco import viewer as mujoco_viewer  # imported late: it needs a display

            self._viewer = mujoco_viewer.launch_passive(model, data)
            self._last_sync = 0.0
            self._ellipsoid_dofs = np.concatenate([self.robot.chain_indices(s) for s in ("left", "right")])

    def place(self, q: np.ndarray) -> None:
        """Put the simulated robot at rest at ``q`` (nq,) and hold it there (a run that starts elsewhere than
        the home keyframe, e.g. at a plan's first configuration)."""
        model, data = self._require()
        data.qpos[: self.nq] = self.robot.check_q(q, "q")
        data.qvel[:] = 0.0
        mujoco.mj_forward(model, data)
        self._hold()

    def close(self) -> None:
        if self._viewer is not None:
            self._viewer.close()
            self._viewer = None

    # -- one tick ------------------------------------------------------------------------------------

    def advance(self, t: float) -> None:
        """Step the physics until simulated time reaches ``t`` (s), a whole number of timesteps."""
        super().advance(t)
        model, data = self._require()
        target = round(t / model.opt.timestep)
        forward, yaw_rate = twist_from_wheel_speeds(self._wheels, self.robot.description.base)
        yaw_q = self.base_index[2]
        base_act = self._actuator[self.base_index]
        while self._steps < target:
            yaw = data.qpos[yaw_q]  # re-read each step: the world velocity turns with the base
            data.ctrl[base_act] = (forward * np.cos(yaw), forward * np.sin(yaw), yaw_rate)
            mujoco.mj_step(model, data)
            self._steps += 1
        if self._viewer is not None:
            self._sync_viewer()

    def read_state(self) -> RobotState:
        model, data = self._require()
        q = data.qpos[: self.nq].copy()
        dq = data.qvel[: self.nq].copy()
        forward, _, yaw_rate = base_twist_from_world(q[self.base_index[2]], dq[self.base_index])
        ok = bool(np.all(np.isfinite(q)) and np.all(np.isfinite(dq)))
        return RobotState(t=self._steps * model.opt.timestep, q=q, dq=dq, base_twist=np.array([forward, yaw_rate]),
                          health=Health(ok=ok, message="" if ok else "simulation diverged (non-finite state)"))

    def send(self, command: Command) -> None:
        _, data = self._require()
        q, self._wheels = self.clamp(command)
        dq = np.asarray(command.dq, dtype=float)
        lead = 0.0
        if self.velocity_feedforward and dq.shape == q.shape and np.all(np.isfinite(dq)):
            lead = self._lead * dq[self.joint_index]
        data.ctrl[self._actuator[self.joint_index]] = q[self.joint_index] + lead

    # -- torque --------------------------------------------------------------------------------------

    def enable(self) -> None:
        self._hold()
        self.set_torque(True)

    def disable(self) -> None:
        self.set_torque(False)

    def emergency_stop(self) -> None:
        if self.model is not None:
            self.set_torque(False)

    def set_torque(self, on: bool, joints: Sequence[str] | None = None) -> None:
        """Switch the actuators of ``joints`` (default all; base joints stand for the wheels) on or off.

        Off zeroes the actuator's gain and bias, so it applies no force at all, like a servo with torque off.
        """
        model, _ = self._require()
        acts = self._actuator if joints is None else self._actuator[self.robot.indices(joints)]
        if on:
            model.actuator_gainprm[acts] = self._gain0[acts]
            model.actuator_biasprm[acts] = self._bias0[acts]
        else:
            model.actuator_gainprm[acts] = 0.0
            model.actuator_biasprm[acts] = 0.0

    # -- internals -----------------------------------------------------------------------------------

    def _hold(self) -> None:
        """Targets at the present joint positions, wheels stopped."""
        _, data = self._require()
        data.ctrl[self._actuator[self.joint_index]] = data.qpos[self.joint_index]
        self._wheels = np.zeros(2)

    def _require(self) -> tuple[mujoco.MjModel, mujoco.MjData]:
        if self.model is None or self.data is None:
            raise InputError("MujocoBackend: call connect() first")
        return self.model, self.data

    def _sync_viewer(self) -> None:
        now = time.monotonic()
        if now - self._last_sync < _VIEWER_PERIOD or not self._viewer.is_running():
            return
        self._last_sync = now
        model, data = self._require()
        sites = [self.robot.hand_frame(side) for side in ("left", "right")]
        scene = self._viewer.user_scn
        scene.ngeom = 0
        for centre, radii, axes in hand_ellipsoids(model, data, sites, self._ellipsoid_dofs):
            mujoco.mjv_initGeom(scene.geoms[scene.ngeom], mujoco.mjtGeom.mjGEOM_ELLIPSOID,
                                np.maximum(ELLIPSOID_SCALE * radii, 1e-3), centre, axes.ravel(),
                                np.array([0.2, 0.6, 1.0, 0.35], dtype=np.float32))
            scene.ngeom += 1
        self._viewer.sync()

