"""Benchmark of hand-path following: plan-then-track against the reactive controller, judged by the static ceiling.

Usage: python tools/bench_paths.py [--random 8] [--only NAME,...] [--backend perfect|mujoco|both] [--workers 2]
                                   [--ceiling-step 0.1] [--json]

Paths (the left hand, the table of scenarios/obstacles/table.toml, self-collision on, the base held, about
0.1 m/s, desired axis = path tangent): ``smooth``, a spline through four points in front of the robot;
``random<k>``, ``wbc.paths.random_path`` with seed k (k = 0 .. --random − 1); ``three_turns``, three
90-degree turns blended by 2 cm arcs. Per path it prints the static ceiling S* (``wbc.ceiling``, every
``--ceiling-step`` s, full joint limits, 2 cm clearance) and, for plan-then-track (``wbc.planner`` then
``wbc.tracking`` in plan mode, from the plan's first configuration) and for the reactive controller (from the
position IK of the path's first sample): S p05 / min / median, its gap to S* p05, the anisotropy median,
tracking p95 and max, the minimum S within 0.15 s of each corner, QP failures (braking ticks) and relaxed
ticks, with the planning and ceiling times. ``--backend mujoco`` runs both on the MuJoCo backend (position
servos with the command's velocity feed-forward, physics, 0.5 s of settling at the start first) instead of the
perfect plant (q ← command.q); ``both`` runs both. ``--json`` prints
{"paths": [{"name", "s_ceiling_p05", "plan": {...}, "reactive": {...}, ...}]}, keys below.
"""

from __future__ import annotations

import argparse
import json
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from wbc.backends.mujoco_sim import MujocoBackend
from wbc.ceiling import static_ceiling
from wbc.controller_config import ObstacleConfig
from wbc.ik import HandProblem
from wbc.obstacles import load_obstacles
from wbc.paths import PathSamples, check_reachable, polyline_path, random_path, spline_path
from wbc.planner import plan_path
from wbc.robot import RobotModel
from wbc.scene import Scene
from wbc.tracking import PathTracker, track

SIDE = "left"
TABLE = Path(__file__).resolve().parent.parent / "scenarios" / "obstacles" / "table.toml"
SETTLE = 0.5  # s the MuJoCo robot holds the path's start before it (the servos sag when switched on)


def make_path(name: str, robot: RobotModel, scene: Scene) -> PathSamples:
    """The bench path called ``name`` (module docstring)."""
    if name == "smooth":
        waypoints = [[0.40, 0.20, 1.00], [0.46, 0.28, 1.06], [0.40, 0.34, 1.12], [0.33, 0.26, 1.08]]
        return spline_path(np.array(waypoints), speed=0.1, name=name)
    if name == "three_turns":
        waypoints = [[0.38, 0.10, 0.95], [0.38, 0.20, 0.95], [0.38, 0.20, 1.05], [0.38, 0.30, 1.05],
                     [0.38, 0.30, 1.15]]
        return polyline_path(np.array(waypoints), blend_radius=0.02, speed=0.1, name=name)
    seed = int(name.removeprefix("random"))
    return random_path(robot, SIDE, seed, scene=scene)[0]


def run_path(name: str, backends: tuple[str, ...], ceiling_step: float) -> dict[str, Any]:
    """Ceiling, plan and both trackers on one path; the JSON entry of the module docstring."""
    robot = RobotModel()
    obstacles = load_obstacles(TABLE)
    scene = Scene(robot, obstacles, self_collision=True)
    path = make_path(name, robot, scene)
    out: dict[str, Any] = {"name": name, "duration_s": path.duration}

    start = time.perf_counter()
    problem = HandProblem(robot, SIDE, robot.q_home, scene=scene, d_min=ObstacleConfig().stop_distance)
    grid = np.unique(np.round(np.arange(0.0, path.duration + 1e-9, ceiling_step) / path.dt).astype(int))
    ceiling = static_ceiling(problem, path.t[grid], path.position[grid], path.axis[grid])
    out["ceiling_time_s"] = time.perf_counter() - start
    out["s_ceiling_p05"] = float(np.percentile(ceiling.s_ceiling, 5))
    if len(path.corners):
        near = np.concatenate([np.flatnonzero(np.abs(path.t[grid] - tc) <= 0.15) for tc in path.corners])
        out["corner_s_ceiling_min"] = float(ceiling.s_ceiling[near].min()) if near.size else None

    plan = plan_path(robot, SIDE, path, robot.q_home, scene)
    out["planning_time_s"] = plan.planning_time_s
    out["plan_info"] = plan.info
    reactive_start = check_reachable(path, robot, SIDE, stride=path.t.size, scene=scene).q[0]
    for backend_name in backends:
        for mode, start_q in (("plan", plan.q[0]), ("reactive", reactive_start)):
            tracker = PathTracker(robot, SIDE, path, plan if mode == "plan" else None, q_start=start_q, scene=scene)
            if backend_name == "perfect":
                record = track(tracker)
            else:
                with MujocoBackend(robot, obstacles, velocity_feedforward=True) as backend:
                    backend.place(start_q)
                    backend.enable()
                    record = track(tracker, backend, settle=SETTLE)
            metrics = record.metrics(path.corners)
            metrics["s_gap_p05"] = out["s_ceiling_p05"] - metrics["s_index_p05"]
            out[mode if backend_name == "perfect" else f"{mode}_{backend_name}"] = metrics
    return out


def _row(name: str, entry: dict[str, Any], key: str) -> str:
    m = entry.get(key)
    if m is None:
        return ""
    corner = "" if m["corner_s_min"] is None else f" corner {m['corner_s_min']:.2f}"
    return (f"  {key:<18} S p05 {m['s_index_p05']:.2f} min {m['s_index_min']:.2f} med {m['s_index_median']:.2f} "
            f"gap {m['s_gap_p05']:+.2f} aniso {m['anisotropy_median']:.2f} track p95 "
            f"{1e3 * m['tracking_p95_m']:.1f} max {1e3 * m['tracking_max_m']:.1f} mm{corner} "
            f"fail {m['qp_failures']} relaxed {m['relaxed_ticks']}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--random", type=int, default=8, help="number of random paths (seeds 0..N-1)")
    parser.add_argument("--only", default=None, help="comma-separated path names to run")
    parser.add_argument("--backend", choices=("perfect", "mujoco", "both"), default="perfect")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--ceiling-step", type=float, default=0.1, help="s between ceiling samples")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    names = ["smooth", *[f"random{k}" for k in range(args.random)], "three_turns"]
    if args.only:
        names = [n for n in args.only.split(",") if n]
    backends = ("perfect", "mujoco") if args.backend == "both" else (args.backend,)
    with ProcessPoolExecutor(args.workers) as pool:
        entries = list(pool.map(run_path, names, [backends] * len(names), [args.ceiling_step] * len(names)))
    if args.json:
        print(json.dumps({"paths": entries}, indent=1))
        return
    for entry in entries:
        corner = entry.get("corner_s_ceiling_min")
        print(f"{entry['name']:<12} {entry['duration_s']:.1f} s  S* p05 {entry['s_ceiling_p05']:.2f}"
              + ("" if corner is None else f" (corners {corner:.2f})")
              + f"  planning {entry['planning_time_s']:.1f} s, ceiling {entry['ceiling_time_s']:.1f} s")
        for key in ("plan", "reactive", "plan_mujoco", "reactive_mujoco"):
            row = _row(entry["name"], entry, key)
            if row:
                print(row)


if __name__ == "__main__":
    main()
