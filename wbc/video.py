"""Videos and stills of a run, rendered offscreen from its ``RunRecord`` (``wbc run --video``, ``wbc render``).

Rendering happens after the run, from what it recorded: the measured q of every tick (and the free objects'
poses) is put into a MuJoCo model of the run's scene (built as ``MujocoBackend`` builds it, with the scenario's
obstacles and objects, and a sky) and drawn with ``mujoco.Renderer``, with the decorations of ``wbc.overlays``
and a caption (time, stage, S and S* of each hand with a desired axis, the closest obstacle distance). So
rendering cannot change the control run. Frames are taken at ``fps`` per second of run time (the tick nearest
each frame time) and encoded to H.264 (yuv420p, ``+faststart``, plays in browsers) by the ffmpeg binary that
the ``imageio-ffmpeg`` wheel ships.

Headless rendering needs an OpenGL context without a display: EGL (``MUJOCO_GL=egl``, which ``wbc`` sets by
default where no display is set, see ``wbc/__init__.py``; Debian's ``libegl1`` and ``libgl1-mesa-dri``).
The frame rate on a machine without a GPU is Mesa's software rasteriser's: ``SHADOWS`` and ``MULTISAMPLES``
below trade shadows and smooth edges for it (README: measured frames/s).

Cameras (``--camera``): a preset (``CAMERA_PRESETS``: a free camera from a direction given as MuJoCo's azimuth
and elevation in degrees, ``DEFAULT_DISTANCE`` away from the hands' midpoint averaged over ``AIM_WINDOW``, so
it follows a driving base), a camera of the model by name, or ``azimuth,elevation,distance`` (degrees,
degrees, metres) for a free camera aimed the same way.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from wbc.errors import InputError
from wbc.overlays import OverlayFrame, OverlayOptions, RecordOverlays, draw
from wbc.record import RunRecord
from wbc.robot import RobotModel
from wbc.scenario import Scenario
from wbc.scene import Scene

CAMERA_PRESETS = {  # name -> (azimuth, elevation) in degrees; the robot faces +x
    "iso": (215.0, -25.0),  # ahead and to the robot's left, from above
    "front": (180.0, -12.0),
    "left": (270.0, -12.0),
    "right": (90.0, -12.0),
    "top": (180.0, -89.0),
}
DEFAULT_CAMERA = "iso"
DEFAULT_SIZE = (640, 480)
DEFAULT_FPS = 30.0
MAX_FPS = 240.0
MAX_SIZE = 4096
SHADOWS = False  # shadows: the MJCF's 4096 px map costs 4x the frame time in software; 1024 px shows acne
MULTISAMPLES = 4  # offscreen multisampling (smooth edges; as costly as 1024 px shadows)
DEFAULT_DISTANCE = 1.6  # m from a free camera to its target
AIM_WINDOW = 3.0  # s over which a free camera's target, the hands' midpoint, is averaged
MAX_GEOM = 4000  # room in the scene for the model's geoms and the decorations


@dataclass(frozen=True)
class CameraSpec:
    """A camera: ``name`` of a model camera, or a free camera at ``azimuth``, ``elevation`` (degrees) and
    ``distance`` (m; None: ``DEFAULT_DISTANCE``) aimed at the hands' midpoint (``preset``: its preset's name)."""

    name: str | None = None
    azimuth: float = CAMERA_PRESETS[DEFAULT_CAMERA][0]
    elevation: float = CAMERA_PRESETS[DEFAULT_CAMERA][1]
    distance: float | None = None
    preset: str | None = DEFAULT_CAMERA


def model_cameras(model: mujoco.MjModel) -> list[str]:
    """The names of the model's cameras."""
    return [model.camera(i).name for i in range(model.ncam) if model.camera(i).name]


def parse_camera(text: str | None, cameras: list[str] = (), option: str = "--camera") -> CameraSpec:
    """The camera ``text`` names: a preset, one of ``cameras`` (the model's), or 'azimuth,elevation,distance';
    ``InputError`` naming ``option`` and the value otherwise."""
    if text is None:
        return CameraSpec()
    text = text.strip()
    if text in CAMERA_PRESETS:
        azimuth, elevation = CAMERA_PRESETS[text]
        return CameraSpec(None, azimuth, elevation, None, text)
    if text in cameras:
        return CameraSpec(name=text, preset=None)
    if "," not in text:
        known = sorted(CAMERA_PRESETS) + sorted(cameras)
        raise InputError(f"{option} {text!r}: no such camera (expected one of {known}, or azimuth,elevation,distance "
                         f"in degrees, degrees, metres)")
    parts = text.split(",")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise InputError(f"{option} {text!r}: expected azimuth,elevation,distance as 3 finite numbers (degrees, "
                         f"degrees, metres), e.g. 215,-25,1.8")
    azimuth, elevation, distance = values
    if not -90.0 <= elevation <= 90.0:
        raise InputError(f"{option} {text!r}: elevation {elevation:g} is outside [-90, 90] degrees")
    if not distance > 0.0:
        raise InputError(f"{option} {text!r}: distance {distance:g} must be positive (metres)")
    return CameraSpec(None, azimuth, elevation, distance, None)


def parse_size(text: str | None, option: str = "--size") -> tuple[int, int]:
    """(width, height) px from 'WIDTHxHEIGHT' (even numbers from 16 to ``MAX_SIZE``: H.264's yuv420p)."""
    if text is None:
        return DEFAULT_SIZE
    width, _, height = text.lower().partition("x")
    try:
        size = (int(width), int(height))
    except ValueError:
        size = (0, 0)
    if not all(16 <= s <= MAX_SIZE and s % 2 == 0 for s in size):
        raise InputError(f"{option} {text!r}: expected WIDTHxHEIGHT in pixels, even numbers from 16 to {MAX_SIZE}, "
                         f"e.g. 640x480")
    return size


def parse_fps(value: float | None, option: str = "--fps") -> float:
    """Frames per second of run time, in (0, ``MAX_FPS``]."""
    if value is None:
        return DEFAULT_FPS
    if not (math.isfinite(value) and 0.0 < value <= MAX_FPS):
        raise InputError(f"{option} {value!r}: expected frames per second in (0, {MAX_FPS:g}]")
    return float(value)


def check_output(path: str | Path, suffixes: tuple[str, ...], option: str) -> Path:
    """``path`` if a file can be written there (its folder exists and is writable, the suffix fits);
    ``InputError`` naming ``option`` otherwise."""
    path = Path(path)
    if path.is_dir():
        raise InputError(f"{option} {path}: is a directory")
    if path.suffix.lower() not in suffixes:
        raise InputError(f"{option} {path}: expected a {' or '.join(suffixes)} file")
    folder = path.parent
    if not folder.is_dir():
        raise InputError(f"{option} {path}: cannot write: no directory {str(folder)!r}")
    if not os.access(folder, os.W_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise InputError(f"{option} {path}: cannot write: permission denied")
    return path


def ensure_headless_gl() -> None:
    """``InputError`` when MuJoCo's OpenGL backend cannot render here: no display, and mujoco was imported with
    another backend than EGL or OSMesa (it reads MUJOCO_GL once, at its first import: ``wbc`` sets it to egl
    when it comes first), or that backend's libraries are missing."""
    from mujoco import gl_context

    context = getattr(gl_context, "GLContext", None)
    module = getattr(context, "__module__", "") or ""
    if context is None or module.endswith("gl_context"):  # mujoco's placeholder for a backend that failed
        raise InputError(f"rendering: MuJoCo has no OpenGL backend (MUJOCO_GL = {os.environ.get('MUJOCO_GL', '')!r}"
                         f"); for headless EGL install Debian's libegl1 and libgl1-mesa-dri")
    display = os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    if not display and not module.startswith(("mujoco.egl", "mujoco.osmesa")):
        raise InputError(f"rendering: no display, and MuJoCo's OpenGL backend is {module.split('.')[1]!r}; set "
                         f"MUJOCO_GL=egl before Python starts (or import wbc before mujoco)")


def scene_objects(scenario: Scenario) -> list[dict[str, Any]]:
    """The scenario's free objects as ``MujocoBackend`` takes them (as ``wbc.run.run_on`` passes them)."""
    return [{**asdict(o.shape), "mass": o.mass} for o in scenario.objects]


def render_model(robot: RobotModel, scenario: Scenario) -> mujoco.MjModel:
    """The run's scene as the simulation builds it (the robot's MJCF, ``add_obstacles``, ``add_objects``), with
    a sky: a vertical gradient behind the scene instead of black."""
    from wbc.backends.mujoco_sim import add_objects, add_obstacles

    spec = mujoco.MjSpec.from_file(str(robot.description.mjcf_path))
    add_obstacles(spec, scenario.obstacles)
    add_objects(spec, scene_objects(scenario))
    sky = spec.add_texture()
    sky.name, sky.type = "wbc_sky", mujoco.mjtTexture.mjTEXTURE_SKYBOX
    sky.builtin = mujoco.mjtBuiltin.mjBUILTIN_GRADIENT
    sky.rgb1, sky.rgb2, sky.width, sky.height = [0.75, 0.82, 0.9], [0.25, 0.3, 0.38], 256, 1536
    return spec.compile()


@dataclass
class RenderStats:
    """What a rendering took: ``frames``, ``render_s`` (scene update, decorations and drawing, s),
    ``total_s`` (with the caption and the encoding), ``render_fps`` = frames / render_s."""

    frames: int
    render_s: float
    total_s: float

    @property
    def render_fps(self) -> float:
        return self.frames / self.render_s if self.render_s > 0 else math.inf


class RunRenderer:
    """Frames of a recorded run: ``frame(tick)`` is an RGB image (height, width, 3) uint8 of the scene at that
    tick with its decorations. ``index`` holds the decorations' geom indices of the last frame
    (``wbc.overlays.draw``), ``scene`` the ``MjvScene`` drawn, ``last`` its ``OverlayFrame``."""

    def __init__(self, record: RunRecord, scenario: Scenario, robot: RobotModel, size: tuple[int, int] = DEFAULT_SIZE,
                 camera: CameraSpec | str | None = None, options: OverlayOptions | None = None,
                 caption: bool = True) -> None:
        ensure_headless_gl()
        if record.t.size == 0:
            raise InputError("rendering: the record has no tick")
        self.record, self.robot, self.caption = record, robot, caption
        self.options = options = options if options is not None else OverlayOptions()
        self.width, self.height = size
        self.model = model = render_model(robot, scenario)
        self.data = mujoco.MjData(model)
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, self.height)
        model.vis.quality.offsamples = MULTISAMPLES
        if not SHADOWS:
            model.vis.quality.shadowsize = 64  # the smallest map, never drawn (the scene flag below)
        if not isinstance(camera, CameraSpec):
            camera = parse_camera(camera, model_cameras(model))
        self.camera_spec = camera
        self.camera = self._camera(camera)
        self._target = self._aim()
        scene = Scene(robot, scenario.obstacles, self_collision=False) if scenario.obstacles else None
        self.overlays = RecordOverlays(record, robot, scene, options)
        self._objects = [(name, int(model.jnt_qposadr[model.joint(name).id])) for name in record.objects
                         if name in {o.name for o in scenario.objects}]
        self.renderer = mujoco.Renderer(model, self.height, self.width, max_geom=MAX_GEOM)
        self.renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = SHADOWS
        self.index: dict[str, int] = {}
        self.last: OverlayFrame | None = None
        self._font = None

    @property
    def scene(self) -> mujoco.MjvScene:
        return self.renderer.scene

    def close(self) -> None:
        self.renderer.close()

    def __enter__(self) -> RunRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _camera(self, spec: CameraSpec) -> mujoco.MjvCamera | str:
        if spec.name is not None:
            return spec.name
        camera = mujoco.MjvCamera()
        camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        camera.distance = spec.distance if spec.distance is not None else DEFAULT_DISTANCE
        camera.azimuth, camera.elevation = spec.azimuth, spec.elevation
        return camera

    def _aim(self) -> np.ndarray:
        """The free camera's target per tick (T, 3): the midpoint of the hands, averaged over ``AIM_WINDOW`` s
        (it follows a driving base without the hands' every motion)."""
        t, hands = self.record.t, [h.position for h in self.record.hands.values()]
        middle = np.nanmean(np.stack(hands), axis=0) if hands else np.full((t.size, 3), np.nan)
        fallback = np.array([0.3, 0.0, 1.0])
        middle[~np.isfinite(middle).all(axis=1)] = np.nan
        out = np.empty_like(middle)
        for i in range(t.size):
            near = middle[np.abs(t - t[i]) <= AIM_WINDOW / 2.0]
            near = near[np.isfinite(near).all(axis=1)]
            out[i] = near.mean(axis=0) if near.size else fallback
        return out

    def tick_at(self, t: float) -> int:
        """The record's tick nearest run time t (s)."""
        t_rec = self.record.t
        i = int(np.clip(np.searchsorted(t_rec, t), 1, t_rec.size - 1)) if t_rec.size > 1 else 0
        return i - 1 if i > 0 and abs(t_rec[i - 1] - t) <= abs(t_rec[i] - t) else i

    def pose(self, tick: int) -> None:
        """The model at the record's tick: the robot's measured q, the objects' recorded poses."""
        model, data = self.model, self.data
        data.qpos[: self.robot.nq] = self.overlays.q[tick]
        for name, adr in self._objects:
            position = self.record.objects[name][tick]
            if np.isfinite(position).all():
                data.qpos[adr: adr + 3] = position
            quat = self.record.object_orientation.get(name)
            if quat is not None and np.isfinite(quat[tick]).all():
                data.qpos[adr + 3: adr + 7] = quat[tick]
        data.qvel[:] = 0.0
        mujoco.mj_forward(model, data)

    def render_scene(self, tick: int) -> np.ndarray:
        """The tick's image without the caption (the renderer's own output)."""
        tick = int(np.clip(tick, 0, self.record.t.size - 1))
        self.pose(tick)
        if isinstance(self.camera, mujoco.MjvCamera):
            self.camera.lookat[:] = self._target[tick]
        self.renderer.update_scene(self.data, camera=self.camera)
        self.last = self.overlays.frame(tick)
        self.index = draw(self.renderer.scene, self.last, self.options)
        return self.renderer.render()

    def frame(self, tick: int) -> np.ndarray:
        """The tick's image with its caption."""
        image = self.render_scene(tick)
        return self.add_caption(image) if self.caption else image

    def caption_lines(self) -> list[str]:
        """The caption of the last frame: run time and stage; S (and S*) per hand with an axis; distance."""
        frame, record = self.last, self.record
        if frame is None:
            return []
        lines = [f"t = {frame.t:5.2f} s   {frame.stage}"]
        for hand in frame.hands:
            if hand.s_index is None:
                continue
            text = f"{hand.side}: S = {hand.s_index:.2f}"
            rec = record.hands[hand.side]
            if rec.t_ceiling.size:
                k = int(np.searchsorted(rec.t_ceiling, frame.t, side="right")) - 1
                if 0 <= k < rec.s_ceiling.size and np.isfinite(rec.s_ceiling[k]):
                    text += f"  (S* = {rec.s_ceiling[k]:.2f})"
            lines.append(text + f"   λ₂/λ₁ = {hand.major.anisotropy:.2f}")
        if frame.distance is not None:
            lines.append(f"closest obstacle {100 * frame.distance.distance:.1f} cm")
        return lines

    def add_caption(self, image: np.ndarray) -> np.ndarray:
        """``image`` with ``caption_lines`` written in its top-left corner (Pillow, matplotlib's DejaVu Sans)."""
        from PIL import Image, ImageDraw, ImageFont

        if self._font is None:
            from matplotlib import font_manager  # DejaVu Sans, shipped with matplotlib: it has λ and subscripts

            size = max(10, self.height // 32)
            self._font = ImageFont.truetype(font_manager.findfont("DejaVu Sans"), size)
        picture = Image.fromarray(image)
        pen = ImageDraw.Draw(picture)
        y = 6
        for line in self.caption_lines():
            pen.text((8, y), line, fill=(255, 255, 255), font=self._font, stroke_width=2, stroke_fill=(0, 0, 0))
            y += int(self.height // 32 * 1.35) + 2
        return np.asarray(picture)


def frame_ticks(renderer: RunRenderer, fps: float) -> list[int]:
    """The ticks of a video at ``fps`` frames per second of run time, from the record's first to its last tick."""
    t = renderer.record.t
    n = math.floor((t[-1] - t[0]) * fps + 1e-9) + 1
    return [renderer.tick_at(t[0] + k / fps) for k in range(n)]


def write_video(renderer: RunRenderer, path: str | Path, fps: float = DEFAULT_FPS,
                progress: Callable[[int, int], None] | None = None) -> RenderStats:
    """Encode the run at ``fps`` frames per second of run time into ``path`` (.mp4, H.264); ``progress(done,
    total)`` after each frame."""
    import imageio_ffmpeg

    ticks = frame_ticks(renderer, fps)
    started = time.perf_counter()
    render_s = 0.0
    writer = imageio_ffmpeg.write_frames(str(path), (renderer.width, renderer.height), fps=fps, codec="libx264",
                                         quality=None, macro_block_size=2, ffmpeg_log_level="error",
                                         output_params=["-crf", "23", "-preset", "veryfast", "-movflags", "+faststart"])
    writer.send(None)
    try:
        for k, tick in enumerate(ticks):
            begun = time.perf_counter()
            image = renderer.render_scene(tick)
            render_s += time.perf_counter() - begun
            if renderer.caption:
                image = renderer.add_caption(image)
            writer.send(np.ascontiguousarray(image))
            if progress is not None:
                progress(k + 1, len(ticks))
    finally:
        writer.close()
    return RenderStats(len(ticks), render_s, time.perf_counter() - started)


def write_still(renderer: RunRenderer, path: str | Path, t: float | None = None) -> int:
    """A PNG of the run at time t (s; default: the middle tick of those where a hand follows a path, else the
    middle of the run) into ``path``; returns the tick drawn."""
    from PIL import Image

    record = renderer.record
    if t is None:
        on_path = np.flatnonzero(np.any([np.isfinite(h.axis).all(axis=1) for h in record.hands.values()], axis=0)) \
            if record.hands else np.zeros(0, dtype=int)
        tick = int(on_path[on_path.size // 2]) if on_path.size else record.t.size // 2
    else:
        tick = renderer.tick_at(t)
    Image.fromarray(renderer.frame(tick)).save(path, optimize=True)
    return tick


def robot_cameras(robot: str | Path) -> list[str]:
    """The camera names of a robot's MJCF (a robots/ name or folder), for checking ``--camera`` before a run."""
    from wbc.robot import RobotDescription

    spec = mujoco.MjSpec.from_file(str(RobotDescription.load(robot).mjcf_path))
    return [camera.name for camera in spec.cameras if camera.name]


@dataclass(frozen=True)
class RenderRequest:
    """What to render from a run: a ``video`` (.mp4) at ``fps``, and/or a ``still`` (.png) at ``still_at`` s
    (None: ``write_still``'s default), seen by ``camera`` at ``size`` (width, height) px; ``force``: the force
    ellipsoids too."""

    video: Path | None = None
    still: Path | None = None
    still_at: float | None = None
    camera: CameraSpec = CameraSpec()
    fps: float = DEFAULT_FPS
    size: tuple[int, int] = DEFAULT_SIZE
    force: bool = False


def render_run(record: RunRecord, scenario: Scenario, robot: RobotModel, request: RenderRequest,
               say: Callable[[str], None] = lambda text: None) -> dict[str, Any]:
    """Render ``request`` from a finished run's record; returns what was written and what it cost: ``video``,
    ``frames``, ``render_fps`` (frames per second of the renderer alone), ``total_s``, ``still``, ``still_tick``."""
    out: dict[str, Any] = {}
    options = OverlayOptions(force=request.force)
    with RunRenderer(record, scenario, robot, request.size, request.camera, options) as renderer:
        if request.video is not None:
            say(f"rendering {request.video} ({request.size[0]}x{request.size[1]}, {request.fps:g} frames/s)")
            stats = write_video(renderer, request.video, request.fps)
            out |= {"video": str(request.video), "frames": stats.frames, "render_fps": stats.render_fps,
                    "total_s": stats.total_s}
        if request.still is not None:
            out |= {"still": str(request.still), "still_tick": write_still(renderer, request.still, request.still_at)}
    return out
