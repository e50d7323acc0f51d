"""The ``wbc`` command line. ``wbc analyze`` is a contract other tools rely on: keep its JSON keys stable."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from typing import Any

import numpy as np

from wbc.analysis.extended import OBSTACLE_MODES, conventional_and_proposed
from wbc.analysis.penalties import PenaltyParameters
from wbc.analyze import CHAINS, analyze_configuration, chain_jacobian
from wbc.errors import InputError, WbcError
from wbc.fields import parse_json, shown
from wbc.obstacles import Scene, load_obstacles
from wbc.robot import Chain, RobotModel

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

