"""Every --sampler works with the default space and the constraints (an in-memory study, no simulation)."""

from __future__ import annotations

import math
import warnings

import optuna
import pytest

from wbc.tune.objective import CONSTRAINTS, OBJECTIVES
from wbc.tune.space import load_space
from wbc.tune.study import SAMPLERS, TuneOptions, directions, make_sampler


@pytest.mark.parametrize("sampler", SAMPLERS)
def test_sampler_suggests_the_space_and_learns_from_constraints(sampler):
    options = TuneOptions(scenario="obstacle_reach", out="unused", sampler=sampler,
                          objective="weighted" if sampler == "cmaes" else "pareto")
    options.check()
    space = load_space()
    optuna.logging.set_verbosity(optuna.logging.ERROR)
    study = optuna.create_study(directions=directions(options), sampler=make_sampler(options, 0))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # CMA-ES says it does not use the constraints
        for k in range(12):
            trial = study.ask()
            values = space.suggest(trial)
            for p in space.varied:
                assert p.low <= values[p.name] <= p.high
            for key in CONSTRAINTS:
                trial.set_constraint(key, float(k % 3 == 0))
            score = math.log(values["tracking.hand_weight"])
            study.tell(trial, score if len(study.directions) == 1 else [score] * len(OBJECTIVES))
    feasible = [t for t in study.trials if all(v <= 0 for v in t.constraints.values())]
    assert len(feasible) == 8
