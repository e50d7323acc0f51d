"""The ``wbc`` command line. ``wbc analyze`` is a contract other tools rely on: keep its JSON keys stable."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from typing import Any

from wbc.analyze import CHAINS, analyze_configuration
from wbc.errors import WbcError
from wbc.robot import Chain, RobotModel


def _parse_q(text: str) -> dict[str, float]:
    try:
        values = json.loads(text)
    except json.JSONDecodeError as exc:
        raise WbcError(f"--q: not valid JSON ({exc.msg} at position {exc.pos}): {text!r}") from exc
    if not isinstance(values, dict):
        raise WbcError(f"--q: expected a JSON object of joint name to radians, got {text!r}")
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
    for key, value in report.items():
        if key.startswith(("extended", "joint_limit", "obstacle", "min_obstacle")):
            lines.append(f"  {key:<26} {value}")
    if report["joints_outside_limits"]:
        lines.append(f"  WARNING: outside joint limits: {', '.join(report['joints_outside_limits'])}")
    return "\n".join(lines)


def _analyze(args: argparse.Namespace) -> int:
    robot = RobotModel(args.robot)
    q = robot.q_from_dict(_parse_q(args.q)) if args.q else robot.q_home.copy()
    report = analyze_configuration(robot, q, args.chain, args.span)
    print(json.dumps(report, indent=None if args.compact else 2) if args.json else _table(report))
    return 0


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

