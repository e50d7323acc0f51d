"""The paper's cup pick (Fig. 10-14) from Python: ``python scenarios/cup_pick.py [--out DIR] [--emulate]``.

The task is the TOML file beside this script (``wbc run cup_pick`` runs the same file); ``--emulate`` runs it
over the emulated Dynamixel bus instead of MuJoCo directly.
"""

import argparse
from pathlib import Path

from wbc.run import run_on
from wbc.scenario import load_scenario

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--out", default="runs/cup_pick", help="where the metrics, log and plots go")
parser.add_argument("--emulate", action="store_true", help="over the emulated servo bus")
args = parser.parse_args()

scenario = load_scenario(Path(__file__).with_suffix(".toml"))
output = run_on(scenario, "dynamixel" if args.emulate else "mujoco", args.out, emulate=args.emulate, say=print)
m = output.metrics
print(f"reach: S p05 {m['phases']['reach']['s_index_p05']:.3f} (ceiling {m['phases']['reach']['s_ceiling_p05']:.3f})")
print(f"base: sideways at most {1e3 * m['base_lateral_velocity_max']:.2f} mm/s; table at least "
      f"{100 * m['min_obstacle_distance_m']:.1f} cm away")
print(f"lift: the cup rose {100 * m['cup_lift_m']:.1f} cm of {100 * m['commanded_lift_m']:.1f}, the hands' "
      f"relative pose drifted {1e3 * m['relative_pose_drift_m']:.1f} mm")
