"""Joint-limit and obstacle penalties (wbc/analysis/penalties.py; P eqs 12-23, method.md 3-5)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.conftest import central_difference
from wbc.analysis.penalties import (
    WEIGHT_CAP,
    PenaltyParameters,
    directional_joint_limit_weights,
    directional_obstacle_weights,
    in_collision,
    joint_limit_criterion,
    joint_limit_factor,
    joint_limit_gradient,
    motion_joint_limit_weights,
    motion_obstacle_weights,
    obstacle_diagnostic,
    obstacle_potential,
    obstacle_potential_derivative,
    obstacle_potential_gradient,
    penalties,
)
from wbc.errors import InputError

Q_MIN = np.array([-2.6, -0.3, -1.5, -1.3, -1.2, -0.8, -np.inf])
Q_MAX = np.array([0.8, 1.6, 1.5, 1.5, 1.2, 0.8, np.inf])
MID = np.append(0.5 * (Q_MIN[:-1] + Q_MAX[:-1]), 0.3)

fraction = st.floats(0.01, 0.99)


def q_at(fractions: np.ndarray) -> np.ndarray:
    """Joint positions at fractions of the range (the unbounded last joint at fraction*10 - 5)."""
    return np.append(Q_MIN[:-1] + fractions[:-1] * (Q_MAX[:-1] - Q_MIN[:-1]), 10 * fractions[-1] - 5)


# -- joint limits --------------------------------------------------------------------------------------

def test_mid_range_is_neutral():
    np.testing.assert_allclose(joint_limit_criterion(MID, Q_MIN, Q_MAX), 1.0)
    np.testing.assert_allclose(joint_limit_gradient(MID, Q_MIN, Q_MAX), 0.0, atol=1e-12)
    for w in directional_joint_limit_weights(MID, Q_MIN, Q_MAX):
        np.testing.assert_allclose(w, 1.0)
    np.testing.assert_allclose(motion_joint_limit_weights(MID, None, Q_MIN, Q_MAX), 1.0)
    assert joint_limit_factor(MID, Q_MIN, Q_MAX, k=50) == pytest.approx(1.0)
    # Simox's un-normalised factor is far below 1 at mid-range (method.md 4): 1 - exp(-50 / 4^6).
    assert joint_limit_factor(MID, Q_MIN, Q_MAX, k=50, normalize=False) == pytest.approx(1 - np.exp(-50 / 4**6))


@settings(max_examples=60, deadline=None)
@given(st.lists(fraction, min_size=7, max_size=7))
def test_joint_limit_gradient_matches_finite_differences(fractions):
    q = q_at(np.array(fractions))
    fd = central_difference(lambda x: joint_limit_criterion(x, Q_MIN, Q_MAX).sum(), q, h=1e-7)
    np.testing.assert_allclose(joint_limit_gradient(q, Q_MIN, Q_MAX), fd, rtol=1e-5, atol=1e-5)


def test_unbounded_joint_is_never_penalised():
    q = MID.copy()
    for value in (-1e6, 0.0, 1e6):
        q[-1] = value
        assert joint_limit_criterion(q, Q_MIN, Q_MAX)[-1] == 1.0
        assert joint_limit_gradient(q, Q_MIN, Q_MAX)[-1] == 0.0
        w_minus, w_plus = directional_joint_limit_weights(q, Q_MIN, Q_MAX)
        assert w_minus[-1] == w_plus[-1] == 1.0
        assert joint_limit_factor(q, Q_MIN, Q_MAX) == pytest.approx(1.0)


def test_weights_grow_monotonically_toward_the_nearer_limit_only():
    lo, hi = np.array([-1.0]), np.array([2.0])
    up = np.linspace(0.5, 2.0 - 1e-9, 400)      # mid-range to the upper limit
    down = np.linspace(0.5, -1.0 + 1e-9, 400)   # mid-range to the lower limit
    w_up = np.array([directional_joint_limit_weights(np.array([x]), lo, hi) for x in up])[:, :, 0]
    w_down = np.array([directional_joint_limit_weights(np.array([x]), lo, hi) for x in down])[:, :, 0]
    # Upper half: only positive motion (toward the upper limit) is penalised, and more so nearer it.
    np.testing.assert_array_equal(w_up[1:, 0], 1.0)
    assert np.all(np.diff(w_up[:, 1]) > 0) and w_up[-1, 1] > 1e8
    np.testing.assert_array_equal(w_down[1:, 1], 1.0)
    assert np.all(np.diff(w_down[:, 0]) > 0) and w_down[-1, 0] > 1e8
    factor = [joint_limit_factor(np.array([x]), lo, hi, k=5) for x in up]
    assert np.all(np.diff(factor) < 0) and factor[-1] < 1e-7
    pen = penalties(w_up[:, 1])
    assert pen[0] == 1.0 and np.all(np.diff(pen) < 0) and pen[-1] < 1e-4


@pytest.mark.parametrize("q", [-1.0, 2.0, -5.0, 7.0, -1.0 + 1e-12, 2.0 - 1e-13])
def test_at_and_beyond_a_limit_everything_is_finite(q):
    lo, hi, x = np.array([-1.0]), np.array([2.0]), np.array([q])
    values = [joint_limit_criterion(x, lo, hi), joint_limit_gradient(x, lo, hi),
              *directional_joint_limit_weights(x, lo, hi), motion_joint_limit_weights(x, None, lo, hi)]
    for v in values:
        assert np.all(np.isfinite(v))
    g = joint_limit_gradient(x, lo, hi)[0]
    assert abs(g) == WEIGHT_CAP and np.sign(g) == np.sign(q - 0.5)
    factor = joint_limit_factor(x, lo, hi, k=50)
    assert 0.0 <= factor < 1e-7
    assert 0.0 < penalties(1.0 + abs(g)) <= 1e-5


def test_motion_weights_follow_the_previous_velocity():
    lo, hi = np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    q = np.array([0.8, 0.8])  # both in the upper half
    weight = 1.0 + abs(joint_limit_gradient(q, lo, hi)[0])
    w = motion_joint_limit_weights(q, np.array([0.1, -0.1]), lo, hi)
    np.testing.assert_allclose(w, [weight, 1.0])  # toward the limit, away from it
    np.testing.assert_allclose(motion_joint_limit_weights(q, None, lo, hi), [weight, weight])
    np.testing.assert_allclose(motion_joint_limit_weights(q, np.zeros(2), lo, hi), [weight, weight])


def test_bad_bounds_and_positions_are_rejected():
    with pytest.raises(InputError, match="q_min"):
        joint_limit_gradient(np.zeros(2), np.array([0.0, 1.0]), np.array([1.0, 1.0]))
    with pytest.raises(InputError, match=r"q\[1\] = nan"):
        directional_joint_limit_weights(np.array([0.0, np.nan]), -np.ones(2), np.ones(2))


# -- obstacles -----------------------------------------------------------------------------------------

@settings(max_examples=60, deadline=None)
@given(st.floats(0.002, 1.0), st.floats(0.0, 60.0), st.floats(0.0, 3.0), st.floats(0.1, 5.0))
def test_potential_derivative_matches_finite_differences(d, alpha, beta, rho):
    h = 1e-6 * d
    fd = (obstacle_potential(d + h, rho, alpha, beta) - obstacle_potential(d - h, rho, alpha, beta)) / (2 * h)
    round_off = 1e-9 * obstacle_potential(d, rho, alpha, beta) / d  # ~ f·eps/h
    assert obstacle_potential_derivative(d, rho, alpha, beta) == pytest.approx(fd, rel=1e-5, abs=round_off)


def test_potential_is_monotonic_finite_and_vanishes_far_away():
    d = np.linspace(-0.1, 2.0, 2001)
    f = obstacle_potential(d)
    assert np.all(np.isfinite(f)) and np.all(np.diff(f[d > 1e-6]) < 0)
    assert obstacle_potential(np.inf) == 0.0 and obstacle_potential_derivative(np.inf) == 0.0
    assert np.all(np.isfinite(obstacle_potential_derivative(np.array([-1.0, 0.0, 1e-300]))))
    assert obstacle_potential(0.05, d_min=0.05) == obstacle_potential(1e-6)  # d_min offset, clamped


def test_potential_gradient_and_weights_match_finite_differences():
    # d_p(θ) = smooth functions of θ; their Jacobian rows feed the combined potential gradient.
    rng = np.random.default_rng(0)
    A, b = rng.normal(size=(3, 5)) * 0.05, np.array([0.05, 0.12, 0.3])

    def distances(theta):
        return b + A @ np.sin(theta)

    for _ in range(10):
        theta = rng.uniform(-0.5, 0.5, 5)
        jac = A * np.cos(theta)
        grad = obstacle_potential_gradient(distances(theta), jac)
        fd = central_difference(lambda t: obstacle_potential(distances(t)).sum(), theta, h=1e-7)
        np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-6)
        o_minus, o_plus = directional_obstacle_weights(distances(theta), jac)
        # Positive motion that raises the potential (closes a gap) is penalised, never both directions.
        np.testing.assert_allclose(np.maximum(o_minus, o_plus), 1 + np.abs(grad))
        np.testing.assert_array_equal(o_plus > 1, grad > 0)
        np.testing.assert_array_equal(o_minus > 1, grad < 0)


def test_single_pair_reading_of_eq22():
    # Positive motion of joint 0 closes the gap (∂d/∂θ0 < 0), of joint 1 opens it, joint 2 does nothing.
    jac = np.array([[-0.4, 0.3, 0.0]])
    o_minus, o_plus = directional_obstacle_weights(np.array([0.05]), jac)
    fprime = obstacle_potential_derivative(0.05)
    np.testing.assert_allclose(o_plus, [1 + abs(fprime) * 0.4, 1.0, 1.0])
    np.testing.assert_allclose(o_minus, [1.0, 1 + abs(fprime) * 0.3, 1.0])
    far_minus, far_plus = directional_obstacle_weights(np.array([2.0]), jac)
    np.testing.assert_allclose(far_minus, 1.0, atol=1e-30)
    np.testing.assert_allclose(far_plus, 1.0, atol=1e-30)


def test_obstacle_weights_grow_without_bound_as_the_gap_closes_and_stay_finite():
    jac = np.array([[-0.5, 0.2]])
    gaps = np.geomspace(1.0, 1e-9, 200)
    o_plus = np.array([directional_obstacle_weights(np.array([d]), jac)[1][0] for d in gaps])
    assert np.all(np.diff(o_plus) >= 0) and o_plus[-1] > 1e10 / 2 and np.all(o_plus <= WEIGHT_CAP)
    for d in (0.0, -0.01):
        o_minus, o_plus = directional_obstacle_weights(np.array([d]), jac)
        assert np.all(np.isfinite(o_minus)) and np.all(np.isfinite(o_plus))
        assert in_collision(np.array([d]))
    assert not in_collision(np.array([0.01])) and not in_collision(np.zeros(0))
    assert in_collision(np.array([0.01]), d_min=0.02)


def test_no_obstacles_means_no_obstacle_penalty():
    o_minus, o_plus = directional_obstacle_weights(np.zeros(0), np.zeros((0, 4)))
    np.testing.assert_array_equal(o_minus, 1.0)
    np.testing.assert_array_equal(o_plus, 1.0)
    assert obstacle_diagnostic(o_minus, o_plus) == 1.0


def test_motion_obstacle_weights():
    grad = np.array([2.0, -3.0, 0.0])
    np.testing.assert_allclose(motion_obstacle_weights(grad, np.array([1.0, 1.0, 1.0])), [3.0, 1.0, 1.0])
    np.testing.assert_allclose(motion_obstacle_weights(grad, None), [3.0, 4.0, 1.0])


@pytest.mark.parametrize("field", ["k", "rho", "alpha", "beta", "d_min", "kappa_rot"])
def test_parameters_are_validated(field):
    with pytest.raises(InputError, match=field):
        PenaltyParameters(**{field: -1.0})
    with pytest.raises(InputError, match=field):
        PenaltyParameters(**{field: float("nan")})


def _old_constraint_metric(q, lo, hi, last, observed):
    """The joint-limit constraint's own NumPy copy of the Chan–Dubey weights, as it was before the kernel
    (kept here as the reference the kernel must match within round-off)."""
    eps = np.minimum(1e-10, 0.25 * (hi - lo))
    q = np.minimum(np.maximum(q, lo + eps), hi - eps)
    g = (hi - lo) ** 2 * (2 * q - hi - lo) / (2 * (hi - q) * (q - lo)) ** 2
    w = 1.0 + np.minimum(np.abs(g), 1e10)
    if observed:
        w[last * (q - 0.5 * (lo + hi)) < -1e-12] = 1.0
    return w


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1), st.booleans())
def test_the_chan_dubey_kernel_is_its_python_code_and_the_old_constraint_copy(seed, observed):
    """The compiled kernel equals its own Python code to the last bits, and the constraint's former NumPy copy
    within 1e-12, on joints anywhere in (and beyond) their ranges, at rest, resting by round-off, moving either
    way."""
    from wbc.analysis.penalties import chan_dubey_weights

    rng = np.random.default_rng(seed)
    n = 12
    lo = rng.uniform(-3.0, 0.0, n)
    hi = lo + rng.uniform(1e-3, 4.0, n)
    q = rng.uniform(lo - 0.1, hi + 0.1)
    q[:2] = lo[:2] + rng.uniform(0, 1e-9, 2)  # at a limit
    last = rng.choice([-1.0, 1.0], n) * rng.choice([0.0, 1e-20, 1e-3], n)
    compiled = chan_dubey_weights(q, lo, hi, last, observed, np.empty(n))
    # LLVM may contract a*b + c into one fused multiply-add: the compiled code agrees to the last few bits
    np.testing.assert_allclose(compiled, chan_dubey_weights.py_func(q, lo, hi, last, observed, np.empty(n)),
                               rtol=1e-14, atol=0)
    np.testing.assert_allclose(compiled, _old_constraint_metric(q, lo, hi, last, observed), rtol=1e-12)
    velocity = last if observed else None
    np.testing.assert_allclose(compiled, motion_joint_limit_weights(q, velocity, lo, hi), rtol=1e-14, atol=0)


def _old_obstacle_metric(d, jac, rho, alpha, beta, d_min, last):
    """The obstacle constraint's former NumPy copy of P eqs 19-22 (the reference the kernels must match)."""
    d_eff = np.maximum(d - d_min, 1e-6)
    grad = (-rho * np.exp(-alpha * d_eff) * d_eff**-beta * (alpha + beta / d_eff)) @ jac
    weight = np.minimum(1.0 + np.abs(grad), 1e10)
    if last is not None:
        weight[last * grad < -1e-12] = 1.0
    return weight


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1), st.booleans(), st.sampled_from([1.0, 2.0]))
def test_the_obstacle_kernels_are_their_python_code_and_the_old_constraint_copy(seed, observed, beta):
    """``obstacle_gradient`` and ``motion_weights_from_gradient`` compiled equal their Python code to the last bits,
    and the constraint's former NumPy copy within 1e-12 relative, for pairs near, touching, far and beyond the
    cutoff (inf), and joints at rest, resting by round-off or moving either way."""
    from wbc.analysis.penalties import motion_weights_from_gradient, obstacle_gradient

    rng = np.random.default_rng(seed)
    pairs, n = 7, 11
    d = rng.choice([1e-9, 0.005, 0.03, 0.2, np.inf], pairs) * rng.uniform(0.5, 1.5, pairs)
    jac = rng.normal(size=(pairs, n))
    last = rng.choice([-1.0, 1.0], n) * rng.choice([0.0, 1e-20, 1e-3], n) if observed else None
    rho, alpha, d_min = rng.uniform(0.5, 2.0), rng.uniform(5.0, 60.0), rng.choice([0.0, 0.01])
    grad = obstacle_gradient(d, jac, rho, alpha, beta, d_min, np.empty(n))
    python = obstacle_gradient.py_func(d, jac, rho, alpha, beta, d_min, np.empty(n))
    np.testing.assert_allclose(grad, python, rtol=0, atol=1e-13 * max(np.abs(python).max(), 1.0))  # FMA bits
    step = last if observed else np.zeros(n)
    weights = motion_weights_from_gradient(grad, step, observed, np.empty(n))
    np.testing.assert_allclose(weights, motion_weights_from_gradient.py_func(grad, step, observed, np.empty(n)),
                               rtol=1e-14, atol=0)
    np.testing.assert_allclose(weights, _old_obstacle_metric(d, jac, rho, alpha, beta, d_min, last), rtol=1e-12)
