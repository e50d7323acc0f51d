"""A host for the kill test: runs the loop at 100 Hz on the Dynamixel backend until it is killed.

``python -m tests.backends.host_process PORT LOG`` prints ``moving`` once the wheels have been commanded for
0.3 s, then runs on (duration None) until a signal ends the process.
"""

from __future__ import annotations

import sys

from tests.backends.trajectory import TrajectoryController
from wbc.backends.dynamixel import DynamixelBackend
from wbc.loop import LoopConfig, run_loop
from wbc.robot import RobotModel


def main(port: str, log_path: str) -> None:
    robot = RobotModel("humanoid15")
    backend = DynamixelBackend(robot, port=port)  # the shipped hardware.toml: 100 ms bus watchdog

    def announce(k: int, state: object) -> None:
        if k == 30:
            print("moving", flush=True)

    with backend:
        run_loop(backend, TrajectoryController(backend, hook=announce),
                 LoopConfig(rate_hz=100.0, duration=None, realtime=True, log_path=log_path))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
