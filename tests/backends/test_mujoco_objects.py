"""MuJoCo backend objects: free bodies on obstacles and the floor, grasped by a weld switched on at the grasp."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from wbc.backends.mujoco_sim import MujocoBackend, solid_inertia
from wbc.errors import InputError
from wbc.robot import RobotModel
from wbc.state import Command

# The left hand tip is at (0.412, 0.196, 1.006) m at home; the table's top is at z = 0.90 m, under the hand.
TABLE = {"name": "table", "shape": "box", "size": [0.15, 0.2, 0.02], "pos": [0.5, 0.196, 0.88]}
CUP = {"name": "cup", "shape": "cylinder", "size": [0.03, 0.05], "pos": [0.45, 0.196, 0.95]}
# Between the hand tips, 9 mm into each hand's capsule: only the grasp's contact exclusion lets it be held.
BOX = {"name": "box", "shape": "box", "size": [0.05, 0.17, 0.05], "pos": [0.412, 0.0, 1.006], "mass": 0.3}


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return RobotModel("humanoid15")


def smooth(t: float, duration: float) -> float:
    s = min(max(t / duration, 0.0), 1.0)
    return 3 * s**2 - 2 * s**3


def run(backend, seconds, q_of_t, watch=()):
    """Command ``q_of_t(t)`` (t from 0) for ``seconds``; per step, each watched (object, side)'s pose in the hand."""
    dt = backend.model.opt.timestep
    start = backend.read_state().t
    poses = []
    for k in range(1, round(seconds / dt) + 1):
        q = q_of_t(k * dt)
        backend.send(Command(t=0.0, q=q, dq=np.zeros_like(q), wheel_speeds=np.zeros(2)))
        backend.advance(start + k * dt)
        poses.append([pose_in_hand(backend, name, side) for name, side in watch])
    return poses


def pose_in_hand(backend, name, side):
    """(position (3,), rotation (3, 3)) of object ``name`` in the frame of the body of the ``side`` hand frame."""
    model, data = backend.model, backend.data
    mujoco.mj_kinematics(model, data)
    hand = model.site_bodyid[model.site(backend.robot.hand_frame(side)).id]
    body = model.body(name).id
    rotation = data.xmat[hand].reshape(3, 3)
    return rotation.T @ (data.xpos[body] - data.xpos[hand]), rotation.T @ data.xmat[body].reshape(3, 3)


def drift(poses, reference):
    """Largest position (m) and rotation (rad) departure of ``poses`` from ``reference``."""
    p0, r0 = reference
    position = max(np.linalg.norm(p - p0) for p, _ in poses)
    angle = max(np.arccos(np.clip((np.trace(r0.T @ r) - 1) / 2, -1, 1)) for _, r in poses)
    return position, angle


def contacts(backend, name):
    model, data = backend.model, backend.data
    pairs = {(model.geom(c.geom1).name, model.geom(c.geom2).name) for c in data.contact[: data.ncon]}
    return {a if b == name else b for a, b in pairs if name in (a, b)}


def tilt(quat):
    """Angle (rad) between the body's z axis and the world's."""
    rotation = np.zeros(9)
    mujoco.mju_quat2Mat(rotation, quat)
    return np.arccos(np.clip(rotation[8], -1, 1))


def test_objects_come_after_the_robot_and_a_cup_stands_on_the_table(robot):
    with MujocoBackend(robot, obstacles=[TABLE], objects=[CUP]) as backend:
        assert backend.model.nq == robot.nq + 7 and backend.model.nv == robot.nv + 6
        position, quat = backend.object_pose("cup")
        assert position == pytest.approx(CUP["pos"]) and quat == pytest.approx([1, 0, 0, 0])
        backend.enable()
        run(backend, 1.0, lambda t: robot.q_home)
        position, quat = backend.object_pose("cup")
        assert np.linalg.norm(position - CUP["pos"]) < 1e-3 and tilt(quat) < 1e-3
        assert contacts(backend, "cup") == {"table"}
        state = backend.read_state()
        assert state.q.shape == (robot.nq,) and state.q == pytest.approx(robot.q_home, abs=0.01)
        q = robot.q_home.copy()
        q[robot.indices(["left_elbow_pitch"])] = -0.3
        backend.place(q)
        assert backend.read_state().q == pytest.approx(q) and backend.object_pose("cup")[0] == pytest.approx(position)


def test_cup_attached_to_the_left_hand_follows_it_and_settles_when_detached(robot):
    shoulder = robot.indices(["left_shoulder_pitch"])[0]

    def arm(pitch):
        q = robot.q_home.copy()
        q[shoulder] = pitch
        return q

    with MujocoBackend(robot, obstacles=[TABLE], objects=[CUP]) as backend:
        backend.enable()
        run(backend, 0.2, lambda t: robot.q_home)
        backend.attach("cup", "left")
        assert backend.attached("cup") == ("left",)
        grasp = pose_in_hand(backend, "cup", "left")
        up = run(backend, 1.3, lambda t: arm(-0.5 * smooth(t, 1.0)), watch=[("cup", "left")])
        lifted = backend.object_pose("cup")[0]
        down = run(backend, 1.2, lambda t: arm(-0.5 + 0.4 * smooth(t, 1.0)), watch=[("cup", "left")])
        position, angle = drift([p for [p] in up + down], grasp)
        assert position < 1e-3 and angle < 0.01  # measured 0.39 mm, 0.0032 rad
        assert lifted[2] - CUP["pos"][2] > 0.2  # it really went up with the hand
        assert "left_hand" not in contacts(backend, "cup")
        released = backend.object_pose("cup")[0]
        backend.detach("cup")
        assert backend.attached("cup") == ()
        run(backend, 1.0, lambda t: arm(-0.1))
        position, quat = backend.object_pose("cup")
        assert released[2] - position[2] > 0.04  # fell onto the table
        assert position[2] == pytest.approx(CUP["pos"][2], abs=1e-3) and tilt(quat) < 0.01
        assert np.linalg.norm(backend.data.qvel[robot.nv:]) < 0.01


def test_two_hands_carry_one_box_and_let_it_fall_to_the_floor(robot):
    shoulders = robot.indices(["left_shoulder_pitch", "right_shoulder_pitch"])
    rolls = robot.indices(["left_shoulder_roll", "right_shoulder_roll"])

    def arms(pitch, roll=0.0):
        q = robot.q_home.copy()
        q[shoulders] = pitch
        q[rolls] = roll  # the roll axes are mirrored: positive opens both arms
        return q

    with MujocoBackend(robot, objects=[BOX]) as backend:
        backend.enable()
        backend.attach("box", "left")
        backend.attach("box", "right")
        assert backend.attached("box") == ("left", "right")
        watch = [("box", "left"), ("box", "right")]
        grasps = [pose_in_hand(backend, *w) for w in watch]
        poses = run(backend, 1.0, lambda t: arms(-0.4 * smooth(t, 0.8)), watch=watch)
        for i, grasp in enumerate(grasps):
            position, angle = drift([p[i] for p in poses], grasp)
            assert position < 1e-3 and angle < 0.01  # measured 0.30 mm, 0.0004 rad (5.2 mm with hand contacts)
        assert backend.object_pose("box")[0][2] - BOX["pos"][2] > 0.15
        assert not contacts(backend, "box")
        backend.detach("box")
        assert backend.attached("box") == ()
        run(backend, 2.0, lambda t: arms(-0.4, 0.3 * smooth(t, 0.5)))  # open the arms: the box drops
        position, _ = backend.object_pose("box")
        assert position[2] == pytest.approx(BOX["size"][2], abs=2e-3) and contacts(backend, "box") == {"floor"}


def test_hands_still_collide_with_obstacles(robot):
    ball = {"name": "ball", "shape": "sphere", "size": [0.03], "pos": [0.412, 0.196, 1.006]}  # at the left hand tip
    with MujocoBackend(robot, obstacles=[ball]) as backend:
        assert contacts(backend, "ball") == {"left_hand"}


@pytest.mark.parametrize("shape, size", [("box", [0.05, 0.1, 0.02]), ("sphere", [0.04]),
                                         ("cylinder", [0.03, 0.05]), ("capsule", [0.02, 0.07])])
def test_solid_inertia_matches_mujoco(shape, size):
    spec = mujoco.MjSpec()
    spec.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_TRUE
    body = spec.worldbody.add_body()
    body.add_freejoint()
    geom = body.add_geom(type=getattr(mujoco.mjtGeom, f"mjGEOM_{shape.upper()}"), mass=0.3)
    geom.size[: len(size)] = size
    model = spec.compile()
    assert solid_inertia(shape, np.resize(size, 3), 0.3) == pytest.approx(model.body_inertia[1], rel=1e-9)


@pytest.mark.parametrize("change, message", [
    ({"shape": "cone"}, r"object 'cup': shape = 'cone'"),
    ({"size": [0.03]}, r"object 'cup': size = \[0.03\], expected 2"),
    ({"pos": [0, 0]}, r"object 'cup': pos = \[0.0, 0.0\]"),
    ({"quat": [0, 0, 0, 0]}, r"object 'cup': quat = \[0.0, 0.0, 0.0, 0.0\]"),
    ({"mass": -1}, r"object 'cup': mass = -1"),
    ({"mass": "heavy"}, r"object 'cup': mass = 'heavy'"),
    ({"rgba": [1, 0, 0]}, r"object 'cup': rgba = \[1.0, 0.0, 0.0\]"),
    ({"name": "torso"}, r"object 'torso': name = 'torso', expected a name no body"),
    ({"name": "table"}, r"object 'table': name = 'table', expected a name no body"),
    ({"name": ""}, r"object '': name = '', expected a name no body"),
])
def test_bad_object_specs_name_the_object_and_the_field(robot, change, message):
    with pytest.raises(InputError, match=message):
        MujocoBackend(robot, obstacles=[TABLE], objects=[{**CUP, **change}]).connect()


def test_grasp_calls_name_a_bad_object_or_side(robot):
    with pytest.raises(InputError, match=r"object 'cup': name = 'cup', expected a name no body"):
        MujocoBackend(robot, objects=[CUP, CUP]).connect()
    with MujocoBackend(robot, objects=[CUP]) as backend:
        with pytest.raises(InputError, match=r"object = 'mug'.*\['cup'\]"):
            backend.attach("mug", "left")
        with pytest.raises(InputError, match=r"side = 'middle'"):
            backend.detach("cup", "middle")
        with pytest.raises(InputError, match=r"object = 'mug'"):
            backend.object_pose("mug")
