"""Hyperoctant penalised Jacobians and the extended manipulability (wbc/analysis/extended.py, method.md 6)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.conftest import random_q
from wbc.analysis.extended import (
    conventional_and_proposed,
    conventional_manipulability,
    extended_manipulability,
    hyperoctant_signs,
    penalised_jacobians,
    translational_extended_manipulability,
)
from wbc.analysis.penalties import PenaltyParameters, simox_obstacle_rows
from wbc.configuration_report import chain_jacobian
from wbc.errors import InputError
from wbc.obstacles import load_obstacles
from wbc.scene import Scene

TABLE = Path(__file__).resolve().parents[2] / "scenarios" / "obstacles" / "table.toml"


def brute_force(J, pen_minus, pen_plus, rows_minus=None, rows_plus=None, r=None):
    """method.md 6 written out with plain loops: (Ĵ_k list, w_ext, C_ext)."""
    m, n = J.shape
    r = min(m, n) if r is None else r
    jacobians, ws, cs = [], [], []
    for k in range(2**m):
        J_hat = np.zeros((m, n))
        for i in range(m):
            s_i = -1.0 if (k >> i) & 1 else 1.0
            for j in range(n):
                joint_sign = 1.0 if J[i, j] >= 0 else -1.0
                pen = pen_plus[j] if s_i * joint_sign > 0 else pen_minus[j]
                row = 1.0
                if s_i > 0 and rows_plus is not None:
                    row = rows_plus[i, j]
                if s_i < 0 and rows_minus is not None:
                    row = rows_minus[i, j]
                J_hat[i, j] = J[i, j] * row * pen
        sigma = np.linalg.svd(J_hat, compute_uv=False)
        jacobians.append(J_hat)
        ws.append(np.prod(sigma[:r]))
        cs.append(sigma[r - 1] / sigma[0] if sigma[0] > 0 else 0.0)
    return np.array(jacobians), min(ws), min(cs)


def test_sign_patterns():
    s = hyperoctant_signs(6)
    assert s.shape == (64, 6) and len({tuple(row) for row in s}) == 64
    np.testing.assert_array_equal(s[0], 1.0)
    np.testing.assert_array_equal(s[1], [-1, 1, 1, 1, 1, 1])
    np.testing.assert_array_equal(s[0b100100], [1, 1, -1, 1, 1, -1])
    assert hyperoctant_signs(3).shape == (8, 3)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 9), st.booleans(), st.booleans())
def test_octants_match_the_brute_force_reference(seed, n, with_rows, with_zeros):
    rng = np.random.default_rng(seed)
    m = 6 if seed % 3 else 3
    J = rng.normal(size=(m, n))
    if with_zeros:
        J[rng.random((m, n)) < 0.3] = 0.0  # zero entries count as positive
    pen_minus, pen_plus = rng.uniform(0.05, 1.0, n), rng.uniform(0.05, 1.0, n)
    rows_minus = rng.uniform(0.1, 1.0, (m, n)) if with_rows else None
    rows_plus = rng.uniform(0.1, 1.0, (m, n)) if with_rows else None
    ref_jacobians, ref_w, ref_c = brute_force(J, pen_minus, pen_plus, rows_minus, rows_plus)
    np.testing.assert_allclose(penalised_jacobians(J, pen_minus, pen_plus, rows_minus, rows_plus), ref_jacobians,
                               rtol=1e-15, atol=0)
    ext = extended_manipulability(J, pen_minus, pen_plus, rows_minus=rows_minus, rows_plus=rows_plus)
    assert ext.manipulability == pytest.approx(ref_w, rel=1e-10, abs=1e-14)
    assert ext.inverse_condition_number == pytest.approx(ref_c, rel=1e-10, abs=1e-14)
    assert ext.octant_manipulability.shape == (2**m,)
    assert ext.octant_manipulability[ext.worst_octant] == ext.manipulability


def test_no_penalty_equals_conventional(robot):
    # Joints at mid-range and no obstacles: every octant is J itself.
    lo, hi = robot.limits.q_min, robot.limits.q_max
    q = np.where(np.isfinite(lo) & np.isfinite(hi), 0.5 * (np.nan_to_num(lo) + np.nan_to_num(hi)), 0.0)
    robot.update(q)
    for chain in ("left", "right", "relative"):
        J, cols = chain_jacobian(robot, chain)
        out = conventional_and_proposed(J, q[cols], lo[cols], hi[cols])
        for label in ("", "_translational"):
            conv, prop = out[f"conventional{label}"], out[f"proposed{label}"]
            assert prop["manipulability"] == pytest.approx(conv["manipulability"], rel=1e-12)
            assert prop["inverse_condition_number"] == pytest.approx(conv["inverse_condition_number"], rel=1e-12)
            assert conv["manipulability"] > 0
        assert out["joint_limit_factor"] == pytest.approx(1.0)


def test_extended_never_exceeds_conventional_on_the_robot(robot):
    scene = Scene(robot, load_obstacles(TABLE))
    rng = np.random.default_rng(11)
    params = PenaltyParameters()
    near_obstacle = 0
    for _ in range(80):
        q = random_q(robot, rng, margin=0.0)
        query = scene.query(q)
        active = query.active
        for chain in ("left", "relative"):
            J, cols = chain_jacobian(robot, chain)
            out = conventional_and_proposed(J, q[cols], robot.limits.q_min[cols], robot.limits.q_max[cols],
                                            query.distance[active], query.jacobian[np.ix_(active, cols)], params)
            for label in ("", "_translational"):
                conv, prop = out[f"conventional{label}"], out[f"proposed{label}"]
                assert prop["manipulability"] <= conv["manipulability"] * (1 + 1e-12)
            near_obstacle += int(max(out["o_plus"] + out["o_minus"]) > 1.01)
    assert near_obstacle > 20


def test_translational_uses_eight_octants():
    rng = np.random.default_rng(2)
    J = rng.normal(size=(6, 8))
    pen_minus, pen_plus = rng.uniform(0.2, 1, 8), rng.uniform(0.2, 1, 8)
    ext = translational_extended_manipulability(J, pen_minus, pen_plus)
    assert ext.octant_manipulability.shape == (8,)
    _, ref_w, ref_c = brute_force(J[:3], pen_minus, pen_plus)
    assert ext.manipulability == pytest.approx(ref_w) and ext.inverse_condition_number == pytest.approx(ref_c)


def test_kappa_rot_and_rank_options():
    rng = np.random.default_rng(3)
    J = rng.normal(size=(6, 5))
    ones = np.ones(5)
    w, _ = conventional_manipulability(J, kappa_rot=0.15)
    J_scaled = J.copy()
    J_scaled[3:] *= 0.15
    assert w == pytest.approx(np.prod(np.linalg.svd(J_scaled, compute_uv=False)))
    assert extended_manipulability(J, ones, ones, kappa_rot=0.15).manipulability == pytest.approx(w)
    w3, _ = conventional_manipulability(J, r=3)
    assert w3 == pytest.approx(np.prod(np.linalg.svd(J, compute_uv=False)[:3]))
    with pytest.raises(InputError, match="r = 6"):
        extended_manipulability(J, ones, ones, r=6)
    with pytest.raises(InputError, match="pen_minus"):
        extended_manipulability(J, ones[:4], ones)


def test_collision_zeroes_the_proposed_measures():
    rng = np.random.default_rng(4)
    J = rng.normal(size=(6, 8))
    q, lo, hi = np.zeros(8), -np.ones(8), np.ones(8)
    out = conventional_and_proposed(J, q, lo, hi, np.array([0.1, -0.002]), rng.normal(size=(2, 8)) * 0.1)
    assert out["in_collision"]
    assert out["proposed"]["manipulability"] == 0.0 and out["proposed"]["inverse_condition_number"] == 0.0
    assert out["conventional"]["manipulability"] > 0


def test_simox_rows_mode():
    rng = np.random.default_rng(5)
    J = rng.normal(size=(6, 4))
    grad = np.array([-0.3, 0.2, 0.0, 0.1])
    normal = np.array([0.6, -0.8, 0.0])  # toward the obstacle: +x and -y approach it
    rows_minus, rows_plus = simox_obstacle_rows(6, 0.05, normal, grad)
    np.testing.assert_array_equal(rows_minus[0], 1.0)
    assert np.all(rows_plus[0][grad != 0] < 1) and np.all(rows_minus[1][grad != 0] < 1)
    np.testing.assert_array_equal(rows_plus[1], 1.0)
    np.testing.assert_array_equal(rows_plus[3:], 1.0)
    np.testing.assert_array_equal(rows_minus[3:], 1.0)
    out = conventional_and_proposed(J, np.zeros(4), -np.ones(4), np.ones(4), np.array([0.05]), grad[None],
                                    obstacle_mode="simox_rows", normals=normal[None])
    _, ref_w, ref_c = brute_force(J, np.ones(4), np.ones(4), rows_minus, rows_plus)
    assert out["proposed"]["manipulability"] == pytest.approx(ref_w)
    assert out["proposed"]["inverse_condition_number"] == pytest.approx(ref_c)
    zero_minus, zero_plus = simox_obstacle_rows(6, 0.0, normal, grad)
    assert not zero_minus.any() and not zero_plus.any()
    with pytest.raises(InputError, match="obstacle_mode"):
        conventional_and_proposed(J, np.zeros(4), -np.ones(4), np.ones(4), obstacle_mode="rows")
