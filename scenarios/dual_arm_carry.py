"""Both hands carry a box while the base moves, from Python: ``python scenarios/dual_arm_carry.py [--out DIR]``.

The task is the TOML file beside this script (``wbc run dual_arm_carry`` runs the same file).
"""

import argparse
from pathlib import Path

from wbc.run import run_on
from wbc.scenario import load_scenario

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--out", default="runs/dual_arm_carry", help="where the metrics, log and plots go")
args = parser.parse_args()

scenario = load_scenario(Path(__file__).with_suffix(".toml"))
m = run_on(scenario, "mujoco", args.out, say=print).metrics
print(f"the hands' relative pose drifted {1e3 * m['relative_pose_drift_m']:.1f} mm while the base moved "
      f"(sideways at most {1e3 * m['base_lateral_velocity_max']:.2f} mm/s); box raised "
      f"{100 * m['box_lift_m']:.1f} cm of {100 * m['commanded_lift_m']:.1f}")
