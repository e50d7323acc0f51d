"""With the alignment task on and a direction the arm can reach (lateral or vertical: method.md 7 static
ceiling), the plain similarity index reaches >= 0.95 with anisotropy λ₂/λ₁ <= 0.8 while the hand holds its
target, from several start configurations."""

from __future__ import annotations

import numpy as np
import pytest

from wbc.analysis.similarity import major_axis, similarity_index
from wbc.controller import Controller
from wbc.controller_config import standard_constraints
from wbc.state import RobotState
from wbc.tasks import DampingTask, FrameTask, PostureTask
from wbc.tasks.ellipsoid_alignment import EllipsoidAlignmentTask

STARTS = 3
TICKS = 600


@pytest.mark.parametrize("direction", [(0.0, 1.0, 0.0), (0.0, 0.0, 1.0)], ids=["lateral", "vertical"])
def test_alignment_raises_similarity_while_the_hand_holds(robot, direction):
    direction = np.array(direction)
    rng = np.random.default_rng(1)
    for start in range(STARTS):
        q0 = robot.q_home.copy()
        if start:
            q0[3:] += rng.uniform(-0.08, 0.08, robot.nv - 3)
        robot.update(q0)
        hand = FrameTask(robot, "left", position_weight=1e3, orientation_weight=0.0, gain=0.1)
        hand.set_target_from_configuration(robot)
        goal = hand.p_world_target.copy()
        align = EllipsoidAlignmentTask(robot, "left", axis_weight=3.0, elongation_weight=3.0, gain=0.1)
        align.set_direction(direction)
        before = similarity_index(direction, major_axis(robot.hand_jacobian("left")[:3]).direction)
        tasks = [hand, align, PostureTask(robot, weight=1e-3, gain=0.05), DampingTask(robot, 0.3)]
        ctl = Controller(robot, tasks, standard_constraints(robot), dt=0.01)
        q, dq = q0.copy(), np.zeros_like(q0)
        for k in range(TICKS):
            cmd = ctl.tick(RobotState(t=0.01 * k, q=q, dq=dq))
            q, dq = cmd.q, cmd.dq
        robot.update(q)
        axis = major_axis(robot.hand_jacobian("left")[:3], direction)
        S = similarity_index(direction, axis.direction)
        assert S >= 0.95 and S > before, f"start {start}: S = {S:.3f} (from {before:.3f})"
        assert axis.anisotropy <= 0.8, f"start {start}: λ2/λ1 = {axis.anisotropy:.3f}"
        assert np.linalg.norm(robot.position(hand.frame) - goal) < 1e-3
        assert ctl.failures == 0
        diag = ctl.tick(RobotState(t=0.01 * TICKS, q=q, dq=dq)).diagnostics  # tick 601: a diagnostics tick
        assert diag["similarity"][align.name]["S"] == pytest.approx(S, abs=0.02)
