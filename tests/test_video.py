"""Rendering (``wbc.overlays``, ``wbc.video``, ``wbc run --video``, ``wbc render``, the live viewer's overlays):
headless frames that are not blank, the decorations in the scene with the shapes the analysis functions give,
a run unchanged by rendering or by the viewer, a playable video, and bad options exiting 2 naming them."""

from __future__ import annotations

import json
from pathlib import Path

import mujoco
import numpy as np
import pytest

from tests.see_runs import VIDEO_FPS, VIDEO_SIZE, tiny_runs
from wbc.analysis.manipulability import force_ellipsoid, velocity_ellipsoid
from wbc.analysis.similarity import major_axis
from wbc.backends.mujoco_sim import MujocoBackend
from wbc.cli import main
from wbc.overlays import DISTANCE_SHOWN, FORCE_CLIP, FORCE_SCALE, MIN_SEMI_AXIS, VELOCITY_SCALE, OverlayOptions, draw
from wbc.record import load_record
from wbc.robot import Chain, RobotModel
from wbc.run import LiveOverlays, run_scenario
from wbc.scenario import load_scenario
from wbc.video import RunRenderer, parse_camera

TIMING = ("tick_time_us_median", "tick_time_us_p99", "prepare_time_s", "run_time_s", "deadline_misses")


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, Path]:
    return tiny_runs(tmp_path_factory)


def without_timing(metrics: dict) -> dict:
    return {k: v for k, v in metrics.items() if k not in TIMING}


def metrics(folder: Path) -> dict:
    return json.loads((folder / "metrics.json").read_text())


def test_rendering_leaves_the_run_unchanged(runs):
    """Rendering happens after the run, from its record: the metrics and the recorded motion are the same."""
    plain, video = metrics(runs["plain"]), metrics(runs["video"])
    assert (runs["video"] / "video.mp4").is_file() and not (runs["plain"] / "video.mp4").exists()
    assert without_timing(plain) == without_timing(video)
    a, b = load_record(runs["plain"] / "record.npz"), load_record(runs["video"] / "record.npz")
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.q_command, b.q_command)
    assert json.loads((runs["video"] / "params.json").read_text())["options"]["video"].endswith("video.mp4")


def column_direction(geom: mujoco.MjvGeom, i: int) -> np.ndarray:
    return np.asarray(geom.mat).reshape(3, 3)[:, i]


def assert_same_axis(a: np.ndarray, b: np.ndarray, tol: float = 1e-9) -> None:
    """Unit vectors equal up to sign."""
    assert abs(abs(float(a @ b)) - 1.0) < tol, (a, b)


@pytest.fixture(scope="module")
def frames(runs):
    """Three frames (start, middle, end) of the recorded run with the force ellipsoids, and one frame
    without any decoration, rendered headless: (renderer, {tick: (image, index, geoms copy)}, bare image)."""
    record = load_record(runs["video"] / "record.npz")
    scenario = load_scenario(runs["video"] / "scenario.json")
    robot = RobotModel(scenario.robot)
    out = {}
    with RunRenderer(record, scenario, robot, (320, 240), "iso", OverlayOptions(force=True), caption=False) as r:
        for tick in (0, record.t.size // 2, record.t.size - 1):
            image = r.render_scene(tick)
            scene = r.scene
            geoms = {name: (int(scene.geoms[i].type), np.array(scene.geoms[i].size), np.array(scene.geoms[i].pos),
                            np.array(scene.geoms[i].mat)) for name, i in r.index.items()}
            out[tick] = (image.copy(), dict(r.index), geoms)
        middle = record.t.size // 2
        r.pose(middle)
        r.renderer.update_scene(r.data, camera=r.camera)
        bare = r.renderer.render().copy()
    return record, robot, out, bare


def test_headless_frames_are_not_blank_and_show_the_decorations(frames):
    record, _, out, bare = frames
    for image, _, _ in out.values():
        assert image.shape == (240, 320, 3) and image.dtype == np.uint8
        assert image.std() > 20.0 and len(np.unique(image.reshape(-1, 3), axis=0)) > 200  # a picture, not a fill
    image = out[record.t.size // 2][0]
    changed = np.any(image.astype(int) != bare.astype(int), axis=2).mean()
    assert changed > 0.005  # the decorations cover part of the frame


def test_the_ellipsoids_are_the_analysis_functions(frames):
    """Each hand's ellipsoid geoms carry the semi-axes and directions of velocity_ellipsoid / force_ellipsoid of
    its hip + arm translational Jacobian at the recorded q; the major-axis line is major_axis's; the arrow is
    the recorded desired axis."""
    record, robot, out, _ = frames
    for tick, (_, index, geoms) in out.items():
        robot.update(record.q[tick])
        for side, hand in record.hands.items():
            J_v = robot.hand_jacobian(side, Chain.HIP_ARM)[:3]
            centre = robot.position(robot.hand_frame(side))
            for kind, ellipsoid, scale, clip in (("velocity", velocity_ellipsoid(J_v), VELOCITY_SCALE, np.inf),
                                                 ("force", force_ellipsoid(J_v), FORCE_SCALE, FORCE_CLIP)):
                geom_type, size, pos, mat = geoms[f"{side}.{kind}"]
                assert geom_type == mujoco.mjtGeom.mjGEOM_ELLIPSOID
                expected = np.minimum(ellipsoid.axes * scale, clip)
                assert np.all(expected > MIN_SEMI_AXIS)  # no floor applied at these poses
                np.testing.assert_allclose(size, expected, rtol=1e-6)
                np.testing.assert_allclose(pos, centre, atol=1e-6)
                rotation = mat.reshape(3, 3)
                for i in range(3):
                    assert_same_axis(rotation[:, i], ellipsoid.directions[:, i], 1e-5)
            axis = hand.axis[tick]
            geom_type, size, pos, mat = geoms[f"{side}.major"]
            assert geom_type == mujoco.mjtGeom.mjGEOM_LINE
            assert_same_axis(mat.reshape(3, 3)[:, 2], major_axis(J_v, axis if np.isfinite(axis).all() else None)
                             .direction, 1e-5)
            if np.isfinite(axis).all():
                geom_type, size, pos, mat = geoms[f"{side}.desired"]
                assert geom_type == mujoco.mjtGeom.mjGEOM_ARROW
                np.testing.assert_allclose(mat.reshape(3, 3)[:, 2], axis / np.linalg.norm(axis), atol=1e-5)
                assert f"{side}.planned" in index
            else:
                assert f"{side}.desired" not in index
        assert ("left.trail" in index) == (tick > 0)


def test_the_distance_line_joins_the_closest_pair_when_it_is_small(frames):
    record, _, out, _ = frames
    shown = 0
    for tick, (_, index, geoms) in out.items():
        d = record.obstacle_distance[tick]
        assert ("distance" in index) == (d < DISTANCE_SHOWN)
        if "distance" in index:
            geom_type, size, _, _ = geoms["distance"]
            assert geom_type == mujoco.mjtGeom.mjGEOM_LINE
            assert size[2] == pytest.approx(d, abs=1e-5)  # the run's own record of that distance
            shown += 1
    assert shown >= 1


def test_the_video_plays_at_its_frame_rate(runs):
    import imageio_ffmpeg

    reader = imageio_ffmpeg.read_frames(str(runs["video"] / "video.mp4"))
    meta = reader.__next__()
    frames = [np.frombuffer(f, dtype=np.uint8) for f in reader]
    width, height = (int(v) for v in VIDEO_SIZE.split("x"))
    duration = metrics(runs["video"])["duration_s"]
    assert tuple(meta["size"]) == (width, height) and meta["fps"] == pytest.approx(VIDEO_FPS)
    assert len(frames) == int(duration * VIDEO_FPS + 1e-9) + 1
    assert frames[-1].reshape(height, width, 3).std() > 20.0


def test_render_writes_a_still_of_a_run_folder(runs, tmp_path, capsys):
    from PIL import Image

    still = tmp_path / "still.png"
    assert main(["render", str(runs["plain"]), "--still", str(still), "--camera", "200,-20,1.4", "--size",
                 "160x120", "--json"]) == 0
    done = json.loads(capsys.readouterr().out)
    assert done["still"] == str(still) and "video" not in done
    with Image.open(still) as image:
        assert image.size == (160, 120) and np.asarray(image).std() > 10.0


class FakeViewer:
    """The passive viewer's handle as MujocoBackend uses it (user_scn, is_running, sync, close), no window."""

    def __init__(self, model: mujoco.MjModel) -> None:
        self.user_scn = mujoco.MjvScene(model, 2000)
        self.syncs = 0

    def is_running(self) -> bool:
        return True

    def sync(self) -> None:
        self.syncs += 1

    def close(self) -> None:
        pass


def test_the_viewer_draws_the_overlays_live_and_the_run_is_the_same(runs):
    """``wbc run --viewer``'s path with the window replaced: the backend's refreshes draw LiveOverlays (the
    ellipsoids of the analysis functions at the last tick, the trail and the planned path) into user_scn, and
    the run's metrics are those of the run without a viewer."""
    scenario = load_scenario(runs["plain"] / "scenario.json")  # the resolved scenario repeats the run
    robot = RobotModel(scenario.robot)
    backend = MujocoBackend(robot, scenario.obstacles, velocity_feedforward=True)  # as wbc.backends.open does
    with backend:
        viewer = FakeViewer(backend.model)
        backend._viewer, backend._last_sync, backend.use_viewer = viewer, 0.0, True
        output = run_scenario(scenario, backend, "mujoco", sim=backend, plots=False)
        live = backend.decorate
    assert isinstance(live, LiveOverlays) and viewer.syncs >= live.frames >= 1  # the first: before a tick
    assert without_timing(json.loads(json.dumps(output.metrics))) == without_timing(metrics(runs["plain"]))
    # the last refresh's scene, drawn again from the same frame, and checked against the analysis
    scene = mujoco.MjvScene(backend.model, 2000)
    index = draw(scene, live.last, live.options)
    assert {"left.velocity", "left.major", "left.trail", "right.velocity"} <= set(index)
    assert viewer.user_scn.ngeom == scene.ngeom
    tick = int(np.argmin(np.abs(output.record.t - live.last.t)))
    robot.update(output.record.q[tick])
    J_v = robot.hand_jacobian("left", Chain.HIP_ARM)[:3]
    geom = viewer.user_scn.geoms[index["left.velocity"]]
    np.testing.assert_allclose(np.array(geom.size), VELOCITY_SCALE * velocity_ellipsoid(J_v).axes, rtol=1e-6)
    if "left.planned" in index:
        assert viewer.user_scn.geoms[index["left.planned"]].type == mujoco.mjtGeom.mjGEOM_LINE


@pytest.mark.parametrize(("args", "fragment"), [
    (["--video", "--camera", "nowhere"], "--camera 'nowhere': no such camera"),
    (["--video", "--camera", "10,20"], "--camera '10,20': expected azimuth,elevation,distance"),
    (["--video", "--camera", "10,95,1"], "elevation 95 is outside"),
    (["--video", "--camera", "10,-20,-1"], "distance -1 must be positive"),
    (["--video", "--fps", "0"], "--fps 0.0"),
    (["--video", "--size", "641x480"], "--size '641x480'"),
    (["--video", "{missing}/clip.mp4"], "no directory"),
    (["--video", "{tmp}/clip.avi"], "expected a .mp4 file"),
    (["--camera", "iso"], "--camera iso: only with --video"),
])
def test_bad_render_options_exit_2_naming_them_before_the_run(args, fragment, tmp_path, capsys):
    out = tmp_path / "out"
    args = [a.format(missing=tmp_path / "no" / "such", tmp=tmp_path) for a in args]
    code = main(["run", "obstacle_reach", "--out", str(out), *args])
    err = capsys.readouterr().err
    assert code == 2 and fragment in err and "Traceback" not in err, err
    assert not out.exists()


def test_render_of_a_folder_that_is_not_a_run_exits_2(tmp_path, capsys):
    assert main(["render", str(tmp_path / "nothing")]) == 2
    err = capsys.readouterr().err
    assert "nothing: no record.npz (not a wbc run folder)" in err and "Traceback" not in err


def test_camera_names_presets_and_triples():
    assert parse_camera("front").preset == "front" and parse_camera("front").distance is None
    assert parse_camera("head", ["head"]).name == "head"
    triple = parse_camera(" 30, -20.5, 2 ")
    assert (triple.azimuth, triple.elevation, triple.distance, triple.name) == (30.0, -20.5, 2.0, None)
