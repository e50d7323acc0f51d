"""The ``wbc`` command line. ``wbc analyze`` is a contract other tools rely on: keep its JSON keys stable.
``wbc plan`` plans a hand path (``wbc.planner``) and writes the plan file. ``wbc run`` runs a scenario
(``wbc.scenario``, ``wbc.run``) on MuJoCo or the servo bus; ``wbc scenarios`` lists the shipped ones;
``wbc compare`` prints runs' metrics side by side; ``wbc tune`` runs an Optuna study of the controller's
parameters on a scenario (``wbc.tune``); ``wbc render`` draws a run's video or still (``wbc.video``) and
``wbc report`` makes one HTML page of runs (``wbc.report``)."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from wbc.analysis.extended import OBSTACLE_MODES, conventional_and_proposed
from wbc.analysis.penalties import PenaltyParameters
from wbc.backends import BACKENDS
from wbc.configuration_report import CHAINS, analyze_configuration, chain_jacobian
from wbc.errors import InputError, WbcError
from wbc.fields import dataclass_from_mapping, number, parse_json, read_toml, shown
from wbc.obstacles import load_obstacles
from wbc.paths import check_clearance, check_reachable, load_path
from wbc.planner import Plan, PlannerConfig, plan_path
from wbc.robot import Chain, RobotModel
from wbc.run import run_on
from wbc.scenario import Scenario, find_scenario, load_scenario, shipped_scenarios, with_overrides
from wbc.scene import Scene

# Distance cutoff of the analysis, metres: far larger than the controller's, so the nearest obstacle is
# reported even when it is too far to weigh (the analysis is not time-critical).
ANALYSIS_CUTOFF = 2.0


def _parse_q(text: str) -> dict[str, float]:
    values = parse_json(text, "--q", InputError)
    if not isinstance(values, dict):
        raise InputError(f"--q: expected a JSON object of joint name to radians, got {shown(text)}")
    return values


def _table(report: dict[str, Any]) -> str:
    def vec(v: Sequence[float | None]) -> str:
        return "[" + ", ".join("inf" if x is None else f"{x:.4f}" for x in v) + "]"

    lines = [
        f"robot {report['robot']}, chain {report['chain']} ({report['span']}: {len(report['chain_joints'])} joints)",
        f"  hand position ({report['hand_frame']})    {vec(report['hand_position'])} m",
        f"  manipulability (6-D)       {report['manipulability']:.6g}",
        f"  manipulability (transl.)   {report['manipulability_translational']:.6g}",
        f"  inverse condition number   {report['inverse_condition_number']:.4f}",
        f"  velocity ellipsoid axes    {vec(report['ellipsoid_axes'])} m/s",
        f"  force ellipsoid axes       {vec(report['force_ellipsoid_axes'])} N",
        "  ellipsoid directions (columns)",
    ]
    lines += ["    " + vec(row) for row in report["ellipsoid_directions"]]
    if "extended_manipulability" in report:
        lines += [
            f"  extended manipulability    {report['extended_manipulability']:.6g} (6-D), "
            f"{report['extended_manipulability_translational']:.6g} (transl.)",
            f"  extended inverse cond.     {report['extended_inverse_condition_number']:.4f} (6-D), "
            f"{report['extended_inverse_condition_number_translational']:.4f} (transl.)",
            f"  joint-limit factor P_JL    {report['joint_limit_penalty']['global']:.6g}",
        ]
        nearest = report.get("min_obstacle_distance")
        if nearest:
            lines.append(f"  nearest obstacle           {nearest['distance']:.4f} m ({' / '.join(nearest['geoms'])})")
        obstacle = report.get("obstacle_penalty", {}).get("per_joint", {})
        lines.append(f"  {'joint':<24}{'w-':>9}{'w+':>9}{'o-':>9}{'o+':>9}")
        for joint, w in report["joint_limit_penalty"]["per_joint"].items():
            o = obstacle.get(joint, {"o_minus": 1.0, "o_plus": 1.0})
            lines.append(f"  {joint:<24}{w['w_minus']:>9.3f}{w['w_plus']:>9.3f}{o['o_minus']:>9.3f}{o['o_plus']:>9.3f}")
    if report["joints_outside_limits"]:
        lines.append(f"  WARNING: outside joint limits: {', '.join(report['joints_outside_limits'])}")
    return "\n".join(lines)


def _analyze(args: argparse.Namespace) -> int:
    robot = RobotModel(args.robot)
    q = robot.q_home.copy() if args.q is None else robot.q_from_dict(_parse_q(args.q))
    report = analyze_configuration(robot, q, args.chain, args.span)
    report.update(_penalty_report(robot, q, args))
    print(json.dumps(report, indent=None if args.compact else 2) if args.json else _table(report))
    return 0


def _penalty_report(robot: RobotModel, q: np.ndarray, args: argparse.Namespace) -> dict[str, Any]:
    """Extended measures and penalties of the analysed chain (paper section 4, method.md 3-6).

    Pairs: every robot geom against every obstacle of ``--obstacles``, plus the self-collision pairs with
    ``--self-collision``; only pairs whose distance the chain's joints change enter the penalty.
    """
    params = PenaltyParameters(k=args.k, rho=args.rho, alpha=args.alpha, beta=args.beta, d_min=args.d_min,
                               kappa_rot=args.kappa_rot)
    scene = Scene(robot, load_obstacles(args.obstacles) if args.obstacles else (), cutoff=ANALYSIS_CUTOFF,
                  self_collision=args.self_collision)
    query = scene.query(q)
    J, cols = chain_jacobian(robot, args.chain, args.span)
    pairs = query.active[np.isin(query.active, np.concatenate([scene.obstacle_pairs, scene.self_pairs]))]
    pairs = pairs[np.any(query.jacobian[np.ix_(pairs, cols)] != 0.0, axis=1)]
    out = conventional_and_proposed(J, q[cols], robot.limits.q_min[cols], robot.limits.q_max[cols],
                                    query.distance[pairs], query.jacobian[np.ix_(pairs, cols)], params,
                                    obstacle_mode=args.obstacle_mode, normals=query.normal[pairs])
    names = [robot.joint_names[i] for i in cols]
    nearest = query.nearest(scene.obstacle_pairs)
    return {
        "extended_manipulability": out["proposed"]["manipulability"],
        "extended_manipulability_translational": out["proposed_translational"]["manipulability"],
        "extended_inverse_condition_number": out["proposed"]["inverse_condition_number"],
        "extended_inverse_condition_number_translational": out["proposed_translational"]["inverse_condition_number"],
        "joint_limit_penalty": {
            "global": out["joint_limit_factor"], "k": params.k, "normalize": params.normalize,
            "per_joint": {n: {"w_minus": a, "w_plus": b} for n, a, b in zip(names, out["w_minus"], out["w_plus"],
                                                                           strict=True)},
        },
        "obstacle_penalty": {
            "average": out["obstacle_average"], "in_collision": out["in_collision"], "pairs": int(pairs.size),
            "mode": args.obstacle_mode, "rho": params.rho, "alpha": params.alpha, "beta": params.beta,
            "d_min": params.d_min,
            "per_joint": {n: {"o_minus": a, "o_plus": b} for n, a, b in zip(names, out["o_minus"], out["o_plus"],
                                                                           strict=True)},
        },
        "min_obstacle_distance": None if nearest is None else {
            "distance": float(query.distance[nearest]), "geoms": list(scene.pairs[nearest]),
            "witness_points": [query.witness_a[nearest].tolist(), query.witness_b[nearest].tolist()],
        },
    }


def load_planner_config(path: str | Path) -> PlannerConfig:
    """``PlannerConfig`` from a TOML file whose top level holds its fields; ``ConfigError`` naming the file
    and the field."""
    path = Path(path)
    return dataclass_from_mapping(PlannerConfig, read_toml(path), str(path))


def plan_summary(plan: Plan, out: str) -> dict[str, Any]:
    """The numbers ``wbc plan`` prints: S over the samples, S* over the knots, the hand's largest distance
    from the path (mm) and the plan's velocity and acceleration ratios (``plan.info``)."""
    deviation = np.linalg.norm(plan.hand_position - plan.path_position, axis=1)
    return {"plan_file": out, "side": plan.side, "samples": int(plan.t.size), "duration_s": float(plan.t[-1]),
            "knots": plan.info["knots"], "planning_time_s": plan.planning_time_s,
            "s_p05": float(np.percentile(plan.s_index, 5)), "s_min": float(plan.s_index.min()),
            "s_median": float(np.median(plan.s_index)), "s_ceiling_p05": float(np.percentile(plan.s_ceiling, 5)),
            "max_deviation_mm": 1e3 * float(deviation.max()),
            "max_velocity_ratio": plan.info["max_velocity_ratio"],
            "max_acceleration_ratio": plan.info["max_acceleration_ratio"],
            "over_budget_steps": plan.info["over_budget_steps"]}


def _plan(args: argparse.Namespace) -> int:
    if args.hand not in ("left", "right"):
        raise InputError(f"--hand = {shown(args.hand)}: expected 'left' or 'right'")
    if not Path(args.out).parent.is_dir():
        raise InputError(f"--out {args.out}: cannot write: no directory {str(Path(args.out).parent)!r}")
    robot = RobotModel(args.robot)
    path = load_path(args.path_file)
    obstacles = load_obstacles(args.obstacles) if args.obstacles else []
    config = load_planner_config(args.config) if args.config else PlannerConfig()
    scene = Scene(robot, obstacles, self_collision=args.self_collision) if obstacles or args.self_collision \
        else None
    where = f"{args.path_file}: "
    try:
        if obstacles:
            check_clearance(path, obstacles, config.clearance)
        check_reachable(path, robot, args.hand, robot.q_home, scene=scene, d_min=config.clearance)
        plan = plan_path(robot, args.hand, path, robot.q_home, scene, config)
    except InputError as exc:
        raise InputError(where + str(exc)) from None
    try:
        plan.save(args.out)
    except OSError as exc:
        raise InputError(f"--out {args.out}: cannot write: {exc.strerror or exc}") from None
    summary = plan_summary(plan, args.out)
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"plan of the {plan.side} hand along {args.path_file} -> {args.out}\n"
              f"  {summary['samples']} samples over {summary['duration_s']:.2f} s, {summary['knots']} knots, "
              f"planned in {summary['planning_time_s']:.1f} s\n"
              f"  S p05 {summary['s_p05']:.3f}, min {summary['s_min']:.3f}, median {summary['s_median']:.3f}; "
              f"S* p05 {summary['s_ceiling_p05']:.3f}\n"
              f"  hand off the path by at most {summary['max_deviation_mm']:.3f} mm\n"
              f"  velocity ratio {summary['max_velocity_ratio']:.2f}, acceleration ratio "
              f"{summary['max_acceleration_ratio']:.2f} (of the limits)")
    return 0


def _scenario_for(args: argparse.Namespace) -> Scenario:
    """The scenario of ``wbc run``, with its --mode, --params and --seed applied."""
    scenario = load_scenario(find_scenario(args.scenario))
    if args.params:
        scenario = with_overrides(scenario, read_toml(Path(args.params)), args.params)
    if args.seed is not None:
        scenario = with_overrides(scenario, {}, "--seed", seed=args.seed)
    if args.mode:
        scenario = scenario.with_mode(args.mode)
    return scenario


def _run(args: argparse.Namespace) -> int:
    if args.params and not Path(args.params).is_file():
        raise InputError(f"--params {args.params}: no such file")
    scenario = _scenario_for(args)
    if args.duration is not None:
        scenario = scenario.shortened(number(args.duration, "--duration", above=0, at_most=1, error=InputError))
    if args.backend == "dynamixel" and not (args.port or args.emulate):
        raise InputError("--backend dynamixel: needs --port DEV (the servo bus) or --emulate")
    if args.backend == "mujoco" and (args.port or args.emulate):
        raise InputError("--port and --emulate: only with --backend dynamixel")
    out = Path(args.out) if args.out else Path("runs") / f"{scenario.name}-{scenario.mode}-{args.backend}"
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: exists and is not a directory")
    say = (lambda text: None) if args.json else (lambda text: print(text, file=sys.stderr))
    options = {"params": args.params, "duration": args.duration}
    render = _render_request(args, scenario.robot, out / "video.mp4")
    if render.video is not None:
        options["video"] = str(render.video)
    try:
        output = run_on(scenario, args.backend, out, port=args.port, emulate=args.emulate, viewer=args.viewer,
                        realtime=args.realtime, plots=not args.no_plots, say=say, options=options,
                        overlays=_overlay_options(render))
    except OSError as exc:
        raise InputError(f"--out {out}: cannot write: {exc.strerror or exc}") from None
    if render.video is not None:
        _render(output.record, scenario, render, say)
    metrics = output.metrics
    if args.json:
        print(json.dumps(metrics, default=str))
    else:
        print(summary_table({str(out): metrics}))
        print(f"wrote {len(output.files)} files to {out}")
    if output.result.reason != "completed":
        print(f"wbc: the run ended {output.result.reason!r}: {output.result.message} (the files in {out} hold "
              f"what was recorded up to then)", file=sys.stderr)
        return 1
    return 0


def _add_render_options(parser: argparse.ArgumentParser) -> None:
    """The rendering options of ``wbc run`` and ``wbc render`` (``wbc.video``)."""
    group = parser.add_argument_group("rendering (wbc.video: offscreen MuJoCo, headless EGL)")
    group.add_argument("--camera", metavar="NAME|AZ,EL,DIST", help="a preset (iso, front, left, right, top; "
                       "default iso), a camera of the model, or azimuth,elevation,distance (deg, deg, m) of a camera "
                       "aimed at the hands")
    group.add_argument("--fps", type=float, metavar="N", help="video frames per second of run time (default 30)")
    group.add_argument("--size", metavar="WxH", help="frame size in pixels (default 640x480)")
    group.add_argument("--force-ellipsoid", action="store_true", help="draw the force ellipsoids too")


def _render_request(args: argparse.Namespace, robot: str | Path, default_video: Path) -> Any:
    """The checked ``wbc.video.RenderRequest`` of the rendering options (``InputError`` naming the option and
    the value), before anything runs or is written. ``--video`` without a file: ``default_video``."""
    from wbc import video

    target = getattr(args, "video", None)
    still = getattr(args, "still", None)
    if target is None and still is None:
        for flag, value in (("--camera", args.camera), ("--fps", args.fps), ("--size", args.size)):
            if value is not None:
                raise InputError(f"{flag} {value}: only with --video")
        return video.RenderRequest(force=args.force_ellipsoid)
    path = None
    if target is not None:
        path = default_video if target == "" else video.check_output(target, (".mp4",), "--video")
    if still is not None:
        still = video.check_output(still, (".png",), "--still")
    at = getattr(args, "at", None)
    if at is not None:
        at = number(at, "--at", finite=True, error=InputError)
    video.ensure_headless_gl()
    return video.RenderRequest(path, still, at, video.parse_camera(args.camera, video.robot_cameras(robot)),
                               video.parse_fps(args.fps), video.parse_size(args.size), args.force_ellipsoid)


def _overlay_options(request: Any) -> Any:
    from wbc.overlays import OverlayOptions

    return OverlayOptions(force=request.force)


def _render(record: Any, scenario: Scenario, request: Any, say: Any) -> dict[str, Any]:
    from wbc.video import render_run

    try:
        done = render_run(record, scenario, RobotModel(scenario.robot), request, say)
    except OSError as exc:
        target = f"--video {request.video}" if request.video is not None else f"--still {request.still}"
        raise InputError(f"{target}: cannot write: {exc.strerror or exc}") from None
    if "video" in done:
        say(f"wrote {done['video']}: {done['frames']} frames, renderer {done['render_fps']:.1f} frames/s, "
            f"{done['total_s']:.1f} s with encoding")
    if "still" in done:
        say(f"wrote {done['still']} (tick {done['still_tick']})")
    return done


def _render_command(args: argparse.Namespace) -> int:
    """``wbc render DIR``: a video and/or a still of a finished run, from its record.npz and scenario.json."""
    from wbc.record import load_record

    folder = Path(args.dir)
    for name in ("record.npz", "scenario.json"):
        if not (folder / name).is_file():
            raise InputError(f"{args.dir}: no {name} (not a wbc run folder)")
    if args.video is None and args.still is None:
        args.video = ""
    scenario = load_scenario(folder / "scenario.json")
    request = _render_request(args, scenario.robot, folder / "video.mp4")
    say = (lambda text: None) if args.json else (lambda text: print(text, file=sys.stderr))
    done = _render(load_record(folder / "record.npz"), scenario, request, say)
    if args.json:
        print(json.dumps(done))
    return 0


def _report_command(args: argparse.Namespace) -> int:
    """``wbc report DIR...``: one self-contained HTML page of the runs (``wbc.report``)."""
    from wbc.report import write_report
    from wbc.video import check_output

    for directory in args.dirs:
        if not (Path(directory) / "metrics.json").is_file():
            raise InputError(f"{directory}: no metrics.json (not a wbc run folder)")
    out = Path(args.out) if args.out else (Path(args.dirs[0]) / "report.html" if len(args.dirs) == 1
                                           else Path("report.html"))
    out = check_output(out, (".html", ".htm"), "--out")
    try:
        size = write_report(args.dirs, out, title=args.title)
    except OSError as exc:
        raise InputError(f"--out {out}: cannot write: {exc.strerror or exc}") from None
    print(f"wrote {out} ({size / 1e6:.1f} MB, {len(args.dirs)} run{'s' if len(args.dirs) > 1 else ''})")
    return 0


def _add_see_commands(commands: Any) -> None:
    """``wbc render`` and ``wbc report``."""
    render = commands.add_parser("render", help="render a video and/or a still of a finished run")
    render.add_argument("dir", metavar="DIR", help="a run folder (holding record.npz and scenario.json)")
    render.add_argument("--video", nargs="?", const="", metavar="FILE.mp4", help="the video (default "
                                                                                 "DIR/video.mp4)")
    render.add_argument("--still", metavar="FILE.png", help="a still image")
    render.add_argument("--at", type=float, metavar="T", help="the still's run time in s (default: the middle "
                                                              "of the path phases)")
    _add_render_options(render)
    render.add_argument("--json", action="store_true", help="print what was written as one JSON object")
    render.set_defaults(run=_render_command)
    report = commands.add_parser("report", help="one self-contained HTML page of run folders")
    report.add_argument("dirs", nargs="+", metavar="DIR", help="run folders (holding metrics.json)")
    report.add_argument("--out", metavar="FILE.html", help="the page (default DIR/report.html for one run, "
                                                           "report.html for several)")
    report.add_argument("--title", help="the page's title")
    report.set_defaults(run=_report_command)


SUMMARY_KEYS = ("mode", "backend", "ticks", "s_index_p05", "s_ceiling_p05", "s_gap_p05", "s_index_median",
                "anisotropy_median", "corner_s_min", "p95_tracking_error_m", "max_tracking_error_m",
                "min_obstacle_distance_m", "min_self_distance_m", "joint_limit_violations", "collisions",
                "qp_failures", "manipulability_conventional_mean", "manipulability_proposed_mean",
                "tick_time_us_median", "tick_time_us_p99", "deadline_misses", "base_lateral_velocity_max",
                "relative_pose_drift_m", "cup_lift_m", "commanded_lift_m")


def summary_table(runs: dict[str, dict[str, Any]]) -> str:
    """Runs' metrics side by side: one column per run, one row per key of ``SUMMARY_KEYS`` any run has."""
    names = list(runs)
    keys = [k for k in SUMMARY_KEYS if any(k in m for m in runs.values())]

    def cell(value: Any) -> str:
        if value is None:
            return "-"
        if isinstance(value, float):
            return f"{value:.4g}"
        return str(value)

    width = max(len(k) for k in keys) if keys else 10
    columns = [max(len(n), 10) for n in names]
    lines = [" " * width + "  " + "  ".join(n.rjust(c) for n, c in zip(names, columns, strict=True))]
    for key in keys:
        lines.append(key.ljust(width) + "  " + "  ".join(cell(runs[n].get(key)).rjust(c)
                                                         for n, c in zip(names, columns, strict=True)))
    return "\n".join(lines)


def _scenarios(args: argparse.Namespace) -> int:
    for name, path in shipped_scenarios().items():
        try:
            description = load_scenario(path).description
        except WbcError as exc:  # a broken shipped file is listed with its error, not hidden
            description = f"(cannot be read: {exc})"
        print(f"{name:<16} {description}")
    return 0


def _compare(args: argparse.Namespace) -> int:
    runs = {}
    for directory in args.dirs:
        file = Path(directory) / "metrics.json"
        if not file.is_file():
            raise InputError(f"{directory}: no metrics.json (not a wbc run folder)")
        runs[directory] = parse_json(file.read_text(), str(file))
    print(json.dumps(runs, default=str) if args.json else summary_table(runs))
    return 0


def _tune(args: argparse.Namespace) -> int:
    from wbc.tune.study import TuneOptions, tune  # optuna only for wbc tune

    options = TuneOptions(
        scenario=args.scenario, out=args.out or str(Path("runs") / f"tune-{Path(args.scenario).stem}"),
        trials=args.trials, workers=args.workers, storage=args.storage, study=args.study, space=args.space,
        sampler=args.sampler, objective=args.objective, robust=args.robust, quantile=args.quantile,
        timeout=args.timeout, seed=args.seed, duration=args.duration, mode=args.mode, prune=args.prune,
        prune_duration=args.prune_duration, holdout=args.holdout, validate=args.validate,
        trial_timeout=args.trial_timeout, heartbeat=args.heartbeat)
    return tune(options, say=lambda text: print(text, file=sys.stderr) if args.quiet else print(text))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="wbc", description=__doc__)
    commands = parser.add_subparsers(dest="command", required=True)
    analyze = commands.add_parser("analyze", help="manipulability analysis of one configuration")
    analyze.add_argument("--robot", default="humanoid15", help="robot name under robots/ or a robot folder")
    analyze.add_argument("--q", help='JSON object of joint name to radians (metres for base_x/y), e.g. '
                                      '\'{"left_elbow_pitch": -0.5}\'; unnamed joints stay at 0 (home pose)')
    analyze.add_argument("--chain", choices=CHAINS, default="left")
    analyze.add_argument("--span", choices=[c.value for c in Chain], default=Chain.HIP_ARM.value,
                         help="joints of a hand chain (ignored for --chain relative)")
    analyze.add_argument("--json", action="store_true", help="print one JSON object")
    analyze.add_argument("--compact", action="store_true", help="with --json, print it on one line")
    penalty = analyze.add_argument_group("penalties (paper section 4; defaults in the README)")
    penalty.add_argument("--obstacles", metavar="FILE", help="obstacle list, .toml or .json (format: "
                                                             "wbc.obstacles.load_obstacles)")
    defaults = PenaltyParameters()
    for flag, text in (("k", "eq 15 joint-limit factor scale"), ("rho", "eq 19 amplitude"),
                       ("alpha", "eq 19 decay rate, 1/m"), ("beta", "eq 19 power of 1/d"),
                       ("d_min", "distance offset d_m, m"), ("kappa_rot", "rotational row weight")):
        penalty.add_argument(f"--{flag.replace('_', '-')}", type=float, default=getattr(defaults, flag),
                             help=f"{text} (default {getattr(defaults, flag)})")
    penalty.add_argument("--self-collision", action="store_true", help="also penalise self-collision pairs")
    penalty.add_argument("--obstacle-mode", choices=OBSTACLE_MODES, default=OBSTACLE_MODES[0],
                         help="per-joint weights (default) or Simox's Cartesian row penalties")
    analyze.set_defaults(run=_analyze)
    plan = commands.add_parser("plan", help="plan a hand path (wbc.planner) and write the plan file")
    plan.add_argument("path_file", metavar="PATH_FILE", help="hand path, .csv or .json (format: wbc.paths.load_path)")
    plan.add_argument("--hand", required=True, metavar="left|right", help="the hand that follows the path")
    plan.add_argument("--obstacles", metavar="FILE", help="obstacle list, .toml or .json")
    plan.add_argument("--robot", default="humanoid15", help="robot name under robots/ or a robot folder")
    plan.add_argument("--config", metavar="FILE.toml", help="PlannerConfig fields as a TOML table")
    plan.add_argument("--self-collision", action=argparse.BooleanOptionalAction, default=True,
                      help="keep the clearance on the self-collision pairs too (default on)")
    plan.add_argument("--out", required=True, metavar="PLAN.json", help="the plan file to write")
    plan.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    plan.set_defaults(run=_plan)
    run = commands.add_parser("run", help="run a scenario (a shipped one by name, or a scenario file)")
    run.add_argument("scenario", metavar="SCENARIO|FILE", help="a name of `wbc scenarios`, a .toml/.json "
                                                               "scenario file, or a run folder to repeat")
    run.add_argument("--backend", choices=BACKENDS, default="mujoco", help="MuJoCo physics (default) or the "
                                                                          "Dynamixel servo bus")
    run.add_argument("--port", metavar="DEV", help="the servo bus's serial port (--backend dynamixel)")
    run.add_argument("--emulate", action="store_true", help="--backend dynamixel against the servo-bus "
                                                            "emulator (a MuJoCo plant behind a pty)")
    run.add_argument("--mode", choices=("plan", "reactive"), help="override the scenario's mode")
    run.add_argument("--params", metavar="FILE.toml", help="[controller], [tracking], [planner] tables merged "
                                                           "over the scenario's")
    run.add_argument("--out", metavar="DIR", help="where to write (default runs/NAME-MODE-BACKEND)")
    run.add_argument("--realtime", action="store_true", help="pace the loop to the wall clock")
    run.add_argument("--viewer", action="store_true", help="open the MuJoCo viewer with the hands' ellipsoids, "
                     "axes and paths (needs a display)")
    run.add_argument("--seed", type=int, help="seed of the scenario and its planner")
    run.add_argument("--duration", type=float, metavar="FACTOR", help="shorten: scale every fixed phase "
                                                                     "duration and settle time by FACTOR in (0, 1]")
    run.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    run.add_argument("--json", action="store_true", help="print the metrics as one JSON object")
    run.add_argument("--video", nargs="?", const="", metavar="FILE.mp4", help="render the run into a video "
                     "after it (default DIR/video.mp4); the run itself is the same")
    _add_render_options(run)
    run.set_defaults(run=_run)
    tune = commands.add_parser("tune", help="tune the controller's weights and gains on a scenario (Optuna)")
    tune.add_argument("scenario", metavar="SCENARIO|FILE", help="a name of `wbc scenarios` or a scenario file")
    tune.add_argument("--trials", type=int, default=50, metavar="N", help="trials in the study (a resumed study "
                                                                            "runs up to N in all; default 50)")
    tune.add_argument("--workers", type=int, default=1, metavar="K", help="worker processes on this machine")
    tune.add_argument("--storage", metavar="URL", help="the study's database (default sqlite:///DIR/study.db); "
                                                       "postgresql://USER:PASS@HOST/DB to join from many hosts")
    tune.add_argument("--study", metavar="NAME", help="the study's name (default: the scenario's)")
    tune.add_argument("--space", metavar="FILE", help="search-space TOML (default: wbc/tune/default_space.toml)")
    tune.add_argument("--sampler", choices=("tpe", "cmaes", "nsga2", "random"), default="tpe")
    tune.add_argument("--objective", choices=("pareto", "weighted"), default="pareto",
                      help="pareto: tracking p95, 1 - S/S*, tick time together (default); weighted: one scalar")
    tune.add_argument("--robust", type=int, default=0, metavar="N", help="score each trial over N seeded "
                                                                          "randomised conditions")
    tune.add_argument("--quantile", type=float, default=1.0, metavar="Q",
                      help="with --robust: the conditions' quantile scored (1 = the worst case, default)")
    tune.add_argument("--out", metavar="DIR", help="where to write (default runs/tune-SCENARIO)")
    tune.add_argument("--timeout", type=float, metavar="S", help="stop starting trials after S seconds")
    tune.add_argument("--seed", type=int, default=0, help="seed of the conditions (and the samplers)")
    tune.add_argument("--duration", type=float, metavar="FACTOR", help="tune on the scenario shortened by FACTOR "
                                                                       "in (0, 1] (as wbc run --duration)")
    tune.add_argument("--mode", choices=("plan", "reactive"), help="override the scenario's mode")
    tune.add_argument("--prune", action=argparse.BooleanOptionalAction, default=True,
                      help="screen each trial on a shortened run and prune the hopeless (default on)")
    tune.add_argument("--prune-duration", type=float, default=0.3, metavar="FACTOR",
                      help="the screening run's shortening factor (default 0.3; 0: no screening run, "
                           "pruning between the conditions only)")
    tune.add_argument("--holdout", type=int, default=3, metavar="N", help="held-out conditions of the validation")
    tune.add_argument("--validate", action=argparse.BooleanOptionalAction, default=True,
                      help="re-run the chosen parameters and the defaults at the end (default on)")
    tune.add_argument("--trial-timeout", type=float, metavar="S", help="a trial running longer fails")
    tune.add_argument("--heartbeat", type=float, default=10.0, metavar="S",
                      help="heartbeat period; a trial silent for 3 periods is marked failed (default 10)")
    tune.add_argument("--quiet", action="store_true", help="messages to stderr only")
    tune.set_defaults(run=_tune)
    listing = commands.add_parser("scenarios", help="list the shipped scenarios")
    listing.set_defaults(run=_scenarios)
    compare = commands.add_parser("compare", help="print runs' metrics side by side")
    compare.add_argument("dirs", nargs="+", metavar="DIR", help="run folders (holding metrics.json)")
    compare.add_argument("--json", action="store_true", help="print {DIR: metrics} as JSON")
    compare.set_defaults(run=_compare)
    _add_see_commands(commands)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except WbcError as exc:
        print(f"wbc: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

