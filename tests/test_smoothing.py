"""Ruckig smoother: moving targets tracked without stop-and-go, limits held, braking, the position filter."""

from __future__ import annotations

import numpy as np
import pytest

from wbc.errors import ConfigError
from wbc.smoothing import Smoother

DT = 0.01
V, A, J = np.array([2.0, 1.0]), np.array([8.0, 4.0]), np.array([80.0, 40.0])


def test_moving_target_is_followed_without_stop_and_go():
    sm = Smoother(DT, V, A, J)
    sm.reset(np.zeros(2))
    speeds = []
    for k in range(300):
        target = np.array([1.0, 0.5]) * (0.6 + 0.3 * np.sin(0.02 * k))  # a target velocity that changes every tick
        sm.follow(target)
        speeds.append(sm.velocity.copy())
    speeds = np.array(speeds)
    wanted = np.array([1.0, 0.5]) * (0.6 + 0.3 * np.sin(0.02 * np.arange(300)))[:, None]
    assert np.max(np.abs(speeds[30:] - wanted[30:])) < 0.01  # tracking after the jerk-limited start
    assert np.all(speeds[30:] > 0.1)  # no stop-and-go while the target moves
    steps = np.diff(speeds, axis=0) / DT
    assert np.all(np.abs(steps) <= A + 1e-9) and np.all(np.abs(speeds) <= V + 1e-12)


def test_track_reaches_a_fixed_target_state():
    sm = Smoother(DT, V, A, J)
    sm.reset(np.zeros(2))
    for _ in range(200):
        sm.track(np.array([0.3, -0.2]), np.zeros(2))
    np.testing.assert_allclose(sm.position, [0.3, -0.2], atol=1e-9)


def test_brake_stops_within_limits():
    sm = Smoother(DT, V, A, J)
    sm.reset(np.zeros(2), np.array([1.5, -0.8]))
    previous = sm.velocity.copy()
    for _ in range(100):
        sm.brake()
        assert np.all(np.abs(sm.velocity - previous) <= A * DT + 1e-9)
        previous = sm.velocity.copy()
    assert np.all(np.abs(sm.velocity) < 1e-9)


def test_position_filter_keeps_the_stop_inside_the_limits():
    sm = Smoother(DT, V, A, J)
    sm.reset(np.zeros(2))
    lower, upper = np.array([-np.inf, -0.1]), np.array([0.2, np.inf])
    braked = 0
    for _ in range(300):  # push both DoFs toward a limit at full speed
        braked += sm.follow(np.array([2.0, -1.0]), lower, upper).sum()
        assert sm.position[0] <= 0.2 + 1e-12 and sm.position[1] >= -0.1 - 1e-12
        low, high = sm.stop_extrema()
        assert high[0] <= 0.2 + 1e-9 and low[1] >= -0.1 - 1e-9
    assert braked > 0
    assert sm.position[0] == pytest.approx(0.2, abs=2e-3) and sm.position[1] == pytest.approx(-0.1, abs=2e-3)


def test_surely_inside_bound_is_conservative():
    """Whenever the closed-form excursion bound skips the exact stop, the exact stop stays strictly inside; a NaN
    state never passes the bound."""
    rng = np.random.default_rng(0)
    sm = Smoother(DT, V, A, J)
    lower, upper = np.array([-0.3, -np.inf]), np.array([0.3, 0.2])
    passed = 0
    for _ in range(500):
        sm.reset(rng.uniform(-0.25, 0.15, 2), rng.uniform(-1.0, 1.0, 2) * V)
        sm.acceleration = rng.uniform(-1.0, 1.0, 2) * A
        if sm._surely_inside(lower, upper):
            passed += 1
            low, high = sm.stop_extrema()
            assert np.all(low > lower) and np.all(high < upper)
    assert 0 < passed < 500
    sm.reset(np.zeros(2), np.array([np.nan, 0.0]))
    assert not sm._surely_inside(lower, upper)


def test_bad_limits_are_rejected():
    with pytest.raises(ConfigError, match="jerk"):
        Smoother(DT, V, A, np.array([80.0, 0.0]))


def test_stop_reach_bounds_the_stop_and_stop_path_ends_at_rest():
    rng = np.random.default_rng(5)
    sm = Smoother(DT, V, A, J)
    for _ in range(50):
        sm.reset(rng.uniform(0.5, 1, 2) * rng.choice([-1, 1], 2), rng.uniform(-V, V))  # away from 0
        for _ in range(int(rng.integers(1, 10))):  # some acceleration too
            sm.follow(rng.uniform(-V, V))
        low, high = sm.stop_extrema()
        reach = sm.stop_reach()
        assert np.all(sm.position - reach <= low) and np.all(high <= sm.position + reach)
        path = sm.stop_path()
        np.testing.assert_allclose(path[0], sm.position, atol=1e-12)  # from the current position
        dense = sm.stop_path(400)  # the extrema are the stop's own (ruckig 0.19 reported 0 as one, pitfalls.md)
        np.testing.assert_allclose(low, dense.min(axis=0), atol=1e-6)
        np.testing.assert_allclose(high, dense.max(axis=0), atol=1e-6)
        assert np.all(path >= low - 1e-12) and np.all(path <= high + 1e-12)
        end = path[-1]
        for _ in range(200):
            sm.brake()
        np.testing.assert_allclose(sm.position, end, atol=1e-9)  # to where braking stops


def test_guard_brakes_the_named_dofs_then_everything():
    """A guard that objects to DoF 0 makes it brake from its previous state; one that objects to any state makes
    the whole step the stop from the previous state."""
    sm = Smoother(DT, V, A, J)
    sm.reset(np.zeros(2), np.array([1.0, 0.5]))
    before = sm.position, sm.velocity, sm.acceleration
    braking = Smoother(DT, V, A, J)
    braking.reset(np.zeros(2), np.array([1.0, 0.5]))
    braking.brake()
    calls = []

    def first(smoother, start):
        calls.append(start.copy())
        return np.array([True, False]) if len(calls) == 1 else None

    stopped = sm.follow(np.array([2.0, 1.0]), guard=first)
    assert stopped.tolist() == [True, False] and len(calls) == 2
    np.testing.assert_array_equal(calls[0], before[0])
    assert sm.velocity[0] == pytest.approx(braking.velocity[0]) and sm.velocity[1] > 0.5  # DoF 1 still speeds up

    sm.reset(*before[:2])
    stopped = sm.follow(np.array([2.0, 1.0]), guard=lambda smoother, start: np.array([True, False]))
    assert stopped.all()
    np.testing.assert_allclose(sm.position, braking.position, atol=1e-15)
    np.testing.assert_allclose(sm.velocity, braking.velocity, atol=1e-15)
