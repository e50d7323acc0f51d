"""RobotModel: Pinocchio against MuJoCo on the same MJCF, Table 1 lengths, chains and input errors."""

from __future__ import annotations

import copy
import pickle
import shutil

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from tests.conftest import random_q
from wbc.errors import ConfigError, InputError
from wbc.robot import Chain, RobotDescription, RobotModel


@pytest.fixture(scope="module")
def mj(robot):
    model = mujoco.MjModel.from_xml_path(str(robot.description.mjcf_path))
    return model, mujoco.MjData(model)


def test_joint_order_matches_mujoco(robot, mj):
    model, _ = mj
    mj_names = [model.joint(i).name for i in range(model.njnt)]
    assert list(robot.joint_names) == mj_names
    assert robot.nq == model.nq == model.nv == 18


@pytest.mark.parametrize("site", ["left_hand_tip", "right_hand_tip", "head_top", "head_camera"])
def test_fk_and_jacobians_match_mujoco(robot, mj, site):
    """Placements and LOCAL_WORLD_ALIGNED Jacobians agree with mj_jacSite on 200 random configurations."""
    model, data = mj
    site_id = model.site(site).id
    rng = np.random.default_rng(1)
    jacp, jacr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
    worst_pose, worst_jac = 0.0, 0.0
    for _ in range(200):
        q = random_q(robot, rng, margin=0.0)
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        mujoco.mj_jacSite(model, data, jacp, jacr, site_id)
        robot.update(q)
        T = robot.placement(site)
        worst_pose = max(worst_pose, np.abs(T.translation - data.site_xpos[site_id]).max(),
                         np.abs(T.rotation - data.site_xmat[site_id].reshape(3, 3)).max())
        worst_jac = max(worst_jac, np.abs(robot.jacobian(site) - np.vstack([jacp, jacr])).max())
    assert worst_pose < 1e-9
    assert worst_jac < 1e-9


def test_world_and_local_jacobians_are_the_documented_transforms(robot):
    """J_LWA = [[I, −[p]×], [0, I]] J_WORLD and J_LWA = blkdiag(R, R) J_LOCAL (method.md 0)."""
    robot.update(random_q(robot, np.random.default_rng(2)))
    T = robot.placement("left_hand_tip")
    p = T.translation
    skew = np.array([[0, -p[2], p[1]], [p[2], 0, -p[0]], [-p[1], p[0], 0]])
    J_world, J_local, J_lwa = (robot.jacobian("left_hand_tip", r) for r in ("world", "local", "local_world_aligned"))
    shift = np.block([[np.eye(3), -skew], [np.zeros((3, 3)), np.eye(3)]])
    np.testing.assert_allclose(shift @ J_world, J_lwa, atol=1e-12)
    R = T.rotation
    np.testing.assert_allclose(np.vstack([R @ J_local[:3], R @ J_local[3:]]), J_lwa, atol=1e-12)


def test_table1_link_lengths(robot):
    """Paper Table 1 as read in method.md 12, measured on the model at home (q = 0)."""
    robot.update(np.zeros(robot.nq))
    frame = {n: robot.placement(n).translation for n in
             ("hip_yaw_link", "neck_yaw_link", "head_top", "left_shoulder_pitch_link", "right_shoulder_pitch_link",
              "left_forearm", "right_forearm", "left_hand", "right_hand", "left_hand_tip", "right_hand_tip")}
    hip = frame["hip_yaw_link"]
    assert hip[2] == pytest.approx(0.85)
    for side in ("left", "right"):
        shoulder = frame[f"{side}_shoulder_pitch_link"]
        assert shoulder[2] - hip[2] == pytest.approx(0.438)  # L1
        assert abs(shoulder[1]) == pytest.approx(0.196)  # L3
        assert np.linalg.norm(frame[f"{side}_forearm"] - shoulder) == pytest.approx(0.282)  # L4
        assert np.linalg.norm(frame[f"{side}_hand"] - frame[f"{side}_forearm"]) == pytest.approx(0.152)  # L5
        assert np.linalg.norm(frame[f"{side}_hand_tip"] - frame[f"{side}_hand"]) == pytest.approx(0.260)  # LE
    assert frame["head_top"][2] - frame["neck_yaw_link"][2] == pytest.approx(0.276)  # LH
    assert frame["head_top"][2] == pytest.approx(1.6)


@pytest.mark.parametrize(("chain", "groups"), [
    (Chain.ARM, ["left_arm"]), (Chain.HIP_ARM, ["hip", "left_arm"]), (Chain.BASE_HIP_ARM, ["base", "hip", "left_arm"]),
])
def test_chain_columns_are_the_full_jacobian_columns(robot, chain, groups):
    robot.update(random_q(robot, np.random.default_rng(3)))
    cols = np.concatenate([robot.group_indices[g] for g in groups])
    np.testing.assert_array_equal(robot.hand_jacobian("left", chain), robot.jacobian("left_hand_tip")[:, cols])
    # joints outside the chain do not move the left hand, except the other groups of the tree path
    off_path = np.concatenate([robot.group_indices[g] for g in ("neck", "right_arm")])
    assert np.all(robot.jacobian("left_hand_tip")[:, off_path] == 0.0)


def test_q_from_dict_and_check_q_errors(robot):
    q = robot.q_from_dict({"left_elbow_pitch": -0.5})
    assert q[robot.joint_names.index("left_elbow_pitch")] == -0.5 and np.count_nonzero(q) == 1
    with pytest.raises(InputError, match="unknown joint 'left_knee'"):
        robot.q_from_dict({"left_knee": 0.1})
    with pytest.raises(InputError, match=r"left_wrist_pitch.*inf"):
        robot.q_from_dict({"left_wrist_pitch": float("inf")})
    with pytest.raises(InputError, match="expected a finite number"):
        robot.q_from_dict({"left_wrist_pitch": "0.1"})
    with pytest.raises(InputError, match=r"shape \(3,\)"):
        robot.update(np.zeros(3))
    bad = np.zeros(robot.nq)
    bad[5] = np.nan
    with pytest.raises(InputError, match="hip_roll"):
        robot.update(bad)
    huge = np.full(robot.nq, 1e308)  # finite entries whose sum overflows: the exact scan accepts them
    np.testing.assert_array_equal(robot.check_q(huge), huge)
    bad[3], bad[5] = np.inf, -np.inf  # the sum is NaN; the first bad entry is named
    with pytest.raises(InputError, match=r"hip_yaw.*inf"):
        robot.check_q(bad)
    with pytest.raises(InputError, match="frame 'left_foot'"):
        robot.placement("left_foot")


def test_limits_are_loaded(robot):
    lim = robot.limits
    assert np.all(np.isinf(lim.q_min[:2])) and np.all(np.isfinite(lim.q_min[3:]))
    assert np.all(lim.q_min < lim.q_max)
    assert np.all(lim.velocity > 0) and np.all(lim.acceleration > 0) and np.all(lim.jerk > 0)
    assert lim.velocity[robot.joint_names.index("left_elbow_pitch")] == 2.0


def _copy_robot(tmp_path, edit):
    src = RobotDescription.load("humanoid15").directory
    dst = tmp_path / "robot"
    shutil.copytree(src, dst)
    text = (dst / "robot.toml").read_text()
    (dst / "robot.toml").write_text(edit(text))
    return dst


@pytest.mark.parametrize(("edit", "message"), [
    (lambda t: t.replace('mjcf = "humanoid15.xml"', 'mjcf = "nope.xml"'), "mjcf = 'nope.xml': expected the name"),
    (lambda t: t.replace("wheel_radius = 0.08", "wheel_radius = -1"), "base.wheel_radius = -1: expected a "),
    (lambda t: t.replace('"hip_roll"]', '"hip_rol"]'), "chains.hip: unknown joint 'hip_rol'"),
    (lambda t: t.replace("velocity = 1.0\n", "velocity = [1, 2]\n", 1), "group.hip.velocity"),
    (lambda t: t.replace("[frames]", "[framez]"), r"top level: unknown field\(s\) ['framez']"),
    (lambda t: t + "\n[[[", "invalid TOML"),
])
def test_malformed_robot_file_names_the_field(tmp_path, edit, message):
    with pytest.raises(ConfigError, match=message.replace("[", r"\[")):
        RobotModel(_copy_robot(tmp_path, edit))


def test_unknown_robot_lists_known_ones():
    with pytest.raises(ConfigError, match=r"known robots: .*humanoid15"):
        RobotDescription.load("humanoid99")


def test_placements_follow_updates_and_jacobians_validate_on_a_cache_miss(robot):
    """``placement`` is the element of data.oMf that every update rewrites; the Jacobian cache (keyed by name)
    validates the reference and the frame when it computes, and caches nothing then."""
    robot.update(random_q(robot, np.random.default_rng(6)))
    T = robot.placement("left_hand_tip")
    before = T.translation.copy()
    robot.update(random_q(robot, np.random.default_rng(7)))
    assert not np.allclose(T.translation, before)
    np.testing.assert_array_equal(T.homogeneous, robot.placement("left_hand_tip").homogeneous)
    np.testing.assert_array_equal(robot.position("left_hand_tip"), T.translation)
    for _ in range(2):
        with pytest.raises(InputError, match="reference = 'body'"):
            robot.jacobian("left_hand_tip", "body")
        with pytest.raises(InputError, match="frame 'left_foot'"):
            robot.jacobian("left_foot")
    J = robot.jacobian("left_hand_tip", "world")
    assert robot.jacobian("left_hand_tip", "world") is J
    robot.update(random_q(robot, np.random.default_rng(8)))
    fresh = pin.getFrameJacobian(robot.model, robot.data, robot.frame_id("left_hand_tip"), pin.ReferenceFrame.WORLD)
    np.testing.assert_array_equal(robot.jacobian("left_hand_tip", "world"), fresh)


@pytest.mark.parametrize("duplicate", [copy.deepcopy, lambda robot: pickle.loads(pickle.dumps(robot))])
def test_a_copied_robot_has_its_own_kinematics(robot, duplicate):
    robot.update(random_q(robot, np.random.default_rng(9)))
    robot.placement("left_hand_tip"), robot.jacobian("left_hand_tip")  # fill the caches before copying
    twin, q = duplicate(robot), random_q(robot, np.random.default_rng(10))
    before = robot.placement("left_hand_tip").homogeneous.copy()
    twin.update(q)
    reference = RobotModel("humanoid15")
    reference.update(q)
    np.testing.assert_array_equal(twin.placement("left_hand_tip").homogeneous,
                                  reference.placement("left_hand_tip").homogeneous)
    np.testing.assert_array_equal(twin.jacobian("left_hand_tip"), reference.jacobian("left_hand_tip"))
    np.testing.assert_array_equal(robot.placement("left_hand_tip").homogeneous, before)
