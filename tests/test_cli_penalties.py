"""``wbc analyze`` penalty options and fields (--obstacles, --k/--alpha/--beta/--rho/--d-min; paper section 4)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from wbc.cli import main

TABLE = str(Path(__file__).resolve().parents[1] / "scenarios" / "obstacles" / "table.toml")
NEAR_TABLE = json.dumps({"left_elbow_pitch": 0.6, "left_wrist_pitch": -0.3})
PENALTY_KEYS = {"extended_manipulability", "extended_inverse_condition_number", "joint_limit_penalty",
                "obstacle_penalty", "min_obstacle_distance"}


def run_json(capsys, *args: str) -> dict:
    assert main(["analyze", "--json", *args]) == 0
    return json.loads(capsys.readouterr().out)


def test_without_obstacles_at_mid_range_extended_equals_conventional(capsys, robot):
    cols = robot.chain_indices("left")
    mid = {robot.joint_names[i]: 0.5 * (robot.limits.q_min[i] + robot.limits.q_max[i]) for i in cols}
    report = run_json(capsys, "--q", json.dumps(mid))
    assert PENALTY_KEYS <= report.keys()
    assert report["extended_manipulability"] == pytest.approx(report["manipulability"], rel=1e-12)
    assert report["extended_inverse_condition_number"] == pytest.approx(report["inverse_condition_number"],
                                                                        rel=1e-12)
    assert report["joint_limit_penalty"]["global"] == pytest.approx(1.0)
    assert report["min_obstacle_distance"] is None and report["obstacle_penalty"]["pairs"] == 0
    weights = report["joint_limit_penalty"]["per_joint"]
    assert list(weights) == report["chain_joints"]
    assert all(w["w_minus"] == pytest.approx(1.0) and w["w_plus"] == pytest.approx(1.0) for w in weights.values())


def test_table_lowers_the_extended_measures(capsys):
    home = run_json(capsys, "--obstacles", TABLE)
    near = run_json(capsys, "--obstacles", TABLE, "--q", NEAR_TABLE)
    for report in (home, near):
        assert report["extended_manipulability"] <= report["manipulability"]
        assert report["extended_inverse_condition_number"] <= report["inverse_condition_number"]
    assert near["min_obstacle_distance"]["geoms"] == ["left_hand", "table"]
    assert 0.03 < near["min_obstacle_distance"]["distance"] < home["min_obstacle_distance"]["distance"]
    assert not near["obstacle_penalty"]["in_collision"]
    weights = [max(w.values()) for w in near["obstacle_penalty"]["per_joint"].values()]
    assert max(weights) > 5.0  # 4.5 cm from the table with the default alpha = 40 1/m
    assert near["extended_manipulability"] / near["manipulability"] < home["extended_manipulability"] / home[
        "manipulability"]


def test_penalty_parameters_change_the_result(capsys):
    default = run_json(capsys, "--obstacles", TABLE, "--q", NEAR_TABLE)
    gentle = run_json(capsys, "--obstacles", TABLE, "--q", NEAR_TABLE, "--alpha", "80", "--rho", "0.1")
    assert gentle["obstacle_penalty"]["alpha"] == 80.0
    assert gentle["extended_manipulability"] > default["extended_manipulability"]
    offset = run_json(capsys, "--obstacles", TABLE, "--q", NEAR_TABLE, "--d-min", "0.05")
    assert offset["obstacle_penalty"]["in_collision"] and offset["extended_manipulability"] == 0.0
    simox = run_json(capsys, "--obstacles", TABLE, "--q", NEAR_TABLE, "--obstacle-mode", "simox_rows")
    assert 0 < simox["extended_manipulability"] <= simox["manipulability"]
    relative = run_json(capsys, "--obstacles", TABLE, "--chain", "relative", "--k", "10")
    assert relative["joint_limit_penalty"]["k"] == 10.0
    assert np.isfinite(relative["extended_manipulability"])


def test_malformed_obstacle_file_is_a_clear_error(capsys, tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text('[[obstacles]]\nname = "table"\nshape = "box"\npos = [0.7, 0, 0.78]\nsize = [0.3, 0.6]\n')
    assert main(["analyze", "--obstacles", str(path)]) == 2
    err = capsys.readouterr().err
    assert "bad.toml: obstacles[0].size = [0.3, 0.6]: expected 3 finite numbers" in err


@pytest.mark.parametrize(("flag", "value"), [("--alpha", "-1"), ("--k", "0"), ("--d-min", "nan")])
def test_bad_penalty_parameter_is_a_clear_error(capsys, flag, value):
    assert main(["analyze", flag, value]) == 2
    assert flag.lstrip("-").replace("-", "_") in capsys.readouterr().err
