"""The static ceiling S* (method.md 7) against a brute-force search, and the gradients it is searched with.

Brute force: on the left arm's first 4 joints (shoulder pitch, roll, upper-arm yaw, elbow; the wrist fixed) the
configurations with the hand at p form a curve (3 equations, 4 unknowns). It is sampled by a grid over each
shoulder joint in turn, solving the other 3 by position IK at every grid value; a grid over one joint samples
the curve finely where the curve runs along that joint, so the union of the three grids samples all of it
(the elbow angle is constant along the curve: it fixes the shoulder-hand distance).
"""

from __future__ import annotations

import numpy as np
import pytest

from tests.conftest import central_difference
from wbc.ceiling import maximise_similarity, static_ceiling
from wbc.errors import InputError
from wbc.ik import HandProblem, solve_ik

FOUR = (0, 1, 2, 3)  # the arm chain's shoulder pitch, shoulder roll, upper-arm yaw, elbow pitch
GRID = 101  # values per grid joint


def _four_joint_problem(robot, arm_q: list[float]) -> tuple[HandProblem, np.ndarray]:
    q0 = robot.q_home.copy()
    q0[robot.chain_indices("left", "arm")[:4]] = arm_q
    robot.update(q0)
    return HandProblem(robot, "left", q0, "arm", joints=FOUR), robot.position(robot.hand_frame("left")).copy()


def _curve(robot, problem: HandProblem, p: np.ndarray) -> np.ndarray:
    """The brute-force samples (n, 4) of the configurations with the hand at p (module docstring)."""
    points: list[np.ndarray] = []
    for g in (0, 1, 2):
        rest = [j for j in FOUR if j != g]
        previous: list[np.ndarray] = []
        for value in np.linspace(problem.lower[g], problem.upper[g], GRID):
            x_fixed = problem.x(problem.q_fixed)
            x_fixed[g] = value
            three = HandProblem(robot, "left", problem.q(x_fixed), "arm", joints=rest)
            found: list[np.ndarray] = []
            for seed in [*previous, problem.x(problem.q_fixed)]:
                ik = solve_ik(three, p, seed[rest], tolerance=1e-7, max_evaluations=50)
                x = problem.x(ik.q)
                if ik.success and all(np.abs(x - f).max() > 1e-3 for f in found):
                    found.append(x)
            points += found
            previous = found
    return np.array(points)


# (the arm's first 4 joints putting the hand at p, the desired axes): in the first, the optimum of the lateral
# axes lies on the shoulder roll's lower limit; in the second, the forward axis's optimum lies in a narrow
# region at the upper-arm yaw's lower limit that 6 random starts miss (S* 0.460 instead of 0.601).
CASES = [([0.3, 0.3, 0.2, -0.8], ([1.0, 0.0, 0.0], [0.5, 0.5, 0.7])),
         ([-0.3, 0.5, -0.3, -0.6], ([1.0, 0.0, 0.0], [0.0, 1.0, 0.0]))]


@pytest.mark.parametrize(("arm_q", "axes"), CASES)
def test_ceiling_matches_a_brute_force_search_of_the_null_space_curve(robot, arm_q, axes):
    problem, p = _four_joint_problem(robot, arm_q)
    curve = _curve(robot, problem, p)
    assert len(curve) > 100
    for axis in axes:
        problem.set_axis(axis)
        S = np.array([problem.evaluate(x).S for x in curve])
        best = float(S.max())
        ceiling = static_ceiling(problem, np.zeros(1), p[None], np.array([axis]), random_starts=20)
        assert ceiling.s_ceiling[0] == pytest.approx(best, abs=5e-3), axis
        for opt in ceiling.optima[0]:  # on the path, inside the box: never better than the feasible set allows
            assert opt.S <= best + 1e-3
            assert np.all((problem.lower <= opt.x) & (opt.x <= problem.upper))
            np.testing.assert_allclose(problem.evaluate(opt.x).position, p, atol=1e-4)
        local = maximise_similarity(problem, p, curve[int(S.argmax())])
        assert local is not None and best - 1e-6 <= local.S <= best + 1e-3


def test_hand_problem_joints_must_be_positions_within_the_chain(robot):
    assert HandProblem(robot, "left", robot.q_home, "arm", joints=[3, 0]).columns.tolist() == [16, 13]
    for joints in ([5], [0, 0], [], [-1], [0.5]):
        with pytest.raises(InputError, match="joints"):
            HandProblem(robot, "left", robot.q_home, "arm", joints=joints)


def test_alignment_and_elongation_gradients_match_finite_differences(robot):
    q = robot.q_from_dict({"hip_yaw": 0.1, "left_shoulder_pitch": -0.4, "left_shoulder_roll": 0.3,
                           "left_upper_arm_yaw": 0.2, "left_elbow_pitch": -0.9, "left_wrist_pitch": 0.3})
    problem = HandProblem(robot, "left", q)
    x = problem.x(q)
    for axis in ([0.0, 1.0, 0.0], [0.3, -0.5, 0.8]):
        problem.set_axis(axis)
        ev = problem.evaluate(x)
        de, drho = ev.de.copy(), ev.drho.copy()
        np.testing.assert_allclose(de, central_difference(lambda y: problem.evaluate(y).e, x), atol=1e-6)
        np.testing.assert_allclose(drho, central_difference(lambda y: problem.evaluate(y).rho, x), atol=1e-6)
        assert np.abs(de).max() > 1e-3 and np.abs(drho).max() > 1e-3  # not trivially zero


def test_clearance_and_its_gradient_match_the_scene_distances(robot, table_scene):
    # the right hand off the home pose, where its capsule lies parallel to the table top (a kink of the distance)
    q = robot.q_from_dict({"left_shoulder_pitch": -0.3, "left_shoulder_roll": 0.2, "left_elbow_pitch": -0.6,
                           "right_elbow_pitch": -0.4, "right_wrist_pitch": 0.3})
    problem = HandProblem(robot, "left", q, scene=table_scene, d_min=0.02)
    x = problem.x(q)
    ev = problem.evaluate(x)
    clearance, gradient = ev.clearance.copy(), ev.dclearance.copy()
    distances = table_scene.pair_distances(q)
    np.testing.assert_allclose(clearance, np.minimum(distances, table_scene.cutoff) - 0.02, atol=1e-9)
    near = np.flatnonzero(distances < table_scene.cutoff - 0.05)  # unclipped for every step of the difference
    assert near.size >= 3 and np.isin(table_scene.obstacle_pairs, near).any()
    numeric = central_difference(lambda y: table_scene.pair_distances(problem.q(y))[near], x, h=1e-6)
    np.testing.assert_allclose(gradient[near], numeric, atol=1e-5)
    assert np.abs(gradient[near]).max() > 0.1
