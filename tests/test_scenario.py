"""Scenario files (``wbc.scenario``): what they hold, what they default to, and the errors of bad ones."""

from __future__ import annotations

import json

import numpy as np
import pytest

from wbc.errors import ConfigError, InputError
from wbc.scenario import (
    SETTLE,
    find_scenario,
    load_scenario,
    parse_scenario,
    shipped_scenarios,
    with_overrides,
)

HOME = [0.412, 0.196, 1.006]  # the left hand at home, m

BASE = {"name": "mine", "phases": [{"name": "reach", "left": {"waypoints": [HOME, [0.45, 0.25, 1.05]]}}]}


def scenario(**changes):
    data = json.loads(json.dumps(BASE))
    data.update(changes)
    return parse_scenario(data, "mine.toml")


def test_defaults_and_the_phase_duration_from_the_path():
    s = scenario()
    assert (s.mode, s.rate_hz, s.robot, s.self_collision) == ("plan", 100.0, "humanoid15", True)
    phase = s.phases[0]
    path = phase.paths["left"]
    assert phase.lead == "left" and "right" not in phase.paths
    assert phase.duration == pytest.approx(path.duration + SETTLE)
    np.testing.assert_allclose(path.position[0], HOME)
    assert s.controller.dt == pytest.approx(0.01)


def test_the_resolved_scenario_parses_to_the_same_scenario():
    s = scenario(scene={"obstacles": [{"name": "box", "shape": "box", "pos": [0.6, 0.0, 0.9],
                                       "size": [0.05, 0.05, 0.05]}]},
                 objects=[{"name": "cup", "shape": "cylinder", "size": [0.03, 0.05], "pos": [0.6, 0.0, 1.0]}])
    again = parse_scenario(json.loads(json.dumps(s.resolved())), "scenario.json")
    assert again.resolved() == s.resolved()
    np.testing.assert_array_equal(again.phases[0].paths["left"].position, s.phases[0].paths["left"].position)
    assert again.objects[0].mass == 0.1 and again.obstacles[0].name == "box"


def test_a_rate_sets_the_controller_period():
    assert scenario(rate_hz=50.0).controller.dt == pytest.approx(0.02)


def test_overrides_merge_over_the_scenario_and_the_seed_reaches_the_planner():
    s = with_overrides(scenario(), {"controller": {"obstacles": {"gain": 0.3}}, "planner": {"keep": 2}},
                       "params.toml", seed=7)
    assert s.controller.obstacles.gain == 0.3 and s.controller.obstacles.stop_distance == 0.02
    assert s.planner.keep == 2 and s.planner.seed == 7 and s.seed == 7


def test_shortened_scales_fixed_durations_and_settling_but_keeps_paths():
    s = scenario(phases=[{"name": "wait", "duration": 2.0}, *BASE["phases"]])
    short = s.shortened(0.25)
    assert short.phases[0].duration == pytest.approx(0.5)
    path = s.phases[1].paths["left"]
    assert short.phases[1].duration == pytest.approx(path.duration + 0.25 * SETTLE)


@pytest.mark.parametrize(("change", "fragment"), [
    ({"mode": "fast"}, "mode = 'fast'"),
    ({"phases": []}, "phases"),
    ({"phases": [{"name": "x"}]}, "missing field phases[0].duration"),
    ({"phases": [{"name": "x", "duration": -1}]}, "phases[0].duration"),
    ({"phases": [{"name": "x", "duration": 1, "left": {"waypoints": [HOME]}}]}, "phases[0].left.waypoints"),
    ({"phases": [{"name": "x", "left": {"waypoints": [HOME, [0.4, "a", 1.0]]}}]}, "phases[0].left.waypoints[1]"),
    ({"phases": [{"name": "x", "left": {"waypoints": [HOME, HOME]}}]}, "equals waypoints[0]"),
    ({"phases": [{"name": "x", "left": {"waypoints": [HOME, [0.5, 0.2, 1.0]], "axis": [0, 0, 0]}}]}, "axis"),
    ({"phases": [{"name": "x", "left": {"waypoints": [HOME, [0.5, 0.2, 1.0]], "sped": 1}}]}, "sped"),
    ({"phases": [{"name": "x", "duration": 1, "grasp": ["left:mug"]}]}, "phases[0].grasp = 'left:mug'"),
    ({"phases": [{"name": "x", "duration": 1, "base": {"goal": [1, 2]}}]}, "phases[0].base.goal"),
    ({"phases": [{"name": "x", "duration": 1}, {"name": "x", "duration": 1}]}, "not unique"),
    ({"controller": {"dtt": 0.01}}, "dtt"),
    ({"planner": {"keep": 0}}, "keep"),
    ({"objects": [{"name": "cup", "shape": "cone", "size": [1], "pos": [0, 0, 0]}]}, "objects[0].shape"),
    ({"colour": "red"}, "colour"),
])
def test_a_malformed_scenario_names_the_file_and_the_field(change, fragment):
    with pytest.raises(ConfigError) as info:
        scenario(**change)
    assert "mine.toml" in str(info.value) and fragment in str(info.value)


def test_a_path_through_an_obstacle_is_detoured_around_it():
    end = [0.50, 0.35, 1.10]
    box = {"name": "box", "shape": "box", "pos": list(0.5 * (np.array(HOME) + end)), "size": [0.015] * 3}
    leg = {"waypoints": [HOME, end]}
    straight = scenario(scene={"obstacles": [box]}, phases=[{"name": "reach", "left": leg}])
    detoured = scenario(scene={"obstacles": [box]}, phases=[{"name": "reach", "left": {**leg, "detour": True}}])
    centre = np.array(box["pos"])
    near = np.linalg.norm(straight.phases[0].paths["left"].position - centre, axis=1).min()
    far = np.linalg.norm(detoured.phases[0].paths["left"].position - centre, axis=1).min()
    assert near < 0.005 and far > 0.015 + 0.05
    assert len(detoured.resolved()["phases"][0]["left"]["waypoints"]) > 2  # the via points are what is repeated


def test_shipped_scenarios_load_and_are_found_by_name(tmp_path):
    shipped = shipped_scenarios()
    assert {"obstacle_reach"} <= set(shipped)
    for name, path in shipped.items():
        assert load_scenario(path).name == name
        assert find_scenario(name) == path
    with pytest.raises(InputError, match="shipped"):
        find_scenario("no_such_scenario")
    with pytest.raises(InputError, match="no such file"):
        find_scenario(str(tmp_path / "missing.toml"))
