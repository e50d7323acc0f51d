"""Two runs of one short scenario for the rendering and report tests (``tests/test_video.py``,
``tests/test_report.py``): ``plain`` without and ``video`` with ``--video`` (and its plots), each made once per
test session (whichever test module asks first) through ``wbc run``."""

from __future__ import annotations

from pathlib import Path

from wbc.cli import main

# A reactive reach of the left hand past a ball 5 cm from its path (the distance line shows): 1.2 s, ~120 ticks.
TINY = """
name = "tiny_reach"
description = "the left hand past a ball, for the rendering tests"
mode = "reactive"

[[scene.obstacles]]
name = "ball"
shape = "sphere"
pos = [0.50, 0.24, 0.98]
size = [0.03]

[[phases]]
name = "reach"
settle = 0.2

[phases.left]
waypoints = [[0.412, 0.196, 1.006], [0.44, 0.25, 1.06]]
speed = 0.1
"""
VIDEO_SIZE = "320x240"
VIDEO_FPS = 10
_made: dict[str, dict[str, Path]] = {}


def tiny_runs(tmp_path_factory) -> dict[str, Path]:
    """{'scenario': the file, 'plain': its run folder, 'video': the run folder with video.mp4 and the plots}."""
    key = str(tmp_path_factory.getbasetemp())
    if key not in _made:
        root = tmp_path_factory.mktemp("see")
        scenario = root / "tiny_reach.toml"
        scenario.write_text(TINY)
        plain, video = root / "plain", root / "video"
        assert main(["run", str(scenario), "--no-plots", "--json", "--out", str(plain)]) == 0
        assert main(["run", str(scenario), "--json", "--out", str(video), "--video", "--fps", str(VIDEO_FPS),
                     "--size", VIDEO_SIZE, "--camera", "iso"]) == 0
        _made[key] = {"scenario": scenario, "plain": plain, "video": video}
    return _made[key]
