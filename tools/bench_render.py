"""Frames per second of the offscreen renderer (``wbc.video``) on a run folder's record.

For each frame size: ``render`` is the renderer's own cost per frame (the model posed at the tick, the scene
updated, the decorations computed and added, the frame drawn and read back: ``RunRenderer.render_scene``);
``video`` adds the caption and the H.264 encoding of a whole video at 30 frames/s (``write_video``). The first
frame (context and shader set-up) is left out of ``render``.

Usage: ``python tools/bench_render.py RUN_DIR [--sizes 640x480 480x360] [--frames 120] [--force] [--json FILE]``
(make RUN_DIR with ``wbc run NAME --out RUN_DIR``).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import wbc  # noqa: F401  (before mujoco: headless EGL by default)
from wbc.overlays import OverlayOptions
from wbc.record import load_record
from wbc.robot import RobotModel
from wbc.scenario import load_scenario
from wbc.video import RunRenderer, frame_ticks, parse_size, write_video


def bench(folder: Path, size: tuple[int, int], frames: int, force: bool) -> dict[str, float]:
    record = load_record(folder / "record.npz")
    scenario = load_scenario(folder / "scenario.json")
    robot = RobotModel(scenario.robot)
    with RunRenderer(record, scenario, robot, size, options=OverlayOptions(force=force)) as renderer:
        ticks = frame_ticks(renderer, 30.0)
        ticks = [ticks[round(i * (len(ticks) - 1) / max(frames - 1, 1))] for i in range(frames)]
        renderer.render_scene(ticks[0])
        started = time.perf_counter()
        for tick in ticks[1:]:
            renderer.render_scene(tick)
        render_s = time.perf_counter() - started
        with tempfile.TemporaryDirectory() as scratch:
            stats = write_video(renderer, Path(scratch) / "bench.mp4", 30.0)
    return {"width": size[0], "height": size[1], "frames": len(ticks) - 1,
            "render_fps": (len(ticks) - 1) / render_s, "video_frames": stats.frames,
            "video_fps": stats.frames / stats.total_s}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--sizes", nargs="+", default=["640x480", "480x360"])
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument("--force", action="store_true", help="draw the force ellipsoids too")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    rows = [bench(args.run_dir, parse_size(s), args.frames, args.force) for s in args.sizes]
    for row in rows:
        print(f"{row['width']}x{row['height']}: renderer {row['render_fps']:.1f} frames/s over {row['frames']} "
              f"frames; whole video (caption, H.264) {row['video_fps']:.1f} frames/s over {row['video_frames']}")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main()
