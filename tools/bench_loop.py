"""Benchmark of the real-time loop: achieved rate, tick latency and jitter percentiles, deadline misses.

Cases (each runs a smooth joint trajectory with the wheels turning, tick log on):

* ``sim``: MuJoCo backend paced to real time at 500 Hz;
* ``sim-fast``: MuJoCo backend as fast as possible (rate = simulated ticks per wall second);
* ``bus``: Dynamixel backend at 100 Hz over a pty to ``wbc.backends.emulator`` running in its own process
  (first-order servo plant, wall clock), through dynamixel-sdk.

Usage: ``python tools/bench_loop.py [--seconds 5] [--cases sim sim-fast bus] [--json out/bench.json]``.
Latency: wake-up to command sent; jitter: wake-up minus the scheduled time (ms).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from dataclasses import asdict
from pathlib import Path

import numpy as np

from wbc.backends import make_backend
from wbc.backends.backend import Backend
from wbc.loop import LoopConfig, run_loop
from wbc.state import Command, RobotState


class SineController:
    """q = home + 0.3 sin(2π·0.5 t) on every revolute joint, inside the backend's limits; wheels at 2, 3 rad/s."""

    def __init__(self, backend: Backend) -> None:
        self.nq = backend.nq
        self.joints = backend.joint_index
        self.lo = backend.q_min[self.joints] + 0.05
        self.hi = backend.q_max[self.joints] - 0.05
        self.home = backend.robot.q_home[self.joints]

    def tick(self, state: RobotState) -> Command:
        q = np.zeros(self.nq)
        q[self.joints] = np.clip(self.home + 0.3 * np.sin(np.pi * state.t), self.lo, self.hi)
        return Command(t=state.t, q=q, dq=np.zeros(self.nq), wheel_speeds=np.array([2.0, 3.0]))


def bench(case: str, seconds: float, log_dir: Path) -> dict[str, object]:
    emulator = None
    if case == "bus":
        emulator = subprocess.Popen([sys.executable, "-m", "wbc.backends.emulator", "--plant", "first_order"],
                                    stdout=subprocess.PIPE, text=True)
        backend = make_backend("dynamixel", port=emulator.stdout.readline().strip())
        config = LoopConfig(rate_hz=100.0, duration=seconds, realtime=True, log_path=log_dir / "bus.mcap")
    else:
        backend = make_backend("mujoco")
        config = LoopConfig(rate_hz=500.0, duration=seconds, realtime=case == "sim",
                            log_path=log_dir / f"{case}.mcap")
    try:
        with backend:
            result = run_loop(backend, SineController(backend), config)
    finally:
        if emulator is not None:
            emulator.terminate()
            emulator.wait(timeout=5)
    return {"case": case, "rate_hz": config.rate_hz, "realtime": config.realtime, "reason": result.reason,
            **asdict(result.stats)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=5.0, help="loop time per case (s)")
    parser.add_argument("--cases", nargs="+", default=["sim", "sim-fast", "bus"], choices=["sim", "sim-fast", "bus"])
    parser.add_argument("--json", type=Path, default=None, help="write the results to this file")
    args = parser.parse_args(argv)
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for case in args.cases:
            r = bench(case, args.seconds, Path(tmp))
            results.append(r)
            lat, jit = r["latency_ms"], r["jitter_ms"]
            print(f"{case:9s} target {r['rate_hz']:5.0f} Hz  achieved {r['achieved_rate_hz']:8.1f} Hz  "
                  f"ticks {r['ticks']:6d}  latency ms p50 {lat['p50']:.3f} p95 {lat['p95']:.3f} "
                  f"p99 {lat['p99']:.3f} max {lat['max']:.3f}  jitter ms p50 {jit['p50']:.3f} "
                  f"p99 {jit['p99']:.3f}  misses {r['deadline_misses']}  comm errors {r['comm_errors']}")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
