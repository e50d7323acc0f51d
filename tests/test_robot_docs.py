"""The joint table of robots/humanoid15/README.md is the model's: names, order, limits."""

from __future__ import annotations

import numpy as np


def test_readme_joint_table_matches_the_model(robot):
    text = (robot.description.directory / "README.md").read_text()
    rows = [line.split("|")[1:-1] for line in text.splitlines() if line.startswith("| ") and "`" in line
            and line.split("|")[1].strip().isdigit()]
    assert [int(r[0]) for r in rows] == list(range(robot.nq))
    assert [r[1].strip().strip("`") for r in rows] == list(robot.joint_names)
    for i, r in enumerate(rows):
        limits = r[4].strip()
        if limits == "unbounded":
            assert np.isinf(robot.limits.q_min[i]) and np.isinf(robot.limits.q_max[i])
        else:
            lo, hi = (float(x) for x in limits.strip("[]").split(","))
            assert (lo, hi) == (robot.limits.q_min[i], robot.limits.q_max[i])
        assert float(r[5]) == robot.limits.velocity[i]
        assert float(r[6]) == robot.limits.acceleration[i]
        assert float(r[7]) == robot.limits.jerk[i]
