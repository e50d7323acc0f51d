"""The randomised conditions: seeded, within their ranges, applied to a scenario; noise and latency."""

from __future__ import annotations

import numpy as np

from wbc.run import initial_configuration
from wbc.scenario import find_scenario, load_scenario
from wbc.state import Command, RobotState
from wbc.tune.conditions import NOMINAL, Interference, RobustConfig, draw


def test_a_seed_gives_one_condition_within_the_ranges(robot):
    scenario = load_scenario(find_scenario("cup_pick"))
    config = RobustConfig()
    a, b, c = draw(3, config, robot, scenario), draw(3, config, robot, scenario), draw(4, config, robot, scenario)
    assert a == b and a != c
    for condition in (a, c):
        assert condition.rate_hz in config.rates_hz and condition.latency_ticks in config.latency_ticks
        assert all(abs(v) <= config.start_q + 1e-12 for v in condition.start_q.values())
        assert "base_x" not in condition.start_q
        assert config.servo_kp[0] <= condition.servo_kp <= config.servo_kp[1]
        assert np.all(np.abs(condition.path_offset) <= config.path_offset)
    moved = a.apply(scenario)
    assert moved.rate_hz == a.rate_hz and abs(moved.controller.dt - 1 / a.rate_hz) < 1e-15
    # every path moves by the one offset, inner waypoints also by their own; the ends stay continuous
    before, after = scenario.raw["phases"], moved.raw["phases"]
    offset = np.array(a.path_offset)
    for p0, p1 in zip(before, after, strict=True):
        for side in ("left", "right"):
            if "waypoints" in p0[side]:
                w0, w1 = np.array(p0[side]["waypoints"]), np.array(p1[side]["waypoints"])
                np.testing.assert_allclose(w1[[0, -1]], w0[[0, -1]] + offset, atol=1e-12)
                assert np.all(np.abs(w1[1:-1] - w0[1:-1] - offset) <= config.waypoint_jitter + 1e-12)
    np.testing.assert_allclose(moved.raw["objects"][0]["pos"][:2],
                               np.array(scenario.raw["objects"][0]["pos"][:2]) + offset[:2])
    q0, q1 = initial_configuration(scenario, robot), initial_configuration(moved, robot)
    assert 0 < np.abs(q1 - q0).max() <= config.start_q + 1e-12
    assert NOMINAL.apply(scenario) is scenario and NOMINAL.interference() is None


def test_interference_noise_and_latency():
    z = np.zeros(4)
    rng_a, rng_b = Interference(0.01, 0.1, 2, seed=5), Interference(0.01, 0.1, 2, seed=5)
    state = RobotState(0.0, z.copy(), z.copy())
    seen = rng_a.measure(state)
    np.testing.assert_array_equal(seen.q, rng_b.measure(state).q)  # seeded
    assert np.abs(seen.q).max() > 0 and np.array_equal(state.q, z)  # the true state is untouched
    commands = [Command(t=k * 0.01, q=np.full(4, k + 1.0), dq=np.ones(4)) for k in range(4)]
    out = [rng_a.deliver(c, RobotState(c.t, np.full(4, -1.0), z)) for c in commands]
    np.testing.assert_array_equal(out[0].q, -1.0)  # holding where it is until the first command arrives
    np.testing.assert_array_equal(out[1].dq, 0.0)
    assert out[2] is commands[0] and out[3] is commands[1]
