"""A short ``wbc tune`` study end to end: killed mid-run (SIGKILL) and resumed with every finished trial kept,
two workers on one storage, better than the defaults, and its params file run by ``wbc run``."""

from __future__ import annotations

import csv
import json
import os
import signal
import sqlite3
import subprocess
import sys
import time

import optuna
import pytest

from tests.tune.conftest import DURATION, tune_command, with_cache
from wbc.tune.objective import SIMILARITY, TRACKING

TRIALS = 8


def _complete(db) -> int:
    try:
        with sqlite3.connect(db, timeout=5) as con:
            return con.execute("select count(*) from trials where state = 'COMPLETE'").fetchone()[0]
    except sqlite3.Error:  # not created yet
        return 0


def _running(db) -> tuple[int, int] | None:
    """(trial number, worker pid) of a running trial other than the defaults' (the study's baseline), if any."""
    with sqlite3.connect(db, timeout=5) as con:
        row = con.execute("select t.number, a.value_json from trials t join trial_user_attributes a on "
                          "t.trial_id = a.trial_id where t.state = 'RUNNING' and a.key = 'worker' and t.number > 0"
                          ).fetchone()
    return None if row is None else (row[0], int(json.loads(row[1]).rsplit(":", 1)[1]))


def test_a_killed_study_resumes_keeps_its_trials_and_beats_the_defaults(tmp_path, tuning_files):
    scenario, space, cache = tuning_files
    out = with_cache(tmp_path / "study", cache)
    command = tune_command(scenario, space, out, "--trials", str(TRIALS), "--workers", "2", "--holdout", "0")
    log = (tmp_path / "first.log").open("w")
    first = subprocess.Popen([*command, "--no-validate"], start_new_session=True, stdout=log, stderr=log)
    deadline = time.time() + 120
    crashed = None
    try:
        while _complete(out / "study.db") < 3:
            assert first.poll() is None, "the study ended before it could be killed"
            assert time.time() < deadline, "no three trials in 120 s"
            if crashed is None and _complete(out / "study.db") >= 1:
                crashed = _running(out / "study.db")
                if crashed is not None:  # a worker dies mid-trial (as in a crash): it is started again
                    os.kill(crashed[1], signal.SIGKILL)
            time.sleep(0.1)
        # mid-trial, not at the moment a worker creates its next trial (one killed before its first heartbeat
        # is failed only once it is older than a trial's time limit: fail_stale)
        time.sleep(0.5)
    finally:
        os.killpg(first.pid, signal.SIGKILL)
        first.wait()
        log.close()
    assert crashed is not None
    assert "starting it again" in (tmp_path / "first.log").read_text()
    storage = f"sqlite:///{out / 'study.db'}"
    before = optuna.load_study(study_name="heavy_damping", storage=storage)
    kept = {t.number: t.values for t in before.trials if t.state == optuna.trial.TrialState.COMPLETE}
    assert 3 <= len(kept) < TRIALS

    second = subprocess.run(command, capture_output=True, text=True, timeout=240)
    assert second.returncode == 0, second.stdout + second.stderr
    study = optuna.load_study(study_name="heavy_damping", storage=storage)
    trials = study.trials
    assert trials[crashed[0]].state == optuna.trial.TrialState.FAIL  # the crashed worker's trial
    for number, values in kept.items():  # every trial finished before the kill is still there, unchanged
        assert trials[number].state == optuna.trial.TrialState.COMPLETE and trials[number].values == values
    states = [t.state for t in trials]
    assert optuna.trial.TrialState.RUNNING not in states  # the killed ones are recorded as failed
    assert len([s for s in states if s.is_finished()]) >= TRIALS
    workers = {t.user_attrs["worker"] for t in trials if t.state == optuna.trial.TrialState.COMPLETE}
    assert len(workers) >= 2  # trials of several worker processes in one study
    assert len({t.params["tracking.damping"] for t in trials if t.params}) == len([t for t in trials if t.params])

    assert trials[0].user_attrs.get("role") == "default"
    baseline = json.loads((out / "validation.json").read_text())["nominal"]["default"]  # the scenario as given
    if trials[0].state == optuna.trial.TrialState.COMPLETE:  # unless the kill caught it running
        assert trials[0].user_attrs["result"][TRACKING] == pytest.approx(baseline[TRACKING], rel=1e-9)
    chosen = json.loads((out / "summary.json").read_text())["result"]
    assert chosen[TRACKING] < 0.7 * baseline[TRACKING]
    assert chosen[SIMILARITY] <= baseline[SIMILARITY]
    for name in ("best.toml", "trials.csv", "pareto_front.png", "optimization_history.png", "validation.json"):
        assert (out / name).is_file(), name
    assert "default" in second.stdout and "tuned" in second.stdout and "500 Hz" in second.stdout
    with (out / "trials.csv").open() as stream:
        assert len(list(csv.DictReader(stream))) == len(trials)

    run = subprocess.run([sys.executable, "-m", "wbc.cli", "run", str(scenario), "--params", str(out / "best.toml"),
                          "--duration", str(DURATION), "--no-plots", "--json", "--out", str(tmp_path / "run")],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    metrics = json.loads(run.stdout)
    assert metrics["p95_tracking_error_m"] == pytest.approx(chosen[TRACKING], rel=1e-9)


def test_a_trial_past_its_time_limit_is_recorded_as_failed(tmp_path, tuning_files):
    scenario, space, cache = tuning_files
    out = with_cache(tmp_path / "study", cache)
    run = subprocess.run(tune_command(scenario, space, out, "--trials", "2", "--trial-timeout", "0.5",
                                      "--no-validate"), capture_output=True, text=True, timeout=120)
    assert run.returncode == 1 and "no feasible trial" in run.stdout, run.stdout + run.stderr
    study = optuna.load_study(study_name="heavy_damping", storage=f"sqlite:///{out / 'study.db'}")
    assert [t.state for t in study.trials] == [optuna.trial.TrialState.FAIL] * 2
    assert all("timed out after" in t.user_attrs["error"] for t in study.trials)
