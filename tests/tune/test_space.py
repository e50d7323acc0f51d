"""The search-space file: the default space, ranges and fixed values, and errors naming file, field and value."""

from __future__ import annotations

import optuna
import pytest

from wbc.errors import ConfigError
from wbc.fields import parse_toml
from wbc.scenario import find_scenario, load_scenario, with_overrides
from wbc.tune.conditions import RobustConfig
from wbc.tune.space import DEFAULT_SPACE, load_space, parse_space, scenario_values, tables


def test_default_space_covers_the_issue_and_its_defaults_run():
    space = load_space()
    names = {p.name for p in space.parameters}
    for name in ("tracking.hand_weight", "tracking.hand_gain", "tracking.damping", "tracking.posture_weight",
                 "tracking.axis_weight", "tracking.elongation_weight", "tracking.rho_target", "tracking.preview",
                 "controller.obstacles.influence_distance", "controller.obstacles.stop_distance",
                 "controller.obstacles.gain", "controller.penalty.k", "controller.penalty.rho",
                 "controller.penalty.alpha", "controller.penalty.beta", "controller.velocity_scale",
                 "controller.acceleration_scale"):
        assert name in names
    assert not next(p for p in space.parameters if p.name == "controller.penalty.k").varied
    # the [robust] table of the default file repeats the code's defaults
    assert RobustConfig.from_table(space.robust, space.source) == RobustConfig()
    # the scenario's own values lie inside every range, and a trial's values map onto a scenario
    scenario = load_scenario(find_scenario("obstacle_reach"))
    values = scenario_values(space, scenario.raw)
    for p in space.varied:
        assert p.low <= values[p.name] <= p.high, p.name
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=1))
    trial = study.ask()
    tuned = with_overrides(scenario, tables(space.suggest(trial)), "trial")
    assert tuned.tracking.hand_weight == trial.params["tracking.hand_weight"]
    assert tuned.controller.obstacles.gain == trial.params["controller.obstacles.gain"]
    assert isinstance(trial.params["tracking.preview"], int)


def test_ranges_log_int_and_fixed_values():
    space = parse_space(parse_toml("""
[tracking]
hand_weight = { low = 10.0, high = 1e4, log = true }
preview = { low = 0, high = 4 }
damping = 0.5
[controller.obstacles]
self_collision = false
[robust]
rates_hz = [100.0, 500.0]
""", "s.toml"), "s.toml")
    by = {p.name: p for p in space.parameters}
    assert by["tracking.hand_weight"].log and not by["tracking.hand_weight"].integer
    assert by["tracking.preview"].integer
    assert by["tracking.damping"].fixed == 0.5 and by["controller.obstacles.self_collision"].fixed is False
    assert RobustConfig.from_table(space.robust, "s.toml").rates_hz == (100.0, 500.0)
    assert tables(space.values_of({"tracking.hand_weight": 20.0, "tracking.preview": 2})) == {
        "tracking": {"hand_weight": 20.0, "preview": 2, "damping": 0.5}, "controller": {"obstacles": {
            "self_collision": False}}}


@pytest.mark.parametrize("text, words", [
    ("[tracking]\nhand_wieght = { low = 1.0, high = 2.0 }", ["s.toml", "tracking", "hand_wieght"]),
    ("[tracking]\nhand_gain = { low = 0.2, high = 0.1 }", ["s.toml", "tracking.hand_gain.high", "0.1"]),
    ("[tracking]\nhand_gain = { low = 0.0, high = 0.1, log = true }", ["tracking.hand_gain.low", "log"]),
    ("[tracking]\nhand_gain = { low = 0.1, high = 2.0 }", ["s.toml", "hand_gain", "2.0", "high of the range"]),
    ("[tracking]\nhand_gain = { low = 'a', high = 2.0 }", ["tracking.hand_gain.low", "'a'"]),
    ("[tracking]\nhand_gain = { low = 0.1, hi = 0.2 }", ["tracking.hand_gain", "hi"]),
    ("[controller]\nsolver = { low = 0.1, high = 0.2 }", ["controller.solver", "not a number field"]),
    ("[controller]\nsolver = 'fast'", ["s.toml", "solver", "'fast'"]),
    ("[tuning]\nx = 1", ["s.toml", "tuning"]),
    ("[tracking]\ndamping = 0.3", ["s.toml", "no parameter is varied"]),
    ("[tracking]\ndamping = { low = 0.1, high = 1.0 }\n[robust]\nlatency_ticks = [1, -1]",
     ["s.toml", "robust.latency_ticks[1]", "-1"]),
    ("[tracking]\ndamping = { low = 0.1, high = 1.0 }\n[robust]\nservo_kp = [1.2, 0.8]", ["robust.servo_kp"]),
    ("[tracking\n", ["s.toml", "invalid TOML"]),
])
def test_malformed_space_names_file_field_and_value(tmp_path, text, words):
    path = tmp_path / "s.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_space(path)
    message = str(info.value).replace(str(tmp_path) + "/", "")
    for word in words:
        assert word in message, message


def test_missing_space_file(tmp_path):
    with pytest.raises(ConfigError, match="no such file"):
        load_space(tmp_path / "none.toml")
    assert DEFAULT_SPACE.is_file()
