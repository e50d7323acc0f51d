"""What a ``wbc tune`` trial measures: its parameters run on the scenario under each of the study's conditions,
and the runs' numbers folded into the objectives and constraints.

One run (``Evaluator.run``): the scenario with the condition applied (``wbc.tune.conditions``) and the trial's
tables merged over it (``wbc.scenario.with_overrides``), on MuJoCo, headless, without plots or the record's
manipulability (``wbc.run.run_scenario``). The runs of one process share the robot model, the collision scene
and the prepared stages: a condition's plans depend on the scenario's paths, start and planner table, not on
the controller or tracking tables, so they are planned once per condition and kept (in memory and, with a
``cache_dir``, on disk for the other workers and for a resumed study).

Per run (``run_numbers``): the tracking error p95 (m, over the path phases), ``similarity_gap`` = 1 − S p05 /
S* p05 (S of the lead hands against the static ceiling; 0 on the ceiling), the median tick time (µs), and the
counts that make a trial infeasible: ``collisions``, ``joint_limit_violations``, ``qp_failures`` (ticks) and
``faults`` (runs that did not complete).

Over the runs (``aggregate``): each objective's ``quantile`` (1: the worst case), each count's sum.
``OBJECTIVES`` are minimised together (a Pareto front) or, with ``--objective weighted``, as one scalar
``weighted`` = tracking p95 in mm + ``SIMILARITY_WEIGHT``·gap + ``TICK_WEIGHT``·tick time in ms.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import pickle
import tempfile
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from wbc.backends.open import open_backend
from wbc.errors import ConfigError
from wbc.robot import RobotModel
from wbc.run import Stage, initial_configuration, prepare, run_scenario, scenario_scene
from wbc.scenario import Scenario, with_overrides
from wbc.tune.conditions import NOMINAL, Condition, RobustConfig, draw

TRACKING, SIMILARITY, TICK = "tracking_p95_m", "similarity_gap", "tick_time_us"
OBJECTIVES = (TRACKING, SIMILARITY, TICK)
CONSTRAINTS = ("collisions", "joint_limit_violations", "qp_failures", "faults")
SIMILARITY_WEIGHT = 10.0  # of the weighted objective: a gap of 0.1 weighs as 1 mm of tracking p95
TICK_WEIGHT = 0.1  # per ms of median tick time
# A run without path ticks (a shortened run that never reached a path) has no tracking or S: it counts as this.
MISSING = {TRACKING: 1.0, SIMILARITY: 1.0, TICK: math.inf}
REDRAWS = 5  # conditions drawn again when a drawn one cannot be prepared (a path pushed into a clearance)


def run_numbers(metrics: dict[str, Any]) -> dict[str, Any]:
    """The numbers of one run's ``metrics.json`` dict a trial uses (module docstring)."""
    s, ceiling = metrics.get("s_index_p05"), metrics.get("s_ceiling_p05")
    gap = None if s is None or ceiling is None or ceiling <= 0 else 1.0 - s / ceiling
    values = {TRACKING: metrics.get("p95_tracking_error_m"), SIMILARITY: gap,
              TICK: metrics.get("tick_time_us_median")}
    out: dict[str, Any] = {k: (MISSING[k] if v is None or not math.isfinite(v) else float(v))
                           for k, v in values.items()}
    out |= {"s_index_p05": s, "s_ceiling_p05": ceiling, "max_tracking_error_m": metrics.get("max_tracking_error_m"),
            "collisions": int(metrics["collisions"]), "joint_limit_violations": int(metrics["joint_limit_violations"]),
            "qp_failures": int(metrics["qp_failures"]), "relaxed_ticks": int(metrics["relaxed_ticks"]),
            "faults": int(metrics.get("end") != "completed"), "ticks": int(metrics["ticks"]),
            "min_obstacle_distance_m": metrics.get("min_obstacle_distance_m"),
            "run_time_s": metrics.get("run_time_s")}
    return out


def aggregate(runs: list[dict[str, Any]], quantile: float = 1.0) -> dict[str, Any]:
    """The objectives' ``quantile`` over ``runs`` (1: the worst), the counts' sums, ``weighted``."""
    out: dict[str, Any] = {}
    for key in OBJECTIVES:
        values = np.array([r[key] for r in runs], dtype=float)
        out[key] = float(np.max(values)) if quantile >= 1 else float(np.quantile(values, quantile))
    for key in (*CONSTRAINTS, "relaxed_ticks", "ticks"):
        out[key] = int(sum(r[key] for r in runs))
    out["weighted"] = weighted(out)
    return out


def weighted(values: dict[str, Any]) -> float:
    """The scalar objective of ``--objective weighted`` (module docstring)."""
    return 1e3 * values[TRACKING] + SIMILARITY_WEIGHT * values[SIMILARITY] + TICK_WEIGHT * 1e-3 * values[TICK]


def feasible(values: dict[str, Any]) -> bool:
    """Whether aggregated numbers have no collision, limit violation, QP failure or fault."""
    return all(values[k] <= 0 for k in CONSTRAINTS)


def _stage_key(scenario: Scenario) -> str:
    """What a scenario's prepared stages depend on (everything but the controller and tracking tables)."""
    raw = {k: v for k, v in scenario.raw.items() if k not in ("controller", "tracking")}
    return hashlib.sha1(json.dumps(raw, sort_keys=True).encode()).hexdigest()[:20]


class Evaluator:
    """Runs of ``scenario`` for the trials of one process (module docstring). ``robust``: the ranges conditions
    are drawn from; ``cache_dir``: where prepared stages are kept on disk (None: memory only)."""

    def __init__(self, scenario: Scenario, robust: RobustConfig | None = None, cache_dir: Path | None = None) -> None:
        self.scenario, self.robust = scenario, robust or RobustConfig()
        self.cache_dir = cache_dir
        self.robot = RobotModel(scenario.robot)
        self.scene = scenario_scene(scenario, self.robot)
        self._stages: dict[str, list[Stage]] = {}
        self._conditions: dict[int, Condition] = {}

    def condition(self, seed: int) -> Condition:
        """The condition of ``seed`` (``conditions.draw``), drawn again from a derived seed (seed + k·10⁶) when
        its paths cannot be prepared; its stages are then prepared and kept."""
        if seed in self._conditions:
            return self._conditions[seed]
        error: ConfigError | None = None
        for k in range(REDRAWS):
            condition = draw(seed + k * 1_000_000, self.robust, self.robot, self.scenario)
            try:
                self.stages(condition.apply(self.scenario))
            except ConfigError as exc:
                error = exc
                continue
            self._conditions[seed] = condition
            return condition
        raise ConfigError(f"condition seed {seed}: no draw of {REDRAWS} could be prepared: {error}")

    def stages(self, scenario: Scenario) -> list[Stage]:
        """``wbc.run.prepare`` of ``scenario`` from its start, kept by ``_stage_key``."""
        key = _stage_key(scenario)
        if key in self._stages:
            return self._stages[key]
        file = None if self.cache_dir is None else self.cache_dir / f"stages-{key}.pkl"
        stages = None
        if file is not None and file.is_file():
            try:
                stages = pickle.loads(file.read_bytes())
            except Exception:  # a torn or foreign file: plan again
                stages = None
        if stages is None:
            q = initial_configuration(scenario, self.robot)
            stages = prepare(scenario, self.robot, self.scene, q)
            if file is not None:
                file.parent.mkdir(parents=True, exist_ok=True)
                fd, tmp = tempfile.mkstemp(dir=file.parent, suffix=".tmp")
                with os.fdopen(fd, "wb") as stream:
                    pickle.dump(stages, stream)
                os.replace(tmp, file)
        self._stages[key] = stages
        return stages

    def run(self, params: dict[str, Any] | None, condition: Condition = NOMINAL,
            shortened: float | None = None) -> dict[str, Any]:
        """One run of ``params`` (``[controller]``, ``[tracking]``, ``[planner]`` tables, or None: the scenario's
        own) under ``condition``, the scenario ``shortened`` by that factor if given; ``run_numbers``."""
        scenario = self.scenario if shortened is None else self.scenario.shortened(shortened)
        scenario = condition.apply(scenario)
        if params:
            scenario = with_overrides(scenario, params, "trial parameters")
        stages = self.stages(scenario)
        objects = [{**asdict(o.shape), "mass": o.mass} for o in scenario.objects]
        with open_backend("mujoco", self.robot, scenario.obstacles, objects, 1.0 / scenario.rate_hz) as (backend,
                                                                                                        sim):
            if condition.servo_kp != 1.0 or condition.servo_kv != 1.0:
                backend.scale_servos(condition.servo_kp, condition.servo_kv)
            output = run_scenario(scenario, backend, "mujoco", sim=sim, plots=False, stages=stages, scene=self.scene,
                                  disturbance=condition.interference(), manipulability=False, progress=False)
        numbers = run_numbers(output.metrics)
        numbers["rate_hz"] = scenario.rate_hz
        return numbers
