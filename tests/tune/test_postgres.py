"""Two ``wbc tune`` processes join one study on a real PostgreSQL server (.ci/run starts one on 127.0.0.1 and
exports its URL as WBC_TEST_POSTGRES_URL): the multi-machine set-up of the README, on one machine."""

from __future__ import annotations

import os
import subprocess
import uuid

import optuna
import pytest

from tests.tune.conftest import tune_command, with_cache

URL = os.environ.get("WBC_TEST_POSTGRES_URL")
TRIALS = 6


@pytest.fixture
def postgres_url() -> str:
    if not URL:
        pytest.skip("no PostgreSQL server: WBC_TEST_POSTGRES_URL is not set (.ci/run starts one; "
                    "source .ci/postgres.sh && start_postgres does it by hand)")
    return URL


def test_two_processes_join_one_study(tmp_path, tuning_files, postgres_url):
    scenario, space, cache = tuning_files
    name = f"test-{uuid.uuid4().hex[:8]}"
    processes = [subprocess.Popen(tune_command(scenario, space, with_cache(tmp_path / host, cache), "--storage",
                                               postgres_url, "--study", name, "--trials", str(TRIALS),
                                               "--no-validate", "--no-prune"),
                                  stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
                 for host in ("host_a", "host_b")]
    outputs = [p.communicate(timeout=240)[0] for p in processes]
    storage = optuna.storages.RDBStorage(postgres_url.replace("postgresql://", "postgresql+psycopg2://", 1))
    try:
        assert [p.returncode for p in processes] == [0, 0], outputs
        study = optuna.load_study(study_name=name, storage=storage)
        done = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
        assert TRIALS <= len([t for t in study.trials if t.state.is_finished()]) <= TRIALS + 1
        # both processes' workers completed trials of the one study
        assert len({t.user_attrs["worker"] for t in done}) >= 2
        assert any(t.user_attrs.get("role") == "default" for t in done)
        for host in ("host_a", "host_b"):
            assert (tmp_path / host / "best.toml").is_file()
    finally:
        optuna.delete_study(study_name=name, storage=storage)
