"""``wbc run``, ``wbc scenarios`` and ``wbc compare`` (``wbc.run``): every shipped scenario end to end (shortened,
with a small configuration search), a user's own file, a repeat from a run folder, the emulated servo bus,
and bad input. The runs are module fixtures: each scenario runs once and several tests read its files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from wbc.cli import main
from wbc.run import METRIC_KEYS, BaseDrive
from wbc.scenario import shipped_scenarios

SHIPPED = ("cup_pick", "dual_arm_carry", "obstacle_reach", "sharp_turns")
FAST = "[planner]\nrandom_starts = 1\nkeep = 2\ntracks = 2\nrestart_every = 20\n"
HOME = [0.412, 0.196, 1.006]  # the left hand at home, m
OUTPUTS = ("metrics.json", "scenario.json", "params.json", "record.npz", "log.mcap")


def run(args: list[str], capsys) -> tuple[int, str, str]:
    code = main(["run", *args])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def fast(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("params") / "fast.toml"
    path.write_text(FAST)
    return path


@pytest.fixture(scope="module")
def runs(tmp_path_factory, fast) -> dict[str, Path]:
    """Each shipped scenario run once, shortened (fixed durations and settling × 0.3), on MuJoCo."""
    out = {}
    for name in SHIPPED:
        folder = tmp_path_factory.mktemp(name)
        assert main(["run", name, "--duration", "0.3", "--params", str(fast), "--no-plots", "--json",
                     "--out", str(folder)]) == 0
        out[name] = folder
    return out


def metrics(folder: Path) -> dict:
    return json.loads((folder / "metrics.json").read_text())


def test_the_shipped_scenarios_are_listed(capsys):
    assert main(["scenarios"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert sorted(line.split()[0] for line in lines) == sorted(SHIPPED) == sorted(shipped_scenarios())
    assert all(len(line.split()) > 3 for line in lines)  # each with its description


@pytest.mark.parametrize("name", SHIPPED)
def test_a_shipped_scenario_runs_safely_and_writes_its_metrics(runs, name):
    folder = runs[name]
    for file in OUTPUTS:
        assert (folder / file).is_file(), file
    m = metrics(folder)
    assert set(METRIC_KEYS) <= set(m)
    assert (m["scenario"], m["backend"], m["end"]) == (name, "mujoco", "completed")
    assert m["qp_failures"] == 0 and m["collisions"] == 0 and m["joint_limit_violations"] == 0
    assert m["ticks"] == round(m["duration_s"] * 100) + 1
    assert m["min_self_distance_m"] > 0.0
    assert 0.0 <= m["s_index_p05"] <= m["s_index_median"] <= 1.0
    assert m["max_tracking_error_m"] < 0.05


def test_the_cup_is_driven_to_grasped_and_lifted(runs):
    m = metrics(runs["cup_pick"])
    assert m["base_lateral_velocity_max"] < 1e-3  # m/s: the base never slides sideways
    assert m["relative_pose_drift_m"] < 0.01  # shortened: the full run holds 1.2 mm (README)
    assert abs(m["cup_lift_m"] - m["commanded_lift_m"]) < 0.01
    assert m["min_obstacle_distance_m"] > 0.02  # the table


def test_the_three_turns_report_their_corners(runs):
    m = metrics(runs["sharp_turns"])
    assert m["corner_s_min"] is not None and 0.0 <= m["corner_s_min"] <= 1.0
    assert m["p95_tracking_error_m"] < 2e-3


def test_compare_prints_runs_side_by_side(runs, capsys):
    folders = [str(runs[n]) for n in ("obstacle_reach", "sharp_turns")]
    assert main(["compare", *folders]) == 0
    table = capsys.readouterr().out
    assert all(f in table for f in folders) and "s_index_p05" in table
    assert main(["compare", *folders, "--json"]) == 0
    assert set(json.loads(capsys.readouterr().out)) == set(folders)


def test_a_run_folder_repeats_its_run(runs, tmp_path, capsys):
    first = runs["sharp_turns"]
    code, _, _ = run([str(first), "--no-plots", "--json", "--out", str(tmp_path / "again")], capsys)
    assert code == 0
    a, b = metrics(first), metrics(tmp_path / "again")
    for key in ("ticks", "s_index_p05", "s_ceiling_p05", "corner_s_min", "p95_tracking_error_m"):
        assert a[key] == pytest.approx(b[key], rel=1e-9, abs=1e-12), key


def test_a_users_scenario_file_runs_with_its_plots(tmp_path, fast, capsys):
    file = tmp_path / "mine.toml"
    file.write_text(f"""
name = "mine"
description = "a reach of my own"
mode = "reactive"

[[phases]]
name = "reach"
settle = 0.2

[phases.left]
waypoints = [{HOME}, [0.45, 0.25, 1.06]]
speed = 0.1
""")
    out = tmp_path / "out"
    code, stdout, _ = run([str(file), "--params", str(fast), "--out", str(out)], capsys)
    assert code == 0 and "s_index_p05" in stdout
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert pngs == sorted(["joints.png", "manipulability.png", "similarity.png", "distances.png", "tracking.png",
                           "tick_time.png", "hand_path_3d.png"])
    m = metrics(out)
    assert m["mode"] == "reactive" and m["max_tracking_error_m"] < 0.01
    resolved = json.loads((out / "scenario.json").read_text())
    assert resolved["phases"][0]["left"]["waypoints"][0] == HOME and resolved["planner"]["keep"] == 2


def test_the_emulated_servo_bus_runs_a_scenario_like_mujoco(runs, fast, tmp_path, capsys):
    """The same shortened scenario over the pty servo bus (positions quantised to 4096 ticks per turn, one
    exchange per tick) gives the MuJoCo run's S within 0.03 and its tracking within a few mm."""
    out = tmp_path / "bus"
    code, _, err = run(["sharp_turns", "--backend", "dynamixel", "--emulate", "--duration", "0.3", "--params",
                        str(fast), "--no-plots", "--json", "--out", str(out)], capsys)
    assert code == 0, err
    bus, sim = metrics(out), metrics(runs["sharp_turns"])
    assert bus["backend"] == "dynamixel" and bus["qp_failures"] == 0 and bus["ticks"] == sim["ticks"]
    assert abs(bus["s_index_p05"] - sim["s_index_p05"]) < 0.03
    assert abs(bus["corner_s_min"] - sim["corner_s_min"]) < 0.03
    assert bus["p95_tracking_error_m"] < sim["p95_tracking_error_m"] + 5e-3


@pytest.mark.parametrize(("args", "fragment"), [
    (["no_such_scenario"], "not a scenario file and not a shipped scenario"),
    (["obstacle_reach", "--backend", "dynamixel"], "needs --port DEV"),
    (["obstacle_reach", "--port", "/dev/null"], "only with --backend dynamixel"),
    (["obstacle_reach", "--params", "missing.toml"], "--params missing.toml: no such file"),
    (["obstacle_reach", "--duration", "2"], "--duration"),
])
def test_bad_arguments_exit_2_naming_them(args, fragment, tmp_path, capsys):
    out = tmp_path / "out"
    code, _, err = run([*args, "--out", str(out)], capsys)
    assert code == 2 and fragment in err and "Traceback" not in err
    assert not out.exists()  # nothing half-written


def test_an_unknown_backend_exits_2(capsys):
    with pytest.raises(SystemExit) as info:
        main(["run", "obstacle_reach", "--backend", "ros"])
    assert info.value.code == 2 and "invalid choice" in capsys.readouterr().err


@pytest.mark.parametrize(("leg", "fragment"), [
    ({"waypoints": [HOME, [0.41, 0.20, 2.2]]}, "is not reachable by the left hand"),
    ({"waypoints": [HOME, [0.60, 0.25, 1.00]]}, "inside its clearance"),
    ({"waypoints": [HOME, [0.5, 0.2]]}, "phases[0].left.waypoints[1]"),
])
def test_a_bad_path_exits_2_naming_the_phase_before_anything_is_written(leg, fragment, tmp_path, capsys):
    file = tmp_path / "bad.json"
    data = {"name": "bad", "scene": {"obstacles": [{"name": "box", "shape": "box", "pos": [0.56, 0.24, 1.0],
                                                     "size": [0.02, 0.02, 0.02]}]},
            "phases": [{"name": "reach", "left": leg}]}
    file.write_text(json.dumps(data))
    out = tmp_path / "out"
    code, _, err = run([str(file), "--out", str(out)], capsys)
    assert code == 2 and fragment in err and "bad.json" in err and "Traceback" not in err
    assert not out.exists()


def test_a_base_drive_never_moves_sideways_and_ends_at_rest_on_its_goal(robot):
    start, goal = np.array([0.2, -0.1, 0.3]), np.array([-0.5, 0.8, -2.5])
    drive = BaseDrive(robot, start, goal)
    for t in np.linspace(0.0, drive.duration, 400):
        pose, rate = drive.at(t)
        sideways = -np.sin(pose[2]) * rate[0] + np.cos(pose[2]) * rate[1]
        assert abs(sideways) < 1e-9
    pose, rate = drive.at(drive.duration)
    np.testing.assert_allclose(pose[:2], goal[:2], atol=1e-9)
    assert abs(np.angle(np.exp(1j * (pose[2] - goal[2])))) < 1e-9 and np.allclose(rate, 0.0)
    np.testing.assert_allclose(drive.at(0.0)[0], start)


def test_the_viewer_without_a_display_exits_2(monkeypatch, tmp_path, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    code, _, err = run(["sharp_turns", "--viewer", "--out", str(tmp_path / "out")], capsys)
    assert code == 2 and "no display" in err and not (tmp_path / "out").exists()
