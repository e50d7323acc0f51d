"""Malformed files and arguments (issue 9, item 5): each is a typed error naming the file, the field and the
value, raised when the file is loaded; the CLI prints one line and exits 2.

Each case edits a copy of a shipped file (robot.toml with its MJCF, hardware.toml, an obstacle file, a
controller file) and names the fragments its message must contain.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from wbc.backends.hardware import HardwareConfig
from wbc.cli import main
from wbc.constraints.obstacles import ObstacleConstraint
from wbc.controller_config import ControllerConfig
from wbc.errors import ConfigError, InputError
from wbc.obstacles import load_obstacles
from wbc.robot import RobotDescription, RobotModel
from wbc.scene import Scene

HUGE = "9" * 401  # a valid TOML/JSON integer far beyond the float range
ROBOT = RobotDescription.load("humanoid15").directory
NOT_UTF8 = b"\xff"


def _drop(text: str, start: str, end: str | None = None) -> str:
    """``text`` without the part from ``start`` up to ``end`` (exclusive; None: the end of the text)."""
    i = text.index(start)
    return text[:i] + ("" if end is None else text[text.index(end, i):])


def _top(text: str, line: str) -> str:
    """``text`` with a top-level ``line`` before its first table header."""
    i = text.index("\n[")
    return text[:i] + f"\n{line}\n" + text[i:]


def _limits(text: str, limits: str) -> str:
    """robot.toml with its [limits] sections replaced by ``limits``, after the hip's group limits."""
    head = text[: text.index("# Per-group")]
    groups = "".join(f"[limits.group.{g}]\nvelocity = 1.0\nacceleration = 4.0\njerk = 40.0\n"
                     for g in ("base", "hip", "neck", "right_arm", "left_arm"))
    return head + groups + limits


def _not_utf8(text: str) -> bytes:
    return NOT_UTF8 + b" comment\n" + text.encode()


def _write(path: Path, content: str | bytes) -> Path:
    path.write_bytes(content if isinstance(content, bytes) else content.encode())
    return path


def _robot_copy(tmp_path: Path, edit=None, mjcf=None) -> Path:
    directory = tmp_path / "robot"
    shutil.copytree(ROBOT, directory)
    if edit is not None:
        _write(directory / "robot.toml", edit((directory / "robot.toml").read_text()))
    if mjcf is not None:
        _write(directory / "humanoid15.xml", mjcf((directory / "humanoid15.xml").read_text()))
    return directory


def _expect(exc: pytest.ExceptionInfo, file: str, *fragments: str) -> str:
    message = str(exc.value)
    for fragment in (file, *fragments):
        assert fragment in message, (fragment, message)
    return message


# -- robot.toml and its MJCF ------------------------------------------------------------------------

ROBOT_CASES = {
    "chains_not_a_table": (lambda t: _top(_drop(t, "[chains]", "[base]"), 'chains = ["hip"]'),
                           "chains = ['hip']: expected a table"),
    "joint_limit_not_a_number": (lambda t: _limits(t, '[limits.joint]\nleft_wrist_pitch = { velocity = "x" }\n'),
                                 "limits.joint.left_wrist_pitch.velocity = 'x'"),
    "joint_limit_not_a_table": (lambda t: _limits(t, "[limits.joint]\nleft_wrist_pitch = 3.0\n"),
                                "limits.joint.left_wrist_pitch = 3.0: expected a table"),
    "joint_limit_unknown_field": (lambda t: _limits(t, "[limits.joint]\nleft_wrist_pitch = { speed = 1 }\n"),
                                  "limits.joint.left_wrist_pitch: unknown field(s) ['speed']"),
    "joint_limit_unknown_joint": (lambda t: _limits(t, "[limits.joint]\nleft_knee = { velocity = 1 }\n"),
                                  "limits.joint: unknown joint 'left_knee'"),
    "limits_group_not_a_table": (lambda t: t[: t.index("# Per-group")] + "[limits]\ngroup = 5\n",
                                 "limits.group = 5: expected a table"),
    "group_limit_negative": (lambda t: t.replace("velocity = 1.0\n", "velocity = -1.0\n", 1),
                             "limits.group.hip.velocity = -1.0: expected a finite number > 0"),
    "group_limit_wrong_length": (lambda t: t.replace("velocity = 1.0\n", "velocity = [1, 2]\n", 1),
                                 "limits.group.hip.velocity = [1, 2]: expected a number or 3 numbers"),
    "group_limit_unknown_group": (lambda t: t.replace("[limits.group.neck]", "[limits.group.tail]"),
                                  "limits.group.tail: no such group"),
    "group_limit_missing_jerk": (lambda t: t.replace("jerk = 40.0\n", ""), "missing field limits.group.hip.jerk"),
    "no_left_hand_frame": (lambda t: t.replace('left_hand = "left_hand_tip"', ""), "missing field frames.left_hand"),
    "frame_not_a_string": (lambda t: t.replace('left_hand = "left_hand_tip"', "left_hand = 5"),
                           "frames.left_hand = 5: expected a non-empty string"),
    "frame_not_in_the_mjcf": (lambda t: t.replace('"left_hand_tip"', '"left_foot"'),
                              "frames.left_hand = 'left_foot': not a frame"),
    "no_left_arm_group": (lambda t: t.replace("left_arm = [", "left_wing = ["), "missing field chains.left_arm"),
    "group_not_a_list": (lambda t: t.replace('hip = ["hip_yaw", "hip_pitch", "hip_roll"]', 'hip = "hip_yaw"'),
                         "chains.hip = 'hip_yaw': expected a list of non-empty strings"),
    "group_of_numbers": (lambda t: t.replace('hip = ["hip_yaw", "hip_pitch", "hip_roll"]', "hip = [1, 2]"),
                         "chains.hip = [1, 2]: expected a list"),
    "wheel_radius_a_word": (lambda t: t.replace("wheel_radius = 0.08", 'wheel_radius = "big"'),
                            "base.wheel_radius = 'big': expected a finite number > 0"),
    "wheel_radius_huge": (lambda t: t.replace("wheel_radius = 0.08", f"wheel_radius = {HUGE}"),
                          "base.wheel_radius = 999", "expected a finite number"),
    "track_width_nan": (lambda t: t.replace("track_width = 0.50", "track_width = nan"), "base.track_width = nan"),
    "max_wheel_speed_inf": (lambda t: t.replace("max_wheel_speed = 8.0", "max_wheel_speed = inf"),
                            "base.max_wheel_speed = inf"),
    "base_not_a_table": (lambda t: _top(_drop(t, "[base]", "# Per-group"), "base = 0.08"),
                         "base = 0.08: expected a table"),
    "mjcf_not_a_string": (lambda t: t.replace('mjcf = "humanoid15.xml"', "mjcf = 5"),
                          "mjcf = 5: expected a non-empty string"),
    "name_a_list": (lambda t: t.replace('name = "humanoid15"', 'name = ["h"]'), "name = ['h']"),
    "home_keyframe_unknown": (lambda t: t.replace('home_keyframe = "home"', 'home_keyframe = "rest"'),
                              "home_keyframe = 'rest': no such keyframe in humanoid15.xml (keyframes: ['home'"),
    "home_keyframe_a_number": (lambda t: t.replace('home_keyframe = "home"', "home_keyframe = 0"),
                               "home_keyframe = 0: expected a non-empty string"),
    "unknown_top_field": (lambda t: _top(t, "colour = 1"), "top level: unknown field(s) ['colour']"),
    "invalid_toml": (lambda t: t + "\n[[[", "invalid TOML"),
    "not_utf8": (_not_utf8, "not UTF-8 text: byte 0xff on line 1"),
}


@pytest.mark.parametrize("case", ROBOT_CASES)
def test_malformed_robot_file(tmp_path, case):
    edit, *fragments = ROBOT_CASES[case]
    with pytest.raises(ConfigError) as exc:
        RobotModel(_robot_copy(tmp_path, edit))
    _expect(exc, "robot.toml", *fragments)


def test_a_missing_field_prints_its_path_once(tmp_path):
    with pytest.raises(ConfigError) as exc:
        RobotModel(_robot_copy(tmp_path, lambda t: t.replace("max_wheel_speed = 8.0", "")))
    message = _expect(exc, "robot.toml", "missing field base.max_wheel_speed")
    assert message.count("robot.toml") == 1 and message.count("max_wheel_speed") == 1


@pytest.mark.parametrize(("mjcf", "fragment"), [
    (lambda x: "this is not XML", "not a valid MJCF model: line 1: expected <"),
    (lambda x: "<robot/>", "not a valid MJCF model: This is not a standard mujoco model"),
    (lambda x: "<mujoco/>", "not a valid MJCF model: MJCF parser: no body found"),
    (lambda x: x.replace("<mujoco", "<mujoco\n<!-- \xff -->", 1).encode("latin-1"), "not UTF-8 text"),
])
def test_malformed_mjcf(tmp_path, mjcf, fragment):
    with pytest.raises(ConfigError) as exc:
        RobotModel(_robot_copy(tmp_path, mjcf=mjcf))
    assert "\n" not in _expect(exc, "humanoid15.xml", fragment)  # the parser's multi-line text, as one line


# -- hardware.toml ----------------------------------------------------------------------------------

HARDWARE_CASES = {
    "joints_not_a_table": (lambda t: _top(_drop(t, "[joints.", "[wheels.left]"), "joints = 5"),
                           "joints = 5: expected a table"),
    "wheels_a_word": (lambda t: _top(_drop(t, "[wheels.left]"), 'wheels = "both"'), "wheels = 'both'"),
    "port_a_number": (lambda t: t.replace('port = "/dev/ttyUSB0"', "port = 5"), "port = 5: expected a non-empty"),
    "baud_rate_a_float": (lambda t: t.replace("baud_rate = 1000000", "baud_rate = 1e6"),
                          "baud_rate = 1000000.0: expected an integer"),
    "poll_period_a_fraction": (lambda t: t.replace("error_poll_period = 10", "error_poll_period = 1.5"),
                               "error_poll_period = 1.5: expected an integer >= 1"),
    "latency_negative": (lambda t: t.replace("latency_timer_ms = 16", "latency_timer_ms = -1"),
                         "latency_timer_ms = -1: expected a finite number > 0"),
    "velocity_unit_nan": (lambda t: t.replace("velocity_unit = 0.023980824", "velocity_unit = nan"),
                          "velocity_unit = nan"),
    "id_huge": (lambda t: t.replace("id = 1\n", f"id = {HUGE}\n", 1), "joints.hip_yaw.id = 999",
                "expected an integer in [0, 252]"),
    "ticks_a_word": (lambda t: t.replace("ticks_per_radian = 651.8986469", 'ticks_per_radian = "x"', 1),
                     "joints.hip_yaw.ticks_per_radian = 'x'"),
    "min_infinite": (lambda t: t.replace("min = -0.78\n", "min = -inf\n"), "joints.hip_yaw.min = -inf"),
    "joint_not_a_table": (lambda t: _top(_drop(t, "[joints.hip_yaw]", "[joints.hip_pitch]"), "joints.hip_yaw = 3"),
                          "joints.hip_yaw = 3: expected a table"),
    "direction_a_bool": (lambda t: t.replace("direction = 1\n", "direction = true\n", 1),
                         "joints.hip_yaw.direction = True: expected an integer"),
    "port_missing": (lambda t: t.replace('port = "/dev/ttyUSB0"', ""), "missing field port"),
    "not_utf8": (_not_utf8, "not UTF-8 text"),
}


@pytest.mark.parametrize("case", HARDWARE_CASES)
def test_malformed_hardware_file(robot, tmp_path, case):
    edit, *fragments = HARDWARE_CASES[case]
    path = _write(tmp_path / "hardware.toml", edit((ROBOT / "hardware.toml").read_text()))
    with pytest.raises(ConfigError) as exc:
        HardwareConfig.load(path, robot)
    _expect(exc, "hardware.toml", *fragments)


# -- obstacle files ---------------------------------------------------------------------------------

TABLE = {"name": "table", "shape": "box", "pos": [0.7, 0.0, 0.78], "size": [0.3, 0.6, 0.02]}
TABLE_TOML = '[[obstacles]]\nname = "table"\nshape = "box"\npos = [0.7, 0.0, 0.78]\nsize = [0.3, 0.6, 0.02]\n'

OBSTACLE_CASES = {
    "shape_a_list": ("json", json.dumps({"obstacles": [{**TABLE, "shape": ["box"]}]}),
                     "obstacles[0].shape = ['box']: expected a non-empty string"),
    "size_huge_json": ("json", json.dumps({"obstacles": [TABLE]}).replace("0.02", HUGE),
                       "obstacles[0].size = [0.3, 0.6, 999", "expected 3 finite numbers"),
    "size_huge_toml": ("toml", TABLE_TOML.replace("0.02", HUGE), "obstacles[0].size"),
    "pos_nan": ("json", json.dumps({"obstacles": [{**TABLE, "pos": [float("nan"), 0, 1]}]}),
                "obstacles[0].pos = [nan, 0, 1]"),
    "quat_inf": ("toml", TABLE_TOML + "quat = [inf, 0, 0, 0]\n", "obstacles[0].quat = [inf, 0, 0, 0]"),
    "size_negative": ("toml", TABLE_TOML.replace("0.02]", "-0.02]"), "obstacles[0].size", "expected sizes > 0"),
    "list_a_table": ("json", json.dumps({"obstacles": {"a": 1}}), "obstacles = {'a': 1}: expected a list"),
    "entry_a_number": ("json", json.dumps({"obstacles": [5]}), "obstacles[0] = 5: expected a table"),
    "name_missing": ("json", json.dumps({"obstacles": [{k: v for k, v in TABLE.items() if k != "name"}]}),
                     "missing field obstacles[0].name"),
    "name_empty": ("json", json.dumps({"obstacles": [{**TABLE, "name": ""}]}), "obstacles[0].name = ''"),
    "top_level_a_list": ("json", json.dumps([TABLE]), "top level = [", "expected a table"),
    "nested_too_deep": ("json", "[" * 100_000, "not valid JSON"),
    "integer_too_long": ("json", '{"obstacles": [' + "9" * 5000 + "]}", "not valid JSON"),
    "not_utf8_json": ("json", NOT_UTF8 + json.dumps({"obstacles": [TABLE]}).encode(), "not UTF-8 text"),
    "not_utf8_toml": ("toml", _not_utf8(TABLE_TOML), "not UTF-8 text"),
}


@pytest.mark.parametrize("case", OBSTACLE_CASES)
def test_malformed_obstacle_file(tmp_path, case):
    suffix, content, *fragments = OBSTACLE_CASES[case]
    path = _write(tmp_path / f"scene.{suffix}", content)
    with pytest.raises(ConfigError) as exc:
        load_obstacles(path)
    _expect(exc, f"scene.{suffix}", *fragments)


# -- controller files -------------------------------------------------------------------------------

CONTROLLER_CASES = {
    "approach_speed_negative": ("[obstacles]\nmax_approach_speed = -1\n",
                                "obstacles.max_approach_speed = -1.0: expected a finite number > 0"),
    "diagnostics_every_a_fraction": ("diagnostics_every = 1.5\n", "diagnostics_every = 1.5: expected an integer"),
    "diagnostics_every_negative": ("diagnostics_every = -1\n", "diagnostics_every = -1: expected an integer >= 0"),
    "dt_huge": (f"dt = {HUGE}\n", "dt = 999", "expected a number"),
    "dt_nan": ("dt = nan\n", "dt = nan"),
    "dt_inf": ("dt = inf\n", "dt = inf: expected a finite number > 0"),
    "regularization_negative": ("regularization = -1e-3\n", "regularization = -0.001"),
    "capacity_share_above_one": ("[obstacles]\ncapacity_share = 2\n",
                                 "obstacles.capacity_share = 2.0: expected a finite number in (0, 1]"),
    "deceleration_zero": ("[obstacles]\ndeceleration = 0\n", "obstacles.deceleration = 0"),
    "jerk_a_word": ("[obstacles]\njerk = 'fast'\n", "obstacles.jerk = 'fast'"),
    "lag_margin_too_large": ("[obstacles]\nlag_margin = 0.5\n", "obstacles.lag_margin = 0.5"),
    "influence_distance_nan": ("[obstacles]\ninfluence_distance = nan\n", "obstacles.influence_distance = nan"),
    "obstacles_a_number": ("obstacles = 5\n", "obstacles = 5: expected a table"),
    "jerk_box_a_number": ("jerk_box = 1\n", "jerk_box = 1: expected true or false"),
    "solver_a_number": ("solver = 5\n", "solver = 5: expected a non-empty string"),
    "margin_negative": ("[joint_limits]\nmargin = -0.1\n", "joint_limits.margin = -0.1: expected a finite number >= 0"),
    "unknown_field": ("gian = 1\n", "top level: unknown field(s) ['gian']"),
    "not_utf8": (NOT_UTF8 + b"\ndt = 0.01\n", "not UTF-8 text"),
}


@pytest.mark.parametrize("case", CONTROLLER_CASES)
def test_malformed_controller_file(tmp_path, case):
    content, *fragments = CONTROLLER_CASES[case]
    path = _write(tmp_path / "controller.toml", content)
    with pytest.raises(ConfigError) as exc:
        ControllerConfig.from_toml(path)
    _expect(exc, "controller.toml", *fragments)


def test_an_infinite_task_rate_is_still_accepted(tmp_path):
    config = ControllerConfig.from_toml(_write(tmp_path / "controller.toml", "max_task_rate = inf\n"))
    assert config.max_task_rate == np.inf


@pytest.mark.parametrize(("field", "value"), [("max_approach_speed", -1.0), ("capacity_share", 0.0),
                                              ("lag_margin", np.nan), ("jerk", np.inf)])
def test_the_constraint_checks_its_parameters_as_the_config_does(robot, field, value):
    with pytest.raises(ConfigError, match=rf"^controller: obstacles\.{field} = "):
        ControllerConfig.from_dict({"obstacles": {field: value}})
    with pytest.raises(ConfigError, match=rf"^ObstacleConstraint\.{field} = "):
        ObstacleConstraint(Scene(robot, self_collision=False), **{field: value})


# -- the command line -------------------------------------------------------------------------------

def _robot_arg(tmp_path: Path, edit=None, mjcf=None) -> list[str]:
    return ["--robot", str(_robot_copy(tmp_path, edit, mjcf))]


CLI_CASES = {
    "q_empty": (lambda p: ["--q", ""], "--q: not valid JSON"),
    "q_huge": (lambda p: ["--q", '{"hip_yaw": ' + HUGE + "}"], "q['hip_yaw'] = 999", "expected a finite number"),
    "q_too_long": (lambda p: ["--q", '{"hip_yaw": ' + "9" * 5000 + "}"], "--q: not valid JSON"),
    "q_a_bool": (lambda p: ["--q", '{"hip_yaw": true}'], "q['hip_yaw'] = True"),
    "robot_without_left_hand": (lambda p: _robot_arg(p, lambda t: t.replace('left_hand = "left_hand_tip"', "")),
                                "robot.toml: missing field frames.left_hand"),
    "robot_mjcf_not_xml": (lambda p: _robot_arg(p, mjcf=lambda x: "<<<"), "humanoid15.xml: not a valid MJCF"),
    "obstacles_shape_a_list": (
        lambda p: ["--obstacles", str(_write(p / "o.json", json.dumps({"obstacles": [{**TABLE, "shape": ["box"]}]})))],
        "o.json: obstacles[0].shape = ['box']"),
    "obstacles_not_utf8": (lambda p: ["--obstacles", str(_write(p / "o.toml", _not_utf8(TABLE_TOML)))],
                           "o.toml: not UTF-8 text"),
}


@pytest.mark.parametrize("case", CLI_CASES)
def test_bad_cli_input_is_one_line_and_exit_2(capsys, tmp_path, case):
    args, *fragments = CLI_CASES[case]
    assert main(["analyze", *args(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("wbc: error: ") and err.count("\n") == 1
    for fragment in fragments:
        assert fragment in err, (fragment, err)


def test_the_console_script_prints_no_traceback():
    bad = subprocess.run([sys.executable, "-m", "wbc.cli", "analyze", "--q", '{"hip_yaw": ' + HUGE + "}"],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "Traceback" not in bad.stderr and "q['hip_yaw']" in bad.stderr


def test_input_errors_are_typed(robot):
    with pytest.raises(InputError, match=r"q\['hip_yaw'\] = 999"):
        robot.q_from_dict({"hip_yaw": int(HUGE)})
