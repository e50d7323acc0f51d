"""Shared by the ``wbc tune`` tests: a scenario whose defaults are poor (obstacle_reach with heavy joint damping),
a one-parameter space, and the prepared stages of its shortened runs, planned once per session and copied into
each study's cache (so the workers load them rather than plan)."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import pytest

from wbc.scenario import find_scenario, load_scenario
from wbc.tune.conditions import Condition
from wbc.tune.objective import Evaluator
from wbc.tune.study import VALIDATION_RATE

DURATION = 0.3  # --duration of the test studies
SPACE = """
[tracking]
damping = { low = 0.1, high = 3.0, log = true }
"""


@pytest.fixture(scope="session")
def tuning_files(tmp_path_factory) -> tuple[Path, Path, Path]:
    """(scenario file, space file, a cache folder holding the stages of its nominal, screening and 500 Hz
    validation runs)."""
    root = tmp_path_factory.mktemp("tune")
    scenario = root / "heavy_damping.toml"
    text = find_scenario("obstacle_reach").read_text().replace('name = "obstacle_reach"', 'name = "heavy_damping"')
    scenario.write_text(text + "\n[tracking]\ndamping = 3.0\n")
    space = root / "space.toml"
    space.write_text(SPACE)
    cache = root / "cache"
    evaluator = Evaluator(load_scenario(scenario).shortened(DURATION), cache_dir=cache)
    evaluator.stages(evaluator.scenario)
    evaluator.stages(evaluator.scenario.shortened(0.3))  # the screening run (--prune-duration 0.3)
    evaluator.stages(Condition(seed=0, rate_hz=VALIDATION_RATE).apply(evaluator.scenario))  # the validation's
    return scenario, space, cache


def tune_command(scenario: Path, space: Path, out: Path, *extra: str) -> list[str]:
    """The ``wbc tune`` command line of a test study."""
    return [sys.executable, "-m", "wbc.cli", "tune", str(scenario), "--space", str(space), "--duration",
            str(DURATION), "--out", str(out), "--heartbeat", "1", *extra]


def with_cache(out: Path, cache: Path) -> Path:
    """``out`` with the session's prepared stages in its cache."""
    shutil.copytree(cache, out / "cache")
    return out
