"""MuJoCo simulation backend for a robot folder's MJCF (default ``robots/humanoid15``).

Joints: position actuators (``<actuator>`` of the MJCF, one per revolute joint) track ``Command.q``;
``Command.dq`` is not used, as on a position-mode servo.

Base (a documented kinematic model, no wheel contact): before every physics step the two wheel speeds are
turned into the twist of a rolling differential drive, ``v = r (ω_l + ω_r) / 2``, ``ω = r (ω_r - ω_l) / b``,
and into the world velocity ``(v cos ψ, v sin ψ, ω)`` of the planar joints base_x, base_y, base_yaw, which
stiff velocity actuators track. So the base obeys the non-holonomic constraint up to the actuators' lag
(a few ms) and the casters are passive by construction (visual geoms only).

Obstacles are added to the world as static geoms (contype 1, conaffinity 2: they collide with the robot).

Objects are free bodies of one geom each (``add_objects``), put at their ``pos`` at connect; they collide with
the robot, the obstacles (a cup stands on a table), each other and the world's planes (the floor). The hands
are position-controlled and have no fingers, so a grasp cannot come from contact and friction: it is a weld
equality between the hand's body and the object, declared inactive at connect (one per object and hand) and
switched on by ``attach`` with the relative pose of that moment, so nothing jumps; ``detach`` switches it off
and the object falls and settles under gravity and contact. Both hands may hold one object (two welds). While
welded, an object does not collide with the hand that holds it: each hand's geoms carry their own contype
bit (``HAND_CONTYPE``) instead of the robot's 2 and ``attach`` clears that bit from the object's conaffinity,
so the weld never fights a contact of the grasp, while the object still touches the rest of the robot, the
table and the floor. Contact bits (contype / conaffinity): robot 2 / 1, obstacles 1 / 2, hands 8 and 16 / 1,
objects 4 / 31, planes of the world body get conaffinity 4 (they hold objects only).

The simulation runs headless; ``viewer=True`` opens ``mujoco.viewer`` in passive mode and draws each hand's
translational velocity-manipulability ellipsoid, or what ``decorate(user_scn)`` adds at each refresh (``wbc run
--viewer``: ``wbc.run.LiveOverlays``).
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

import mujoco
import numpy as np

from wbc.backends.backend import Backend
from wbc.differential_drive import base_twist_from_world, to_world, twist_from_wheel_speeds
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
SIDES = ("left", "right")
OBJECT_CONTYPE = 4
HAND_CONTYPE = {"left": 8, "right": 16}
OBJECT_CONAFFINITY = 1 | 2 | OBJECT_CONTYPE | HAND_CONTYPE["left"] | HAND_CONTYPE["right"]
DEFAULT_OBJECT_MASS = 0.1  # kg
_VIEWER_PERIOD = 1.0 / 60.0  # s between viewer refreshes
VIEWER_CAMERA = (1.6, 215.0, -25.0)  # the viewer's first camera: distance m, azimuth and elevation degrees
ELLIPSOID_SCALE = 0.15  # m of drawn radius per (m/s) of hand speed at unit joint speed


def _field(obstacle: Any, key: str, default: Any = None) -> Any:
    if isinstance(obstacle, Mapping):
        return obstacle.get(key, default)
    return getattr(obstacle, key, default)


def _geometry(kind: str, item: Any, i: int) -> tuple[str, str, np.ndarray, np.ndarray, np.ndarray | None]:
    """``(name, shape, size (3,) padded, pos (3,), quat (4,) unit or None)`` of an obstacle or object, validated;
    errors name the ``kind``, the item and the field."""
    name = str(_field(item, "name", f"{kind}_{i}"))
    shape = _field(item, "shape", _field(item, "type"))
    if shape not in _SHAPES:
        raise InputError(f"{kind} {name!r}: shape = {shape!r}, expected one of {sorted(_SHAPES)}")
    size = np.asarray(_field(item, "size", ()), dtype=float).ravel()
    if size.size != _SIZE_LEN[shape] or not np.all(np.isfinite(size) & (size > 0)):
        raise InputError(f"{kind} {name!r}: size = {size.tolist()}, expected {_SIZE_LEN[shape]} "
                         f"positive numbers for a {shape}")
    pos = np.asarray(_field(item, "pos", ()), dtype=float).ravel()
    if pos.shape != (3,) or not np.all(np.isfinite(pos)):
        raise InputError(f"{kind} {name!r}: pos = {pos.tolist()}, expected 3 finite numbers")
    quat = _field(item, "quat")
    if quat is not None:
        quat = np.asarray(quat, dtype=float).ravel()
        norm = np.linalg.norm(quat) if quat.shape == (4,) and np.all(np.isfinite(quat)) else 0.0
        if not norm > 1e-9:
            raise InputError(f"{kind} {name!r}: quat = {quat.tolist()}, expected 4 finite numbers [w, x, y, z], "
                             f"not all 0")
        quat = quat / norm
    return name, shape, np.resize(size, 3), pos, quat


def add_obstacles(spec: mujoco.MjSpec, obstacles: Iterable[Any]) -> None:
    """Add static obstacle geoms to ``spec``'s world body.

    Each obstacle is a mapping or an object with ``shape`` (or ``type``): 'box' | 'sphere' | 'capsule' |
    'cylinder', ``size`` (MuJoCo half-sizes in m: 3, 1, 2, 2 numbers), ``pos`` (3,) in m, optional ``quat``
    (4,) [w, x, y, z] and ``name``.
    """
    for i, obstacle in enumerate(obstacles):
        name, shape, size, pos, quat = _geometry("obstacle", obstacle, i)
        geom = spec.worldbody.add_geom()
        geom.name = name
        geom.type = _SHAPES[shape]
        geom.size = size
        geom.pos = pos
        if quat is not None:
            geom.quat = quat
        geom.contype, geom.conaffinity = 1, 2
        geom.rgba = [0.85, 0.35, 0.3, 0.6]


def solid_inertia(shape: str, size: np.ndarray, mass: float) -> np.ndarray:
    """Principal moments of inertia (3,) in kg m² of a uniform solid ``shape`` of MuJoCo half-sizes ``size``
    (m) about its centre, in the geom frame (the axis of a capsule or cylinder is z).

    The MJCF compiles with ``inertiafromgeom="false"``, so a free body's inertia is given explicitly.
    """
    if shape == "sphere":
        return np.full(3, 0.4 * mass * size[0] ** 2)
    if shape == "box":
        a2, b2, c2 = np.square(size[:3])
        return mass / 3.0 * np.array([b2 + c2, a2 + c2, a2 + b2])
    r, h = size[0], size[1]  # radius, half-length of the cylinder part
    if shape == "cylinder":
        side = mass * (3 * r**2 + 4 * h**2) / 12.0
        return np.array([side, side, 0.5 * mass * r**2])
    # capsule: a cylinder and two hemispheres sharing the mass by volume, each hemisphere's centre of mass
    # 3r/8 from its flat face and its own moment 83/320 m r² about a transverse axis there
    cylinder, spheres = 2 * h, 4.0 / 3.0 * r
    m_c, m_s = mass * cylinder / (cylinder + spheres), mass * spheres / (cylinder + spheres)
    side = m_c * (3 * r**2 + 4 * h**2) / 12.0 + m_s * (83.0 / 320.0 * r**2 + (h + 3.0 * r / 8.0) ** 2)
    return np.array([side, side, 0.5 * m_c * r**2 + 0.4 * m_s * r**2])


def add_objects(spec: mujoco.MjSpec, objects: Iterable[Any]) -> list[str]:
    """Add free objects to ``spec``'s world body; returns their names in order.

    Each object is a mapping or an object with ``name``, ``shape`` and ``size`` (as ``add_obstacles``),
    ``pos`` (3,) in m, optional ``quat`` (4,) [w, x, y, z], ``mass`` (kg, default ``DEFAULT_OBJECT_MASS``)
    and ``rgba`` (4,) in [0, 1]. It becomes a body of that name with a free joint and a geom of that name
    (contype ``OBJECT_CONTYPE``, conaffinity ``OBJECT_CONAFFINITY``), placed at ``pos`` in qpos0.
    """
    taken = {b.name for b in spec.bodies} | {g.name for g in spec.geoms} | {j.name for j in spec.joints}
    names = []
    for i, item in enumerate(objects):
        name, shape, size, pos, quat = _geometry("object", item, i)
        if not name or name in taken:
            raise InputError(f"object {name!r}: name = {name!r}, expected a name no body, geom or joint of the "
                             f"scene has")
        raw_mass = _field(item, "mass", DEFAULT_OBJECT_MASS)
        try:
            mass = float(raw_mass)
        except (TypeError, ValueError):
            mass = np.nan
        if not (np.isfinite(mass) and mass > 0):
            raise InputError(f"object {name!r}: mass = {raw_mass!r}, expected a positive number of kg")
        rgba = _field(item, "rgba", (0.25, 0.55, 0.85, 1.0))
        rgba = np.asarray(rgba, dtype=float).ravel()
        if rgba.shape != (4,) or not np.all((rgba >= 0) & (rgba <= 1)):
            raise InputError(f"object {name!r}: rgba = {rgba.tolist()}, expected 4 numbers in [0, 1]")
        body = spec.worldbody.add_body()
        body.name, body.pos = name, pos
        if quat is not None:
            body.quat = quat
        body.explicitinertial = True
        body.ipos, body.iquat = np.zeros(3), [1.0, 0.0, 0.0, 0.0]  # the spec's unset ipos is not the origin
        body.mass, body.inertia = mass, solid_inertia(shape, size, mass)
        body.add_freejoint().name = name
        geom = body.add_geom()
        geom.name, geom.type, geom.size, geom.rgba = name, _SHAPES[shape], size, rgba
        geom.contype, geom.conaffinity = OBJECT_CONTYPE, OBJECT_CONAFFINITY
        taken.add(name)
        names.append(name)
    return names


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


def servo_lead(model: mujoco.MjModel, actuators: np.ndarray) -> np.ndarray:
    """kv/kp (s) of each position actuator (k,): the lag of a servo kp(q* − q) − kv·q̇ behind a moving target,
    and the lead ctrl = q* + (kv/kp)·q̇* that removes it (``velocity_feedforward``; the servo bus's ``lead``)."""
    return -model.actuator_biasprm[actuators, 2] / model.actuator_gainprm[actuators, 0]


def robot_servo_lead(robot: RobotModel) -> np.ndarray:
    """``servo_lead`` (nq,) s of the robot's MJCF actuators in q order (0 on joints without a position servo),
    the servo model a bus backend leads its goals by (``DynamixelBackend(lead=...)``)."""
    model = mujoco.MjSpec.from_file(str(robot.description.mjcf_path)).compile()
    lead = np.zeros(robot.nq)
    for a in range(model.nu):
        j = int(model.actuator_trnid[a, 0])
        if j < robot.nq and model.actuator_gainprm[a, 0] > 0 and model.actuator_biasprm[a, 1] < 0:
            lead[j] = servo_lead(model, np.array([a]))[0]
    return lead


class MujocoBackend(Backend):
    """The robot simulated by MuJoCo, stepped at the model's own timestep (2 ms for humanoid15).

    Args:
        robot: a ``RobotModel`` or a robot name / folder (its ``mjcf`` is simulated).
        obstacles: static obstacles to add to the scene (see ``add_obstacles``).
        objects: free objects the hands can carry (see ``add_objects``, ``attach``).
        viewer: open an interactive passive viewer (needs a display).
        velocity_feedforward: the servos also take the command's velocity (``send``): kp(q* − q) + kv(q̇* − q̇)
            instead of kp(q* − q) − kv·q̇, which lags a moving target by kv/kp seconds of its motion (20 ms on
            the arms, 38 ms on the hip of humanoid15). Off by default: a position-mode servo bus takes positions
            only, and the two backends then behave alike.
    """

    simulated = True

    def __init__(
        self, robot: RobotModel | str = "humanoid15", obstacles: Iterable[Any] = (), viewer: bool = False,
        velocity_feedforward: bool = False, objects: Iterable[Any] = (),
    ) -> None:
        robot = robot if isinstance(robot, RobotModel) else RobotModel(robot)
        super().__init__(robot, robot.limits.q_min, robot.limits.q_max)
        self.obstacles = list(obstacles)
        self.objects = list(objects)
        self.use_viewer = viewer
        self.velocity_feedforward = velocity_feedforward
        self.model: mujoco.MjModel | None = None
        self.data: mujoco.MjData | None = None
        self._viewer = None
        # what the viewer draws over the scene at each refresh: decorate(user_scn), which owns user_scn (wbc.run's
        # live overlays), or by default each hand's velocity ellipsoid
        self.decorate: Callable[[mujoco.MjvScene], None] | None = None

    # -- lifecycle -----------------------------------------------------------------------------------

    def connect(self) -> None:
        """Compile the scene, put the robot at its home keyframe and the objects at their ``pos``, torque off."""
        spec = mujoco.MjSpec.from_file(str(self.robot.description.mjcf_path))
        add_obstacles(spec, self.obstacles)
        object_names = add_objects(spec, self.objects)
        hands = {side: self._hand_body(spec, side) for side in SIDES}
        for side, hand in hands.items():
            for geom in hand.geoms:
                geom.contype = HAND_CONTYPE[side]
        for geom in spec.worldbody.geoms:
            if geom.type == mujoco.mjtGeom.mjGEOM_PLANE:
                geom.conaffinity |= OBJECT_CONTYPE
        for name in object_names:
            for side, hand in hands.items():
                spec.add_equality(name=f"{name}_{side}_grasp", type=mujoco.mjtEq.mjEQ_WELD, active=False,
                                  objtype=mujoco.mjtObj.mjOBJ_BODY, name1=hand.name, name2=name)
        self.model = model = spec.compile()
        self.data = data = mujoco.MjData(model)
        names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(model.njnt)]
        # The robot's joints come first (its body is the first of the world), each one qpos and one dof wide,
        # so qpos[:nq] and qvel[:nq] are q and dq; the objects' free joints follow.
        if (tuple(names[: self.nq]) != self.joint_names or names[self.nq:] != object_names
                or not np.array_equal(model.jnt_qposadr[: self.nq], np.arange(self.nq))
                or not np.array_equal(model.jnt_dofadr[: self.nq], np.arange(self.nq))):
            raise ConfigError(f"{self.robot.description.mjcf_path}: MuJoCo joints {names} differ from the "
                              f"robot's q order {list(self.joint_names)} followed by the objects {object_names}, "
                              f"one qpos each")
        self._hand_id = {side: model.body(hand.name).id for side, hand in hands.items()}
        self._object_id = {name: model.body(name).id for name in object_names}
        self._object_geom = {name: model.geom(name).id for name in object_names}
        self._object_qpos = {name: int(model.jnt_qposadr[model.joint(name).id]) for name in object_names}
        self._weld = {(name, side): model.equality(f"{name}_{side}_grasp").id
                      for name in object_names for side in SIDES}
        actuated = {int(model.actuator_trnid[a, 0]): a for a in range(model.nu)}
        missing = [self.joint_names[j] for j in range(self.nq) if j not in actuated]
        if missing:
            raise ConfigError(f"{self.robot.description.mjcf_path}: joints {missing} have no actuator")
        self._actuator = np.array([actuated[j] for j in range(self.nq)])  # q index -> actuator index
        self._gain0 = model.actuator_gainprm.copy()
        self._bias0 = model.actuator_biasprm.copy()
        self._lead = servo_lead(model, self._actuator[self.joint_index])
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
            display = os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
            if sys.platform.startswith("linux") and not display:
                # GLFW would print an error and end the process without an exception
                raise InputError("viewer: no display (neither DISPLAY nor WAYLAND_DISPLAY is set); run without the "
                                 "viewer, or on a desktop")
            from mujoco import viewer as mujoco_viewer  # imported late: it needs a display

            self._viewer = mujoco_viewer.launch_passive(model, data)
            self._last_sync = 0.0
            hands = [data.site_xpos[model.site(self.robot.hand_frame(side)).id] for side in SIDES]
            with self._viewer.lock():  # start aimed at the hands, from ahead and to the robot's left
                camera = self._viewer.cam
                camera.lookat[:] = np.mean(hands, axis=0)
                camera.distance, camera.azimuth, camera.elevation = VIEWER_CAMERA
            self._ellipsoid_dofs = np.concatenate([self.robot.chain_indices(s) for s in ("left", "right")])

    def place(self, q: np.ndarray) -> None:
        """Put the simulated robot at rest at ``q`` (nq,) and hold it there (a run that starts elsewhere than
        the home keyframe, e.g. at a plan's first configuration). Objects stay where and as they are (an
        attached one is then pulled to the hand by its weld: place before attaching)."""
        model, data = self._require()
        data.qpos[: self.nq] = self.robot.check_q(q, "q")
        data.qvel[: self.nq] = 0.0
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
            data.ctrl[base_act] = (*to_world(yaw, forward), yaw_rate)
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
        j = self.joint_index  # the lead never takes a goal past a limit (the servo would push the joint there)
        data.ctrl[self._actuator[j]] = np.clip(q[j] + lead, self.q_min[j], self.q_max[j])

    # -- objects -----------------------------------------------------------------------------------------

    def attach(self, name: str, side: str) -> None:
        """Weld object ``name`` to the ``side`` hand ('left' | 'right') at their present relative pose.

        The weld's relative pose (``eq_data``: anchor (3,) at the object's origin, the object's position (3,) and
        orientation (4,) in the hand body's frame) is set from the present state, so nothing jumps; the object
        stops colliding with that hand (see the module docstring). Attaching again re-grasps at the new pose.
        """
        model, data = self._require()
        body, side = self._object(name), self._side(side)
        mujoco.mj_kinematics(model, data)  # after a step the body poses are one step old
        hand = self._hand_id[side]
        relpos = data.xmat[hand].reshape(3, 3).T @ (data.xpos[body] - data.xpos[hand])
        relquat, inverse = np.zeros(4), np.zeros(4)
        mujoco.mju_negQuat(inverse, data.xquat[hand])
        mujoco.mju_mulQuat(relquat, inverse, data.xquat[body])
        weld = self._weld[name, side]
        model.eq_data[weld, :10] = np.concatenate([np.zeros(3), relpos, relquat])
        data.eq_active[weld] = 1
        model.geom_conaffinity[self._object_geom[name]] &= ~HAND_CONTYPE[side]

    def detach(self, name: str, side: str | None = None) -> None:
        """Release object ``name`` from the ``side`` hand (default both); it collides with that hand again."""
        model, data = self._require()
        self._object(name)
        for s in SIDES if side is None else (self._side(side),):
            data.eq_active[self._weld[name, s]] = 0
            model.geom_conaffinity[self._object_geom[name]] |= HAND_CONTYPE[s]

    def attached(self, name: str) -> tuple[str, ...]:
        """The hands ('left', 'right') that hold object ``name`` now."""
        _, data = self._require()
        self._object(name)
        return tuple(s for s in SIDES if data.eq_active[self._weld[name, s]])

    def object_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """World pose of object ``name``: position (3,) in m and orientation quaternion (4,) [w, x, y, z]."""
        _, data = self._require()
        self._object(name)
        adr = self._object_qpos[name]
        return data.qpos[adr: adr + 3].copy(), data.qpos[adr + 3: adr + 7].copy()

    def scale_servos(self, kp: float = 1.0, kv: float = 1.0) -> None:
        """Scale the joints' position servos (not the base's): stiffness kp and damping kv by these factors,
        from the next ``enable`` on (a plant unlike its model, for robustness studies: ``wbc tune --robust``).
        The command's lead (``velocity_feedforward``) keeps the nominal kv/kp, as a controller's servo model
        would."""
        for name, value in (("kp", kp), ("kv", kv)):
            if not (np.isfinite(value) and value > 0):
                raise InputError(f"scale_servos: {name} = {value!r}: expected a positive factor")
        self._require()
        acts = self._actuator[self.joint_index]
        self._gain0[acts, 0] *= kp
        self._bias0[acts, 1] *= kp
        self._bias0[acts, 2] *= kv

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

    def _hand_body(self, spec: mujoco.MjSpec, side: str) -> mujoco.MjsBody:
        """The body that carries the hand frame of ``side`` (a site's parent body, or a body of that name)."""
        frame = self.robot.hand_frame(side)
        site = spec.site(frame)
        body = site.parent if site is not None else spec.body(frame)
        if body is None:
            raise ConfigError(f"{self.robot.description.mjcf_path}: hand frame {frame!r} ({side}) is neither a site "
                              f"nor a body")
        return body

    def _object(self, name: str) -> int:
        if name not in self._object_id:
            raise InputError(f"object = {name!r}: not in the scene, expected one of {sorted(self._object_id)}")
        return self._object_id[name]

    @staticmethod
    def _side(side: str) -> str:
        if side not in SIDES:
            raise InputError(f"side = {side!r}: expected 'left' or 'right'")
        return side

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
        if self.decorate is not None:  # it owns user_scn: it clears and refills it, or leaves it as it is
            self.decorate(scene)
            self._viewer.sync()
            return
        scene.ngeom = 0
        for centre, radii, axes in hand_ellipsoids(model, data, sites, self._ellipsoid_dofs):
            mujoco.mjv_initGeom(scene.geoms[scene.ngeom], mujoco.mjtGeom.mjGEOM_ELLIPSOID,
                                np.maximum(ELLIPSOID_SCALE * radii, 1e-3), centre, axes.ravel(),
                                np.array([0.2, 0.6, 1.0, 0.35], dtype=np.float32))
            scene.ngeom += 1
        self._viewer.sync()

