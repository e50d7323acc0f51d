"""A ``wbc tune`` study: storage, worker processes, trials, pruning, results, plots and validation (README).

**Storage.** Optuna's RDB storage: by default a SQLite file ``DIR/study.db``, else ``--storage URL`` (e.g.
``postgresql://user:pass@host/db``), with Optuna's heartbeat, so a trial whose process died (a crash, SIGKILL)
is marked failed three heartbeats after its last beat by the next process that starts a trial, and by
``wbc tune`` at its start and end (``fail_stale``; one killed before its first beat, once it is older than a
trial's time limit). Every finished trial is in the storage the moment it finishes, so a study stopped at
any point resumes where it was when the same command runs again. Processes on any number of hosts join one
study by naming the same storage and study; the study records what it was created for (scenario, space,
conditions, objective) and a process asking for something else is refused.

**Workers.** ``wbc tune`` runs ``--workers K`` processes (``python -m wbc.tune.worker``), each taking trials
until the study holds ``--trials N`` (counting finished and running ones, so K processes do not overshoot) or
``--timeout`` passes; one that dies is started again. The first trial of a new study is the scenario's own
parameters (the defaults, ``role = default``).

**A trial.** Its parameters (``wbc.tune.space``) run first on the nominal scenario shortened by
``prune_duration`` (a screening run; 0: none), then under each of the study's conditions (``--robust N``: N seeded
randomised conditions, ``wbc.tune.conditions``; else the nominal scenario alone). After every run it is pruned
when it is already infeasible (a collision, limit violation, QP failure or fault) or when its worst tracking p95
so far is worse than the median of the completed trials' at the same step (after ``PRUNE_STARTUP`` of them).
Its objectives (``wbc.tune.objective``) are the runs' ``quantile``; its constraints (Optuna's
``set_constraint``: feasible when all are 0) the runs' counts. A trial that raises, or runs past
``trial_timeout`` s, is recorded as failed with its error.

**Results** (``write_results``): ``trials.csv``; the chosen trial's parameters as ``best.toml`` (a ``wbc run
--params`` file) and, multi-objective, every feasible Pareto trial as ``pareto/trial-NNNN.toml``; the plots
``pareto_front.png``, ``param_importances.png``, ``optimization_history.png``. The chosen trial is the
feasible one with the lowest tracking p95 whose S gap is no worse than the defaults' (else the Pareto trial
nearest the ideal point); weighted, the feasible one with the lowest value. Infeasible trials are never chosen.

**Validation** (``validate``): the defaults and the chosen parameters on ``holdout`` held-out seeds of the
randomised conditions (seeds the study never saw; with or without ``--robust``), on the nominal scenario and on
it at 500 Hz, side by side.
"""

from __future__ import annotations

import csv
import datetime
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from wbc.errors import ConfigError, InputError, WbcError
from wbc.fields import number, read_toml, shown
from wbc.scenario import Scenario, find_scenario, load_scenario
from wbc.tune.conditions import NOMINAL, Condition, RobustConfig
from wbc.tune.objective import CONSTRAINTS, OBJECTIVES, SIMILARITY, TICK, TRACKING, Evaluator, aggregate, feasible
from wbc.tune.space import Space, load_space, scenario_values, tables

SAMPLERS = ("tpe", "cmaes", "nsga2", "random")
OBJECTIVE_MODES = ("pareto", "weighted")
PRUNE_STARTUP = 8  # completed trials before the median rule prunes
HOLDOUT_BASE = 5000  # held-out condition seeds start here (tuning seeds: 0 .. N-1), both offset by 10000·seed
VALIDATION_RATE = 500.0  # Hz: the nominal scenario is also validated at this rate
SCHEMA_RETRIES = 5  # tries to open a storage whose schema another process is creating at the same moment
_POLL = 1.0  # s between the coordinator's looks at its workers and the storage
_STUDY_ATTR = "wbc_tune"


class TrialTimeout(BaseException):
    """Raised by the trial's alarm (a BaseException, so the loop's fault handling does not swallow it)."""


class TrialTimedOut(RuntimeError):
    """A trial that ran past its time limit (what Optuna records as the failed trial's error)."""


@dataclass
class TuneOptions:
    """The options of ``wbc tune`` (README); plain data, handed to the worker processes as JSON."""

    scenario: str
    out: str
    trials: int = 50
    workers: int = 1
    storage: str | None = None
    study: str | None = None
    space: str | None = None
    sampler: str = "tpe"
    objective: str = "pareto"
    robust: int = 0
    quantile: float = 1.0
    timeout: float | None = None
    seed: int = 0
    duration: float | None = None
    mode: str | None = None
    prune: bool = True
    prune_duration: float = 0.3
    holdout: int = 3
    validate: bool = True
    trial_timeout: float | None = None
    heartbeat: float = 10.0
    deadline: float | None = field(default=None, repr=False)  # absolute time.time() the workers stop by

    def check(self) -> None:
        """``InputError`` naming the option unless every value is in its range."""
        def whole(value: Any, flag: str, low: int) -> None:
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise InputError(f"{flag} = {shown(value)}: expected an integer >= {low}")

        whole(self.trials, "--trials", 1)
        whole(self.workers, "--workers", 1)
        whole(self.robust, "--robust", 0)
        whole(self.holdout, "--holdout", 0)
        whole(self.seed, "--seed", 0)
        if self.sampler not in SAMPLERS:
            raise InputError(f"--sampler = {shown(self.sampler)}: expected one of {list(SAMPLERS)}")
        if self.objective not in OBJECTIVE_MODES:
            raise InputError(f"--objective = {shown(self.objective)}: expected one of {list(OBJECTIVE_MODES)}")
        if self.sampler == "cmaes" and self.objective != "weighted":
            raise InputError("--sampler = 'cmaes': CMA-ES optimises one objective; add --objective weighted")
        number(self.quantile, "--quantile", above=0, at_most=1, error=InputError)
        number(self.prune_duration, "--prune-duration", at_least=0, at_most=1, error=InputError)
        number(self.heartbeat, "--heartbeat", above=0, error=InputError)
        if self.duration is not None:
            number(self.duration, "--duration", above=0, at_most=1, error=InputError)
        if self.timeout is not None:
            number(self.timeout, "--timeout", above=0, error=InputError)
        if self.trial_timeout is not None:
            number(self.trial_timeout, "--trial-timeout", above=0, error=InputError)
        if self.mode is not None and self.mode not in ("plan", "reactive"):
            raise InputError(f"--mode = {shown(self.mode)}: expected 'plan' or 'reactive'")


# -- the study's parts -------------------------------------------------------------------------------------


def tuning_seeds(options: TuneOptions) -> list[int]:
    """The condition seeds a trial is scored on (none without --robust: the nominal scenario)."""
    return [10_000 * options.seed + i for i in range(options.robust)]


def holdout_seeds(options: TuneOptions) -> list[int]:
    """The held-out condition seeds of the validation."""
    return [10_000 * options.seed + HOLDOUT_BASE + i for i in range(options.holdout)]


def load_tuning_scenario(options: TuneOptions) -> Scenario:
    """The scenario of the study: shipped or from a file, with --mode and --duration applied."""
    scenario = load_scenario(find_scenario(options.scenario))
    if options.mode:
        scenario = scenario.with_mode(options.mode)
    if options.duration is not None:
        scenario = scenario.shortened(options.duration)
    return scenario


def storage_url(options: TuneOptions) -> str:
    """--storage, or the SQLite file ``DIR/study.db``."""
    if options.storage:
        return options.storage
    return f"sqlite:///{Path(options.out).resolve() / 'study.db'}"


def shown_url(url: str) -> str:
    """``url`` with any password replaced by ***."""
    head, sep, rest = url.partition("://")
    if not sep or "@" not in rest:
        return url
    credentials, _, host = rest.rpartition("@")
    user = credentials.split(":", 1)[0]
    return f"{head}://{user}:***@{host}" if ":" in credentials else url


def open_storage(url: str, heartbeat: float) -> Any:
    """Optuna's RDB storage at ``url`` with the heartbeat; ``InputError`` naming --storage when the URL is
    malformed, its driver is missing, or the server cannot be reached."""
    import optuna

    scheme = url.partition("://")[0].split("+")[0]
    if scheme not in ("sqlite", "postgresql", "mysql"):
        raise InputError(f"--storage = {shown(shown_url(url))}: expected a database URL sqlite:///FILE, "
                         f"postgresql://USER:PASSWORD@HOST[:PORT]/DB or mysql://...")
    given = url
    if url.startswith("postgresql://"):  # the driver that is installed (SQLAlchemy 2.1 defaults to psycopg 3)
        url = f"postgresql+{_postgres_driver()}://" + url[len("postgresql://"):]
    kwargs: dict[str, Any] = {"pool_pre_ping": True}
    if scheme == "sqlite":
        kwargs["connect_args"] = {"timeout": 60}
    elif scheme == "postgresql":
        kwargs["connect_args"] = {"connect_timeout": 10}
    for attempt in range(SCHEMA_RETRIES + 1):
        try:
            return optuna.storages.RDBStorage(url, engine_kwargs=kwargs, heartbeat_interval=math.ceil(heartbeat),
                                              grace_period=math.ceil(3 * heartbeat) + 2)
        except ImportError as exc:
            raise InputError(f"--storage {shown_url(given)}: no database driver for it ({exc}); for PostgreSQL: "
                             f"pip install psycopg2-binary (or psycopg[binary])") from None
        except Exception as exc:  # sqlalchemy's OperationalError, ArgumentError, ...
            text = str(getattr(exc, "orig", None) or exc)
            # processes creating the schema of a new database at once: one wins, the others find it made
            if attempt < SCHEMA_RETRIES and ("duplicate key" in text or "already exists" in text):
                time.sleep(1.0 + attempt)
                continue
            reason = text.strip().splitlines()
            raise InputError(f"--storage {shown_url(given)}: cannot open the study storage: "
                             f"{reason[0] if reason else type(exc).__name__}") from None
    raise AssertionError("unreachable")  # pragma: no cover


def _postgres_driver() -> str:
    """'psycopg' (3) if it is installed, else 'psycopg2' (what SQLAlchemy then reports missing, if neither)."""
    import importlib.util

    return "psycopg" if importlib.util.find_spec("psycopg") is not None else "psycopg2"


def study_record(options: TuneOptions, scenario: Scenario, space: Space) -> dict[str, Any]:
    """What a study is created for; a process joining it must ask for the same."""
    return {"scenario": scenario.name, "mode": scenario.mode, "duration": options.duration,
            "space": space.fingerprint(), "robust": tuning_seeds(options), "robust_config": space.robust,
            "quantile": options.quantile, "objective": options.objective, "prune_duration": options.prune_duration,
            "prune": options.prune}


def directions(options: TuneOptions) -> list[str]:
    return ["minimize"] * (1 if options.objective == "weighted" else len(OBJECTIVES))


def make_sampler(options: TuneOptions, worker: int) -> Any:
    """The sampler of --sampler, seeded per worker and process (the trials are replayable from their params;
    the order of suggestions across processes is not)."""
    import optuna

    seed = (options.seed * 1_000_003 + worker * 7919 + os.getpid()) % (2**31)
    if options.sampler == "tpe":
        return optuna.samplers.TPESampler(seed=seed, multivariate=True, constant_liar=True, n_startup_trials=10)
    if options.sampler == "nsga2":
        return optuna.samplers.NSGAIISampler(seed=seed, population_size=20)
    if options.sampler == "cmaes":
        return optuna.samplers.CmaEsSampler(seed=seed, n_startup_trials=5, warn_independent_sampling=False)
    return optuna.samplers.RandomSampler(seed=seed)


def open_study(options: TuneOptions, scenario: Scenario, space: Space, create: bool, sampler: Any = None) -> Any:
    """The study (created, or joined), with ``sampler``; ``ConfigError`` when an existing one was made for
    something else."""
    import optuna

    storage = open_storage(storage_url(options), options.heartbeat)
    name = options.study or scenario.name
    record = study_record(options, scenario, space)
    try:
        if create:
            study = optuna.create_study(storage=storage, study_name=name, directions=directions(options),
                                        load_if_exists=True, sampler=sampler)
        else:
            study = optuna.load_study(storage=storage, study_name=name, sampler=sampler)
    except ValueError as exc:  # directions differ from the stored study's
        raise ConfigError(f"study {name!r} at {shown_url(storage_url(options))}: {exc}") from None
    stored = study.user_attrs.get(_STUDY_ATTR)
    if stored is None:
        study.set_user_attr(_STUDY_ATTR, json.loads(json.dumps(record)))
    else:
        differ = [k for k in record if json.loads(json.dumps(record[k])) != stored.get(k)]
        if differ:
            raise ConfigError(f"study {name!r} at {shown_url(storage_url(options))} was created for other "
                              f"settings: {', '.join(f'{k} = {shown(stored.get(k))}' for k in differ)} "
                              f"(this run: {', '.join(f'{k} = {shown(record[k])}' for k in differ)}); "
                              f"use another --study name or --out")
    if [d.name.lower() for d in study.directions] != directions(options):
        raise ConfigError(f"study {name!r}: it has {len(study.directions)} objective(s), --objective "
                          f"{options.objective} asks for {len(directions(options))}")
    if create and not study.trials:
        study.enqueue_trial(scenario_values(space, scenario.raw), user_attrs={"role": "default"})
    return study


def trial_budget(options: TuneOptions, scenario: Scenario, robust: RobustConfig) -> float:
    """--trial-timeout, or a generous default: 30 s + 5 s per simulated second at the fastest rate, per run."""
    if options.trial_timeout is not None:
        return options.trial_timeout
    fastest = max([scenario.rate_hz, *(robust.rates_hz if options.robust else ())])
    runs = max(options.robust, 1) + (1 if options.prune and options.prune_duration > 0 else 0)
    return runs * (30.0 + 5.0 * (scenario.duration + 5.0) * fastest / 100.0)


# -- the trial ---------------------------------------------------------------------------------------------


class TrialRunner:
    """The objective function of one worker process (module docstring, "A trial")."""

    def __init__(self, options: TuneOptions, scenario: Scenario, space: Space) -> None:
        self.options, self.scenario, self.space = options, scenario, space
        self.robust = RobustConfig.from_table(space.robust, space.source)
        self.evaluator = Evaluator(scenario, self.robust, Path(options.out) / "cache")
        self.seeds = tuning_seeds(options)
        self.budget = trial_budget(options, scenario, self.robust)
        self.multi = options.objective != "weighted"
        self.timed_out = False

    def __call__(self, trial: Any) -> Any:
        # The alarm raises in the main thread wherever it is; where that is a finaliser (a weakref callback of
        # the database layer) Python prints and drops the exception, so the alarm repeats every second and the
        # trial also checks the flag after every run.
        self.timed_out = False

        def alarm(signum: int, frame: Any) -> None:
            self.timed_out = True
            raise TrialTimeout

        previous = signal.signal(signal.SIGALRM, alarm)
        signal.setitimer(signal.ITIMER_REAL, self.budget, 1.0)
        try:
            return self._trial(trial)
        except TrialTimeout:
            signal.setitimer(signal.ITIMER_REAL, 0)
            trial.set_user_attr("error", f"timed out after {self.budget:g} s")
            raise TrialTimedOut(f"trial {trial.number}: timed out after {self.budget:g} s") from None
        except WbcError as exc:
            trial.set_user_attr("error", str(exc))
            raise
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, previous)

    def _trial(self, trial: Any) -> Any:
        import optuna

        trial.set_user_attr("worker", f"{socket.gethostname()}:{os.getpid()}")
        values = self.space.suggest(trial)
        params = tables(values)
        runs: list[dict[str, Any]] = []
        steps: list[tuple[str, Condition, float | None]] = []
        if self.options.prune and self.options.prune_duration > 0:
            steps.append(("screen", NOMINAL, self.options.prune_duration))
        steps += [(f"seed {s}", self.evaluator.condition(s), None) for s in self.seeds] if self.seeds else \
            [("nominal", NOMINAL, None)]
        scored: list[dict[str, Any]] = []
        for step, (label, condition, shortened) in enumerate(steps):
            numbers = self.evaluator.run(params, condition, shortened)
            if self.timed_out:
                raise TrialTimeout
            numbers["label"], numbers["condition"] = label, condition.describe()
            runs.append(numbers)
            if shortened is None:
                scored.append(numbers)
            trial.set_user_attr("runs", runs)
            so_far = aggregate(runs, self.options.quantile)
            trial.set_user_attr(f"step_{step}", so_far[TRACKING])
            if not self.multi:
                trial.report(so_far["weighted"], step)
            last = step == len(steps) - 1
            if not last and self.options.prune and self._prune(trial, step, so_far):
                self._constrain(trial, so_far)
                trial.set_user_attr("pruned_at", label)
                raise optuna.TrialPruned(f"pruned after {label}")
        result = aggregate(scored, self.options.quantile)
        result["screen_included"] = False
        trial.set_user_attr("result", result)
        self._constrain(trial, aggregate(runs, self.options.quantile))
        if self.multi:
            return tuple(result[k] for k in OBJECTIVES)
        return result["weighted"]

    def _constrain(self, trial: Any, values: dict[str, Any]) -> None:
        for key in CONSTRAINTS:
            trial.set_constraint(key, float(values[key]))

    def _prune(self, trial: Any, step: int, so_far: dict[str, Any]) -> bool:
        """Infeasible already, or worse than the completed trials' median tracking at this step."""
        import optuna

        if not feasible(so_far):
            return True
        done = trial.study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,))
        others = [t.user_attrs[f"step_{step}"] for t in done if f"step_{step}" in t.user_attrs]
        if len(others) < PRUNE_STARTUP:
            return False
        others.sort()
        median = others[len(others) // 2]
        return so_far[TRACKING] > median


def finished_count(study: Any, running: bool = False) -> int:
    import optuna

    states = [optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED, optuna.trial.TrialState.FAIL]
    if running:
        states.append(optuna.trial.TrialState.RUNNING)
    return len(study.get_trials(deepcopy=False, states=tuple(states)))


def work(options: TuneOptions, worker: int) -> int:
    """One worker process's loop (``python -m wbc.tune.worker``): trials until the study holds --trials or the
    deadline passes, or the coordinator is gone."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
    scenario = load_tuning_scenario(options)
    space = load_space(options.space)
    study = open_study(options, scenario, space, create=False, sampler=make_sampler(options, worker))
    runner = TrialRunner(options, scenario, space)
    parent = os.getppid()
    while True:
        if options.deadline is not None and time.time() >= options.deadline:
            return 0
        if os.getppid() != parent:  # the coordinator is gone: stop after the trial in hand
            return 0
        if finished_count(study, running=True) >= options.trials:
            return 0
        study.optimize(runner, n_trials=1, catch=(Exception,), gc_after_trial=False)


# -- the coordinator ---------------------------------------------------------------------------------------


class Bar:
    """A one-line progress bar on stderr when it is a terminal."""

    def __init__(self, total: int) -> None:
        self.total, self.enabled, self.started = total, sys.stderr.isatty(), time.time()

    def show(self, done: int, text: str = "") -> None:
        if not self.enabled:
            return
        share = min(1.0, done / self.total)
        bar = "#" * int(25 * share)
        rate = done / max(time.time() - self.started, 1e-9)
        sys.stderr.write(f"\rtrials [{bar:<25}] {done}/{self.total} ({rate:.2f}/s) {text}\033[K")
        sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")


def run_workers(options: TuneOptions, study: Any, say: Callable[[str], None]) -> None:
    """Start --workers worker processes, show progress, start again one that dies (up to 2·K times), until the
    study holds --trials or the deadline passes."""
    out = Path(options.out)
    (out / "logs").mkdir(parents=True, exist_ok=True)
    payload = json.dumps(asdict(options))
    procs: dict[int, subprocess.Popen] = {}
    logs: dict[int, Any] = {}
    restarts = 0

    def start(k: int) -> None:
        logs[k] = open(out / "logs" / f"worker-{k}.log", "a")  # closed when it ends
        procs[k] = subprocess.Popen([sys.executable, "-m", "wbc.tune.worker", payload, str(k)],
                                    stdout=logs[k], stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)

    bar = Bar(options.trials)
    for k in range(options.workers):
        start(k)
    polls, best = 0, ""
    try:
        while procs:
            time.sleep(_POLL)
            if bar.enabled:
                if polls % 10 == 0:  # choosing reads every trial: not at every poll
                    best = _best_text(study, options)
                bar.show(finished_count(study), best)
            polls += 1
            for k, proc in list(procs.items()):
                code = proc.poll()
                if code is None:
                    continue
                logs[k].close()
                del procs[k]
                unfinished = finished_count(study, running=True) < options.trials
                in_time = options.deadline is None or time.time() < options.deadline
                if code != 0 and unfinished and in_time and restarts < 2 * options.workers:
                    restarts += 1
                    say(f"worker {k} ended with exit code {code} (see {out / 'logs' / f'worker-{k}.log'}); "
                        f"starting it again")
                    start(k)
                elif code != 0:
                    say(f"worker {k} ended with exit code {code} (see {out / 'logs' / f'worker-{k}.log'})")
    except KeyboardInterrupt:
        for proc in procs.values():
            proc.send_signal(signal.SIGINT)
        for proc in procs.values():
            proc.wait()
        raise
    finally:
        if bar.enabled:
            bar.show(finished_count(study), _best_text(study, options))
        bar.close()


def _best_text(study: Any, options: TuneOptions) -> str:
    chosen = choose(study, options)
    if chosen is None:
        return "no feasible trial yet"
    result = chosen.user_attrs.get("result", {})
    return f"chosen #{chosen.number}: tracking p95 {1e3 * result.get(TRACKING, math.nan):.2f} mm"


def fail_stale(study: Any, budget: float, heartbeat: float) -> None:
    """Mark trials whose process died failed: those whose heartbeat is older than the grace period (Optuna),
    and those older than a trial's time limit ``budget`` and the grace period together, which a process killed
    between creating its trial and the trial's first heartbeat leaves behind (Optuna skips a trial without a
    heartbeat; a live trial of ours never runs that long: its alarm ends it)."""
    import optuna

    optuna.storages.fail_stale_trials(study)
    limit = budget + 3 * heartbeat + 2
    now = datetime.datetime.now()
    for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
        if t.datetime_start is not None and (now - t.datetime_start).total_seconds() > limit:
            try:
                study._storage.set_trial_state_values(t._trial_id, state=optuna.trial.TrialState.FAIL)
            except optuna.exceptions.UpdateFinishedTrialError:  # another process got there first
                pass


# -- results -----------------------------------------------------------------------------------------------


def trial_result(trial: Any) -> dict[str, Any] | None:
    return trial.user_attrs.get("result")


def is_feasible(trial: Any) -> bool:
    import optuna

    return (trial.state == optuna.trial.TrialState.COMPLETE and trial_result(trial) is not None
            and bool(trial.constraints) and all(v <= 0 for v in trial.constraints.values()))


def default_trial(study: Any) -> Any | None:
    import optuna

    for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,)):
        if t.user_attrs.get("role") == "default":
            return t
    return None


def pareto_trials(study: Any) -> list[Any]:
    """The feasible trials no other feasible trial dominates (on the objectives)."""
    trials = [t for t in study.get_trials(deepcopy=False) if is_feasible(t)]
    values = [[trial_result(t)[k] for k in OBJECTIVES] for t in trials]
    front = []
    for i, a in enumerate(values):
        dominated = any(all(b[j] <= a[j] for j in range(len(a))) and any(b[j] < a[j] for j in range(len(a)))
                        for b in values if b is not a)
        if not dominated:
            front.append(trials[i])
    return front


def choose(study: Any, options: TuneOptions) -> Any | None:
    """The chosen trial (module docstring), or None without a feasible trial."""
    trials = [t for t in study.get_trials(deepcopy=False) if is_feasible(t)]
    if not trials:
        return None
    if options.objective == "weighted":
        return min(trials, key=lambda t: trial_result(t)["weighted"])
    front = pareto_trials(study)
    default = default_trial(study)
    if default is not None and is_feasible(default):
        gap = trial_result(default)[SIMILARITY]
        candidates = [t for t in front if trial_result(t)[SIMILARITY] <= gap + 1e-12]
        if candidates:
            return min(candidates, key=lambda t: trial_result(t)[TRACKING])
    low = {k: min(trial_result(t)[k] for t in front) for k in OBJECTIVES}
    high = {k: max(trial_result(t)[k] for t in front) for k in OBJECTIVES}

    def distance(t: Any) -> float:
        return math.fsum(((trial_result(t)[k] - low[k]) / ((high[k] - low[k]) or 1.0)) ** 2 for k in OBJECTIVES)

    return min(front, key=distance)


def toml_text(data: dict[str, Any], header: list[str]) -> str:
    """A TOML file of nested tables of scalars (what ``wbc run --params`` reads)."""
    lines = [f"# {line}" for line in header]

    def scalar(value: Any) -> str:
        if isinstance(value, bool):
            return "true" if value else "false"
        if isinstance(value, (int, float)):
            return repr(value) if isinstance(value, int) or math.isfinite(value) else (
                "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf"))
        return json.dumps(str(value))

    def table(name: str, body: dict[str, Any]) -> None:
        leaves = {k: v for k, v in body.items() if not isinstance(v, dict)}
        if leaves or not body:
            lines.append("")
            lines.append(f"[{name}]")
            lines.extend(f"{k} = {scalar(v)}" for k, v in leaves.items())
        for k, v in body.items():
            if isinstance(v, dict):
                table(f"{name}.{k}", v)

    for key, body in data.items():
        table(key, body)
    return "\n".join(lines) + "\n"


def params_of(trial: Any, space: Space) -> dict[str, Any]:
    """A trial's [controller], [tracking], [planner] tables."""
    return tables(space.values_of(trial.params))


def write_params(path: Path, trial: Any, space: Space, study: Any, scenario: str) -> None:
    result = trial_result(trial) or {}
    header = [f"wbc tune: study {study.study_name!r}, trial {trial.number}"
              + (" (the scenario's own parameters)" if trial.user_attrs.get("role") == "default" else ""),
              f"tracking p95 {1e3 * result.get(TRACKING, math.nan):.3f} mm, "
              f"S gap {result.get(SIMILARITY, math.nan):.3f}, tick {result.get(TICK, math.nan):.0f} us; "
              f"collisions, limit violations, QP failures, faults: "
              f"{', '.join(str(result.get(k)) for k in CONSTRAINTS)}",
              f"run it: wbc run {scenario} --params {path.name}"]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(toml_text(params_of(trial, space), header))


def write_csv(path: Path, study: Any, space: Space) -> None:
    names = [p.name for p in space.varied]
    extra = ("relaxed_ticks", "ticks", "weighted")
    columns = ["number", "state", "role", "feasible", "duration_s", *OBJECTIVES, *CONSTRAINTS, *extra, *names,
               "pruned_at", "worker", "error"]
    with path.open("w", newline="") as stream:
        writer = csv.writer(stream)
        writer.writerow(columns)
        for t in study.get_trials(deepcopy=False):
            result = trial_result(t) or {}
            duration = (t.datetime_complete - t.datetime_start).total_seconds() \
                if t.datetime_complete and t.datetime_start else None
            row = [t.number, t.state.name, t.user_attrs.get("role", ""), is_feasible(t), duration,
                   *(result.get(k) for k in OBJECTIVES), *(t.constraints.get(k) for k in CONSTRAINTS),
                   *(result.get(k) for k in extra), *(t.params.get(n) for n in names),
                   t.user_attrs.get("pruned_at", ""), t.user_attrs.get("worker", ""), t.user_attrs.get("error", "")]
            writer.writerow(["" if v is None else v for v in row])


def write_plots(out: Path, study: Any, options: TuneOptions, say: Callable[[str], None]) -> list[Path]:
    """The Pareto front (tracking p95 against S gap, infeasible trials apart), the parameter importances and
    the optimisation history, as PNG (optuna.visualization.matplotlib); a plot that cannot be made is skipped
    with a message."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import optuna
    from optuna.visualization import matplotlib as ovm

    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
    warnings.filterwarnings("ignore", message="PedAnovaImportanceEvaluator computes")
    done = [t for t in study.get_trials(deepcopy=False) if trial_result(t) is not None
            and t.state == optuna.trial.TrialState.COMPLETE]
    files = []
    multi = options.objective != "weighted"

    def save(name: str, make: Callable[[], Any]) -> None:
        try:
            ax = make()
            figure = (ax.flat[0] if hasattr(ax, "flat") else ax).get_figure()
            figure.set_size_inches(9, 6)
            figure.tight_layout()
            figure.savefig(out / name, dpi=100)
            plt.close(figure)
            files.append(out / name)
        except Exception as exc:  # too few trials for a plot, a degenerate space, ...
            say(f"plot {name} skipped: {exc}")
            plt.close("all")

    if multi:
        save("pareto_front.png", lambda: ovm.plot_pareto_front(
            study, targets=lambda t: (1e3 * t.values[0], t.values[1]),
            target_names=["tracking p95 (mm)", "1 - S p05 / S* p05"]))
    if len(done) >= 2:
        save("param_importances.png", lambda: ovm.plot_param_importances(
            study, target=(lambda t: t.values[0]) if multi else None,
            target_name="tracking p95 (m)" if multi else "weighted"))
    save("optimization_history.png", lambda: ovm.plot_optimization_history(
        study, target=(lambda t: 1e3 * t.values[0]) if multi else None,
        target_name="tracking p95 (mm)" if multi else "weighted"))
    return files


def write_results(out: Path, study: Any, space: Space, options: TuneOptions, scenario: Scenario,
                  say: Callable[[str], None]) -> tuple[Any | None, list[Path]]:
    """trials.csv, best.toml, pareto/*.toml and the plots (module docstring); returns the chosen trial and the
    files written."""
    files = [out / "trials.csv"]
    write_csv(files[0], study, space)
    chosen = choose(study, options)
    if chosen is not None:
        write_params(out / "best.toml", chosen, space, study, options.scenario)
        files.append(out / "best.toml")
        if options.objective != "weighted":
            for t in pareto_trials(study):
                path = out / "pareto" / f"trial-{t.number:04d}.toml"
                write_params(path, t, space, study, options.scenario)
                files.append(path)
    files += write_plots(out, study, options, say)
    return chosen, files


# -- validation ----------------------------------------------------------------------------------------------


def validate(options: TuneOptions, scenario: Scenario, space: Space, chosen: Any,
             say: Callable[[str], None]) -> dict[str, Any]:
    """The defaults and the chosen parameters on the held-out conditions, the nominal scenario and the nominal
    scenario at ``VALIDATION_RATE``: {"holdout": {...}, "nominal": {...}, "rate_500": {...}} each with
    "default" and "tuned" numbers."""
    robust = RobustConfig.from_table(space.robust, space.source)
    evaluator = Evaluator(scenario, robust, Path(options.out) / "cache")
    params = params_of(chosen, space)
    out: dict[str, Any] = {"trial": chosen.number, "holdout_seeds": holdout_seeds(options)}
    groups: list[tuple[str, list[Condition]]] = [
        ("nominal", [NOMINAL]), (f"rate_{VALIDATION_RATE:.0f}", [Condition(seed=0, rate_hz=VALIDATION_RATE)])]
    if options.holdout:
        say(f"validating on {options.holdout} held-out conditions")
        groups.insert(0, ("holdout", [evaluator.condition(s) for s in holdout_seeds(options)]))
    for name, conditions in groups:
        entry = {}
        for label, p in (("default", None), ("tuned", params)):
            runs = [evaluator.run(p, c) | {"condition": c.describe()} for c in conditions]
            entry[label] = aggregate(runs, options.quantile) | {"runs": runs}
        out[name] = entry
    return out


VALIDATION_ROWS = (("tracking p95 (mm)", TRACKING, 1e3), ("S gap 1 - S/S*", SIMILARITY, 1.0),
                   ("tick median (us)", TICK, 1.0), ("collisions", "collisions", 1),
                   ("limit violations", "joint_limit_violations", 1), ("QP failures", "qp_failures", 1),
                   ("relaxed ticks", "relaxed_ticks", 1), ("faults", "faults", 1))


def validation_table(validation: dict[str, Any]) -> str:
    """Tuned against default, side by side, per validation group."""
    lines = []
    for name in ("holdout", "nominal", f"rate_{VALIDATION_RATE:.0f}"):
        if name not in validation:
            continue
        entry = validation[name]
        title = {"holdout": f"held-out conditions (seeds {validation['holdout_seeds']}, worst case)",
                 "nominal": "nominal scenario"}.get(name, f"nominal scenario at {VALIDATION_RATE:.0f} Hz")
        lines.append(f"{title}:")
        lines.append(f"  {'':<20}{'default':>12}{'tuned':>12}{'change':>10}")
        for label, key, scale in VALIDATION_ROWS:
            a, b = entry["default"][key] * scale, entry["tuned"][key] * scale
            change = f"{100 * (b - a) / a:+.0f} %" if isinstance(a, float) and a else ""
            fmt = (lambda v: f"{v:.3f}") if isinstance(a, float) else str
            lines.append(f"  {label:<20}{fmt(a):>12}{fmt(b):>12}{change:>10}")
    return "\n".join(lines)


# -- wbc tune ------------------------------------------------------------------------------------------------


def tune(options: TuneOptions, say: Callable[[str], None] = print) -> int:
    """``wbc tune`` (module docstring): 0 when a feasible trial was chosen (and validated), 1 when the study
    holds none; bad input raises ``WbcError`` (the CLI's exit 2) before anything is written."""
    import optuna

    options.check()
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
    scenario = load_tuning_scenario(options)
    space = load_space(options.space)
    RobustConfig.from_table(space.robust, space.source)
    out = Path(options.out)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: exists and is not a directory")
    if options.storage:
        open_storage(options.storage, options.heartbeat)  # a clear error before DIR is made
    out.mkdir(parents=True, exist_ok=True)
    study = open_study(options, scenario, space, create=True)
    budget = trial_budget(options, scenario, RobustConfig.from_table(space.robust, space.source))
    running = len(study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)))
    if running:  # trials of a killed run, or live ones of other processes: their heartbeats tell which
        grace = math.ceil(3 * options.heartbeat) + 2
        say(f"{running} trial(s) marked running: waiting {grace + 1} s for their heartbeats")
        time.sleep(grace + 1)
    fail_stale(study, budget, options.heartbeat)
    (out / "space.toml").write_text(Path(space.source).read_text())
    before = finished_count(study)
    if options.timeout is not None:
        options.deadline = time.time() + options.timeout
    say(f"study {study.study_name!r} at {shown_url(storage_url(options))}: {before} of {options.trials} trials "
        f"done; {options.workers} worker(s), {options.sampler}, {options.objective}, "
        f"{options.robust or 'no'} randomised condition(s)")
    started = time.time()
    run_workers(options, study, say)
    fail_stale(study, budget, options.heartbeat)
    done = finished_count(study)
    elapsed = time.time() - started
    say(f"{done - before} trials in {elapsed:.0f} s ({(done - before) / max(elapsed, 1e-9):.2f} trials/s); "
        f"{done} in the study")
    chosen, files = write_results(out, study, space, options, scenario, say)
    summary: dict[str, Any] = {"study": study.study_name, "storage": shown_url(storage_url(options)),
                               "trials": done, "elapsed_s": elapsed, "new_trials": done - before}
    if chosen is None:
        say("no feasible trial: every finished trial had a collision, limit violation, QP failure or fault, "
            "or failed; nothing chosen")
        (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
        return 1
    result = trial_result(chosen)
    summary |= {"chosen": chosen.number, "result": result, "params": params_of(chosen, space)}
    say(f"chosen trial {chosen.number}: tracking p95 {1e3 * result[TRACKING]:.3f} mm, S gap {result[SIMILARITY]:.3f}"
        f", tick {result[TICK]:.0f} us -> {out / 'best.toml'}")
    if options.validate:
        validation = validate(options, scenario, space, chosen, say)
        (out / "validation.json").write_text(json.dumps(validation, indent=1) + "\n")
        summary["validation"] = {k: {s: {m: v[s][m] for m in (*OBJECTIVES, *CONSTRAINTS, "relaxed_ticks")}
                                     for s in ("default", "tuned")} for k, v in validation.items()
                                 if isinstance(v, dict) and "default" in v}
        say(validation_table(validation))
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=str) + "\n")
    say(f"wrote {len(files) + 2} files to {out}")
    return 0


def read_params(path: Path) -> dict[str, Any]:
    """A params file back (tests)."""
    return read_toml(path)
