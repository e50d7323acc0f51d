"""Three 90-degree turns (paper section 6) from Python, planned and reactive side by side:
``python scenarios/sharp_turns.py [--out DIR]``.

The task is the TOML file beside this script (``wbc run sharp_turns [--mode reactive]`` runs the same file).
"""

import argparse
from pathlib import Path

from wbc.run import run_on
from wbc.scenario import load_scenario

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--out", default="runs/sharp_turns", help="where the two runs go (DIR/plan, DIR/reactive)")
args = parser.parse_args()

scenario = load_scenario(Path(__file__).with_suffix(".toml"))
for mode in ("plan", "reactive"):
    m = run_on(scenario.with_mode(mode), "mujoco", Path(args.out) / mode, say=print).metrics
    print(f"{mode:>8}: lowest S near a corner {m['corner_s_min']:.2f}, S p05 {m['s_index_p05']:.2f} "
          f"(ceiling {m['s_ceiling_p05']:.2f}), tracking p95 {1e3 * m['p95_tracking_error_m']:.1f} mm")
