"""The run plots (``wbc.plots``): every PNG is written, valid and non-trivial, for the awkward records too."""

from __future__ import annotations

import matplotlib
import numpy as np
import pytest
from matplotlib.image import imread

from wbc.analysis.manipulability import Ellipsoid
from wbc.plots import N_ELLIPSOIDS, PLOT_NAMES, _ellipsoid_mesh, _hand_paths, write_plots
from wbc.record import HandRecord, RunRecord
from wbc.robot import RobotModel

EXPECTED = ["joints.png", "manipulability.png", "similarity.png", "distances.png", "tracking.png", "tick_time.png",
            "hand_path_3d.png"]


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return RobotModel()


def make_record(robot: RobotModel, ticks: int = 60, sides: tuple[str, ...] = ("left", "right"), base: bool = True,
                ceiling: bool = True) -> RunRecord:
    """Small sinusoidal motions about home (the base's too when ``base``), hands at their forward kinematics."""
    t = np.arange(ticks) * 0.02
    wave = np.sin(np.linspace(0.0, 2.0 * np.pi, ticks))[:, None]
    amplitude = np.zeros(robot.nq)
    amplitude[robot.indices(["hip_pitch", "left_elbow_pitch", "right_shoulder_pitch"])] = 0.2
    if base:
        amplitude[:3] = (0.1, 0.05, 0.2)
    q = robot.q_home + wave * amplitude
    hands = {}
    for side in sides:
        position = np.empty((ticks, 3))
        for k in range(ticks):
            robot.update(q[k])
            position[k] = robot.position(robot.hand_frame(side))
        axis = np.tile([0.0, 0.0, 1.0], (ticks, 1))
        hands[side] = HandRecord(
            position=position, target=position + 0.002, axis=axis, s_index=0.8 + 0.1 * wave[:, 0],
            anisotropy=np.full(ticks, 0.4), manipulability_conventional=np.full(ticks, 0.05),
            manipulability_proposed=np.full(ticks, 0.04),
            t_ceiling=t[:: max(1, ticks // 4)] if ceiling else np.zeros(0),
            s_ceiling=np.full(len(t[:: max(1, ticks // 4)]), 0.95) if ceiling else np.zeros(0))
    return RunRecord(t=t, joint_names=list(robot.joint_names), q=q, q_command=q, phase=(t > t[-1] / 2).astype(int),
                     phases=["reach", "lift"], hands=hands,
                     obstacle_distance=0.1 + 0.02 * wave[:, 0], self_distance=np.full(ticks, 0.2),
                     base_velocity=np.zeros((ticks, 2)), tick_time_us=np.linspace(300.0, 500.0, ticks),
                     braking=np.zeros(ticks, bool))


def check_written(paths, out_dir) -> None:
    assert [p.name for p in paths] == EXPECTED == list(PLOT_NAMES)
    for path in paths:
        assert path.parent == out_dir
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert path.stat().st_size > 10_000, path.name
        image = imread(path)
        assert image.shape[0] > 300 and image.shape[1] > 600, path.name
        assert image[..., :3].std() > 0.01, f"{path.name} is blank"


def test_two_hands_with_base_motion(robot, tmp_path):
    backend = matplotlib.get_backend()
    check_written(write_plots(make_record(robot), robot, tmp_path / "plots", title="two hands"), tmp_path / "plots")
    assert matplotlib.get_backend() == backend


def test_one_hand_with_nan_gaps_without_base_or_ceiling(robot, tmp_path):
    record = make_record(robot, sides=("right",), base=False, ceiling=False)
    arm = [j for j, name in enumerate(record.joint_names) if not name.startswith("base_")]
    record.joint_names = [record.joint_names[j] for j in arm]  # a robot's record without base columns
    record.q, record.q_command = record.q[:, arm], record.q_command[:, arm]
    hand = record.hands["right"]
    hand.target[10:25] = hand.axis[10:25] = np.nan
    hand.s_index[10:25] = hand.anisotropy[10:25] = np.nan
    hand.position[40:45] = hand.manipulability_proposed[40:45] = np.nan
    record.tick_time_us[5:8] = np.nan
    check_written(write_plots(record, robot, tmp_path), tmp_path)


def test_single_tick(robot, tmp_path):
    check_written(write_plots(make_record(robot, ticks=1), robot, tmp_path, title="one tick"), tmp_path)


def test_all_nan_distances(robot, tmp_path):
    record = make_record(robot)
    record.obstacle_distance[:] = record.self_distance[:] = np.nan
    check_written(write_plots(record, robot, tmp_path), tmp_path)


def test_ellipsoids_along_each_path(robot):
    figure = _hand_paths(make_record(robot, sides=("left",), ticks=40), robot)
    for ax in figure.axes:  # the velocity and the force axes: one wireframe per pick, one line per path
        assert len(ax.collections) == N_ELLIPSOIDS
    short = _hand_paths(make_record(robot, ticks=3), robot)
    assert [len(ax.collections) for ax in short.axes] == [2 * 3, 2 * 3]


def test_ellipsoid_mesh_has_the_scaled_clipped_semi_axes():
    directions = np.linalg.qr(np.random.default_rng(1).normal(size=(3, 3)))[0]
    center = np.array([0.3, -0.2, 1.0])
    mesh = _ellipsoid_mesh(center, Ellipsoid(np.array([2.0, 1.0, np.inf]), directions), scale=0.05, clip=0.2)
    local = np.einsum("ji,jvu->ivu", directions, mesh - center[:, None, None])  # in the ellipsoid's own axes
    np.testing.assert_allclose(np.abs(local).reshape(3, -1).max(axis=1), [0.1, 0.05, 0.2], rtol=0.05)
