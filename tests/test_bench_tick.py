"""Smoke test of tools/bench_tick.py: a few ticks of every row, and the JSON it writes (no timing checked)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("pink")
pytest.importorskip("mink")

ROOT = Path(__file__).resolve().parents[1]


def ratios(node: object, path: str = "") -> dict[str, object]:
    """Every value under a key containing 'ratio', by its path in the JSON object."""
    found: dict[str, object] = {}
    if isinstance(node, dict):
        for key, value in node.items():
            where = f"{path}/{key}"
            if "ratio" in key:
                found[where] = value
            found |= ratios(value, where)
    return found


def test_bench_tick_json(tmp_path: Path) -> None:
    out = tmp_path / "bench.json"
    # tests do not import tools/: the benchmark runs as a script, on this checkout's package
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")])))
    subprocess.run([sys.executable, str(ROOT / "tools" / "bench_tick.py"), "--ticks", "12", "--solvers", "daqp",
                    "--json", str(out)], check=True, capture_output=True, text=True, env=env, cwd=tmp_path)
    result = json.loads(out.read_text())
    daqp = result["solvers"]["daqp"]
    for key in ("mink_equivalent_ratio", "equal_work_ratio", "placo_problem_ratio", "placo_problem_pink_ratio",
                "cup_pick_ratio"):
        assert key in daqp
    for row, libraries in (("cup_pick", ["ours"]), ("mink_equivalent", ["ours", "mink"]), ("equal_work", ["ours"]),
                           ("placo_problem", ["ours", "mink", "pink"])):
        for library in libraries:
            assert set(daqp[row][library]) >= {"median_us", "p95_us", "p99_us", "p99_over_median_ratio"}
    assert {"ruckig", "stop_guard"} <= set(daqp["equal_work"])
    assert set(daqp["placo_problem"]["hand_error_mm"]) == {"ours", "mink", "pink"}
    assert set(result["obstacles"]["counts"]) == {"0", "1", "10", "100"}
    assert "obstacles_100_over_1_ratio" in result["obstacles"]
    assert "placo" in result["placo_note"]
    found = ratios(result)
    assert len(found) > 10
    for where, value in found.items():
        assert isinstance(value, float) and math.isfinite(value) and value > 0, (where, value)
