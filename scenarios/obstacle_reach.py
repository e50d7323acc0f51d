"""The paper's obstacle reach (Fig. 5-9) from Python: ``python scenarios/obstacle_reach.py [--out DIR]``.

The task is the TOML file beside this script (``wbc run obstacle_reach`` runs the same file). Copy both to
make a scenario of your own; this script shows the Python side: load, run on MuJoCo, read what was recorded.
"""

import argparse
from pathlib import Path

import numpy as np

from wbc.run import run_on
from wbc.scenario import load_scenario

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--out", default="runs/obstacle_reach", help="where the metrics, log and plots go")
args = parser.parse_args()

scenario = load_scenario(Path(__file__).with_suffix(".toml"))
output = run_on(scenario, "mujoco", args.out, say=print)
m, record = output.metrics, output.record
print(f"S p05 {m['s_index_p05']:.3f} against the ceiling's {m['s_ceiling_p05']:.3f}, "
      f"tracking at most {1e3 * m['max_tracking_error_m']:.1f} mm, {m['collisions']} collisions")

# The proposed (penalised) manipulability against the conventional one, near the box and away from it.
left = record.hands["left"]
near = record.obstacle_distance < 0.06
for label, rows in (("within 6 cm of the box", near), ("farther", ~near & np.isfinite(record.obstacle_distance))):
    if rows.any():
        ratio = np.mean(left.manipulability_proposed[rows] / left.manipulability_conventional[rows])
        print(f"{label}: proposed / conventional = {ratio:.3f} over {rows.sum()} ticks")
