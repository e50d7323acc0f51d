"""``wbc analyze``: the JSON contract, agreement with the analysis functions, and bad input (exit 2)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from wbc.analysis.manipulability import inverse_condition_number, yoshikawa
from wbc.cli import main

KEYS = {"joint_names", "manipulability", "manipulability_translational", "ellipsoid_axes", "ellipsoid_directions",
        "force_ellipsoid_axes", "inverse_condition_number", "hand_position"}


def run_json(capsys, *args: str) -> dict:
    assert main(["analyze", "--json", *args]) == 0
    return json.loads(capsys.readouterr().out)


def test_home_pose_report_matches_the_model(capsys, robot):
    report = run_json(capsys)
    assert KEYS <= report.keys()
    assert report["joint_names"] == list(robot.joint_names)
    robot.update(robot.q_home)
    J = robot.hand_jacobian("left")
    assert report["manipulability"] == pytest.approx(yoshikawa(J), rel=1e-12)
    assert report["manipulability_translational"] == pytest.approx(yoshikawa(J[:3]), rel=1e-12)
    assert report["inverse_condition_number"] == pytest.approx(inverse_condition_number(J), rel=1e-12)
    np.testing.assert_allclose(report["hand_position"], [0.412, 0.196, 1.006], atol=1e-12)
    axes = np.array(report["ellipsoid_axes"])
    directions = np.array(report["ellipsoid_directions"])
    assert np.all(np.diff(axes) <= 0)
    A = J[:3] @ J[:3].T
    for i in range(3):  # columns of the directions match the axes
        np.testing.assert_allclose(A @ directions[:, i], axes[i] ** 2 * directions[:, i], atol=1e-12)
    np.testing.assert_allclose(report["force_ellipsoid_axes"], 1 / axes, rtol=1e-10)


def test_q_and_chain_options(capsys, robot):
    q = {"left_elbow_pitch": -0.7, "hip_yaw": 0.2}
    report = run_json(capsys, "--q", json.dumps(q), "--chain", "right", "--span", "arm")
    assert report["q"]["left_elbow_pitch"] == -0.7 and report["q"]["right_elbow_pitch"] == 0.0
    assert report["chain_joints"] == [n for n in robot.joint_names if n.startswith("right_")]
    assert report["manipulability"] == 0.0  # 6×5: Yoshikawa's w vanishes identically
    relative = run_json(capsys, "--chain", "relative")
    assert relative["hand_frame"] == "left_hand"
    np.testing.assert_allclose(relative["hand_position"], [0.0, -0.392, 0.0], atol=1e-12)
    assert relative["manipulability"] > 0


@pytest.mark.parametrize(("q", "message"), [
    ('{"left_knee": 0.1}', "unknown joint 'left_knee'"),
    ('{"left_elbow_pitch": NaN}', "left_elbow_pitch'] = nan"),
    ('{"left_elbow_pitch": Infinity}', "left_elbow_pitch'] = inf"),
    ('{"left_elbow_pitch": "0.1"}', "expected a finite number"),
    ("[0.1]", "expected a JSON object"),
    ("{left", "not valid JSON"),
])
def test_bad_q_is_a_clear_error_with_exit_2(capsys, q, message):
    assert main(["analyze", "--q", q]) == 2
    err = capsys.readouterr().err
    assert err.startswith("wbc: error:") and message in err


def test_readable_table_and_console_script():
    out = subprocess.run([sys.executable, "-m", "wbc.cli", "analyze", "--chain", "left"], capture_output=True,
                         text=True, check=True).stdout
    assert "manipulability (6-D)" in out and "hand position (world)" in out
    bad = subprocess.run([sys.executable, "-m", "wbc.cli", "analyze", "--chain", "nose"], capture_output=True,
                         text=True)
    assert bad.returncode == 2 and "invalid choice" in bad.stderr


def test_readable_table_with_obstacles(capsys, robot):
    table = robot.description.directory.parents[1] / "scenarios" / "obstacles" / "table.toml"
    assert main(["analyze", "--obstacles", str(table)]) == 0
    out = capsys.readouterr().out
    assert "nearest obstacle           0.1723 m (right_hand / table)" in out
    row = next(line.split() for line in out.splitlines() if line.strip().startswith("left_shoulder_roll"))
    assert float(row[1]) > 1.0 and float(row[2]) == 1.0  # home is in the lower half of shoulder roll: w⁻ > 1
