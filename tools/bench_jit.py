"""Cost of the compiled layer (numba, issue 12): the first controller tick after import, with a cold kernel
cache (every kernel compiled) and with a warm one (kernels loaded from the cache), each in a fresh process.

Usage: python tools/bench_jit.py [--json]

Each run imports wbc, builds the cup-pick-like controller of ``wbc run cup_pick`` (both hands' tasks, joint
limits with the Chan–Dubey metric, the table and self-collision) and times its first tick; the cold run
first deletes numba's cache files of the package (``wbc/**/__pycache__/*.nbi|*.nbc``); a third run with
``NUMBA_DISABLE_JIT=1`` (the kernels as plain Python) is the baseline without the compiled layer. Timing only.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent / "wbc"

FIRST_TICK = """
import json
import time
start = time.perf_counter()
import numpy as np
from wbc.controller import Controller
from wbc.controller_config import ControllerConfig, standard_constraints
from wbc.obstacles import load_obstacles
from wbc.scene import Scene
from wbc.robot import RobotModel
from wbc.state import RobotState
from wbc.tasks import DampingTask, EllipsoidAlignmentTask, FrameTask, PostureTask
imported = time.perf_counter()
robot = RobotModel()
scene = Scene(robot, load_obstacles("scenarios/obstacles/table.toml"), self_collision=True)
tasks = [FrameTask(robot, robot.hand_frame(s), 1e3, 0.0, mode="position", gain=0.1) for s in ("left", "right")]
for task in tasks:
    task.set_target_from_configuration(robot)
align = EllipsoidAlignmentTask(robot, "left")
align.set_direction(np.array([0.0, 1.0, 0.0]))
tasks += [align, PostureTask(robot, 1e-3, robot.q_home), DampingTask(robot, 0.3)]
controller = Controller(robot, tasks, standard_constraints(robot, ControllerConfig(), scene))
built = time.perf_counter()
controller.tick(RobotState(t=0.0, q=robot.q_home.copy(), dq=np.zeros(robot.nv)))
ticked = time.perf_counter()
print(json.dumps({"import_s": imported - start, "build_s": built - imported, "first_tick_s": ticked - built,
                  "total_s": ticked - start}))
"""


def run_once(jit: bool = True) -> dict[str, float]:
    env = dict(os.environ, **({} if jit else {"NUMBA_DISABLE_JIT": "1"}))
    out = subprocess.run([sys.executable, "-c", FIRST_TICK], capture_output=True, text=True, check=True,
                         cwd=PACKAGE.parent, env=env)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    removed = 0
    for pattern in ("*.nbi", "*.nbc"):
        for file in PACKAGE.rglob(f"__pycache__/{pattern}"):
            file.unlink()
            removed += 1
    cold = run_once()
    warm = run_once()
    plain = run_once(jit=False)
    result = {"cache_files_removed": removed, "cold": cold, "warm": warm, "no_jit": plain}
    if args.json:
        print(json.dumps(result))
        return
    for name, r in (("cold cache", cold), ("warm cache", warm), ("NUMBA_DISABLE_JIT", plain)):
        print(f"{name}: import {r['import_s']:.2f} s, build {r['build_s']:.2f} s, first tick {r['first_tick_s']:.2f} s "
              f"(total {r['total_s']:.2f} s)")


if __name__ == "__main__":
    main()
