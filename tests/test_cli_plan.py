"""``wbc plan``: a good run writes the plan file and prints its summary; every bad input exits 2 with one line
naming the file, the sample or field and the value."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from wbc.cli import main

# A 0.5 s path of the left hand from its home position, and a small planner configuration.
SHORT_PATH = {"waypoints": [[0.412, 0.196, 1.006], [0.432, 0.216, 1.02]], "speed": 0.1}
SMALL_CONFIG = "random_starts = 2\nrestart_every = 5\n"
PLAN_KEYS = {"t", "joint_names", "q", "dq", "hand_position", "s_index", "s_ceiling", "t_ceiling", "anisotropy",
             "manipulability_conventional", "manipulability_proposed"}


def _write(path: Path, text: str) -> str:
    path.write_text(text)
    return str(path)


def _run(capsys, *args: str) -> tuple[int, str, str]:
    code = main(["plan", *args])
    out, err = capsys.readouterr()
    return code, out, err


def test_plan_writes_the_plan_file_and_a_summary(capsys, tmp_path, robot):
    path = _write(tmp_path / "reach.json", json.dumps(SHORT_PATH))
    config = _write(tmp_path / "planner.toml", SMALL_CONFIG)
    out_file = tmp_path / "plan.json"
    code, out, err = _run(capsys, path, "--hand", "left", "--config", config, "--out", str(out_file), "--json")
    assert (code, err) == (0, "")
    plan = json.loads(out_file.read_text())
    assert PLAN_KEYS <= plan.keys()
    assert plan["joint_names"] == list(robot.joint_names) and len(plan["q"]) == len(plan["t"]) == 53
    summary = json.loads(out)
    assert summary["plan_file"] == str(out_file) and summary["knots"] == len(plan["t_ceiling"])
    assert summary["max_deviation_mm"] < 2.0 and 0.0 < summary["s_min"] <= summary["s_median"] <= 1.0
    assert summary["s_p05"] >= summary["s_ceiling_p05"] - 0.05


def test_plan_with_obstacles_prints_a_readable_summary(capsys, tmp_path, robot):
    table = robot.description.directory.parents[1] / "scenarios" / "obstacles" / "table.toml"
    path = _write(tmp_path / "reach.json", json.dumps(SHORT_PATH))
    config = _write(tmp_path / "planner.toml", SMALL_CONFIG)
    code, out, err = _run(capsys, path, "--hand", "left", "--config", config, "--obstacles", str(table),
                          "--no-self-collision", "--out", str(tmp_path / "plan.json"))
    assert (code, err) == (0, "")
    assert "knots" in out and "S* p05" in out and "mm" in out


PATH_CASES = {  # file name, contents, fragments the message must name
    "nan.csv": ("t,x,y,z\n0,0.41,0.2,1.0\n0.5,nan,0.2,1.0\n", ["line 3: x = 'nan'", "finite"]),
    "inf.json": ('{"t": [0, 0.5], "position": [[0.41, 0.2, 1.0], [0.42, 0.2, Infinity]]}',
                 ["position[1]", "inf"]),
    "header.csv": ("t,x,y\n0,1,2\n", ["line 1: header 't,x,y'"]),
    "zero_axis.csv": ("t,x,y,z,ax,ay,az\n0,0.41,0.2,1.0,1,0,0\n0.5,0.42,0.2,1.0,0,0,0\n",
                      ["line 3: axis", "zero-length axis"]),
    "broken.json": ('{"waypoints": [[0.41, 0.2, 1.0]', ["not valid JSON"]),
    "far.json": (json.dumps({"waypoints": [[1.2, 0.2, 1.0], [1.25, 0.2, 1.0]]}),
                 ["sample 0", "t = 0.000 s", "[1.2, 0.2, 1.0]", "not reachable by the left hand"]),
}


@pytest.mark.parametrize("name", PATH_CASES)
def test_bad_path_file_exits_2_naming_it(capsys, tmp_path, name):
    text, fragments = PATH_CASES[name]
    path = _write(tmp_path / name, text)
    code, _, err = _run(capsys, path, "--hand", "left", "--no-self-collision", "--out", str(tmp_path / "p.json"))
    assert code == 2 and err.startswith("wbc: error:") and err.count("\n") == 1, err
    for fragment in (name, *fragments):
        assert fragment in err, (fragment, err)
    assert not (tmp_path / "p.json").exists()


def test_path_through_an_obstacle_exits_2_naming_the_sample(capsys, tmp_path):
    box = _write(tmp_path / "box.toml", '[[obstacles]]\nname = "block"\nshape = "box"\npos = [0.422, 0.206, 1.013]\n'
                                        'size = [0.005, 0.005, 0.005]\n')
    path = _write(tmp_path / "reach.json", json.dumps(SHORT_PATH))
    code, _, err = _run(capsys, path, "--hand", "left", "--obstacles", box, "--out", str(tmp_path / "p.json"))
    assert code == 2 and err.count("\n") == 1, err
    for fragment in ("reach.json", "sample ", "t = ", "obstacle 'block'", "a path through an obstacle"):
        assert fragment in err, (fragment, err)


@pytest.mark.parametrize(("args", "fragments"), [
    (["--hand", "middle"], ["--hand = 'middle'", "'left' or 'right'"]),
    (["--hand", "left", "--obstacles", "{tmp}/none.toml"], ["none.toml", "cannot read"]),
    (["--hand", "left", "--config", "{tmp}/bad_field.toml"], ["bad_field.toml", "unknown field(s) ['knots']"]),
    (["--hand", "left", "--config", "{tmp}/bad_type.toml"], ["bad_type.toml", "random_starts = 'two'",
                                                              "an integer"]),
    (["--hand", "left", "--config", "{tmp}/bad_range.toml"], ["bad_range.toml", "velocity_share = 1.5",
                                                               "in (0, 1]"]),
    (["--hand", "left", "--out", "{tmp}/no/such/dir/plan.json"], ["--out", "plan.json", "cannot write"]),
])
def test_bad_arguments_exit_2_naming_them(capsys, tmp_path, args, fragments):
    _write(tmp_path / "bad_field.toml", "knots = 3\n")
    _write(tmp_path / "bad_type.toml", 'random_starts = "two"\n')
    _write(tmp_path / "bad_range.toml", SMALL_CONFIG + "velocity_share = 1.5\n")
    path = _write(tmp_path / "reach.json", json.dumps(SHORT_PATH))
    args = [a.format(tmp=tmp_path) for a in args]
    out = [] if "--out" in args else ["--out", str(tmp_path / "p.json")]
    code, _, err = _run(capsys, path, *args, *out)
    assert code == 2 and err.startswith("wbc: error:") and err.count("\n") == 1, err
    for fragment in fragments:
        assert fragment in err, (fragment, err)


def test_missing_path_file_exits_2(capsys, tmp_path):
    code, _, err = _run(capsys, str(tmp_path / "gone.csv"), "--hand", "left", "--out", str(tmp_path / "p.json"))
    assert code == 2 and "gone.csv" in err and "cannot read" in err
