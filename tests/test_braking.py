"""wbc.braking: the brakeable-step root and the stop-excursion bound, against their Python code and the former
NumPy formulas of the joint limits, the obstacle rows and the smoother (kept here as references)."""

from __future__ import annotations

import numpy as np
import pytest

from wbc.braking import brakeable_step, stop_reach
from wbc.smoothing import Smoother


def joint_limit_root(D: np.ndarray, half_b: np.ndarray, k_quarter: np.ndarray) -> np.ndarray:
    """The former ``JointLimitConstraint.compute_bounds`` root, k/4 = 1/(2 a_b dt²)."""
    step = half_b * half_b
    step += k_quarter * D
    np.sqrt(step, out=step)
    step += half_b
    return D / step


def obstacle_root(g: np.ndarray, half_b: np.ndarray, w: np.ndarray) -> np.ndarray:
    """The former ``ObstacleConstraint.compute_qp_inequalities`` root."""
    root = np.sqrt(g / w)
    np.hypot(half_b, root, out=root)
    root += half_b
    return g / root


def former_stop_reach(v: np.ndarray, a: np.ndarray, a_max: np.ndarray, j: np.ndarray) -> np.ndarray:
    a = np.abs(a)
    peak = a * a * (0.5 / j) + np.abs(v)
    return (a * (1.5 / j) + 1.5 * a_max / j + peak * (1.5 / a_max)) * peak


def cases(seed: int, n: int = 500) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    D = 10.0 ** rng.uniform(-12, 0, n)
    D[:5] = 0.0
    half_b = 0.5 + 10.0 ** rng.uniform(-6, 2, n)
    w = 10.0 ** rng.uniform(-9, -2, n)
    return D, half_b, w


@pytest.mark.parametrize("seed", range(3))
def test_brakeable_step_is_the_root_and_matches_the_former_formulas(seed):
    D, half_b, w = cases(seed)
    u = brakeable_step(D, half_b, w, np.empty(D.size))
    np.testing.assert_array_equal(u, brakeable_step.py_func(D, half_b, w, np.empty(D.size)))
    for former in (joint_limit_root(D, half_b, 1.0 / w), obstacle_root(D, half_b, w)):
        np.testing.assert_allclose(u, former, rtol=1e-12, atol=0.0)
    # u²/w + 2b·u = D, and the bounds below D/(2b) and √(w D)
    np.testing.assert_allclose(u * u / w + 2.0 * half_b * u, D, rtol=1e-12, atol=1e-300)
    assert np.all(u >= 0.0) and np.all(u <= D / (2.0 * half_b)) and np.all(u <= np.sqrt(w * D))
    assert np.all(u[:5] == 0.0)


def test_brakeable_step_writes_in_place():
    D, half_b, w = cases(7, 20)
    expected = brakeable_step(D, half_b, w, np.empty(D.size))
    out = D.copy()
    assert brakeable_step(out, half_b, w, out) is out
    np.testing.assert_array_equal(out, expected)


def test_stop_reach_matches_the_former_formula_and_bounds_the_stop():
    rng = np.random.default_rng(4)
    n = 6
    v_max, a_max, j = np.full(n, 2.0), rng.uniform(1.0, 8.0, n), rng.uniform(5.0, 80.0, n)
    sm = Smoother(0.01, v_max, a_max, j)
    for _ in range(50):
        v, a = rng.uniform(-2.0, 2.0, n), rng.uniform(-1.0, 1.0, n) * a_max
        args = (v, a, 0.5 / j, 1.5 / j, 1.5 / a_max, 1.5 * a_max / j)
        reach = stop_reach(*args, np.empty(n))
        np.testing.assert_array_equal(reach, stop_reach.py_func(*args, np.empty(n)))
        np.testing.assert_allclose(reach, former_stop_reach(v, a, a_max, j), rtol=1e-12, atol=0.0)
        sm.reset(np.zeros(n), v)
        sm.acceleration = a.copy()
        np.testing.assert_allclose(sm.stop_reach(), reach, rtol=1e-12, atol=0.0)
        path = sm.stop_path(200)
        travelled = np.abs(np.diff(path, axis=0)).sum(axis=0)
        assert np.all(travelled <= reach)
