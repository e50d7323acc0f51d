"""The search space of ``wbc tune``: which scenario parameters a study varies, over which ranges.

A space file is TOML whose tables mirror a scenario's (``[tracking]``, ``[controller]`` with its sub-tables
``[controller.obstacles]``, ``[controller.joint_limits]``, ``[controller.penalty]``, and ``[planner]``). Each
entry names a field of that table's config (``wbc.tracking.TrackingConfig``, ``wbc.controller_config
.ControllerConfig``, ``wbc.planner.PlannerConfig``) and is either

- a range ``{ low = A, high = B }`` of a number field, with ``log = true`` for a log scale (A > 0) and
  ``int = true`` for integers (an integer field is always sampled as integers), or
- a bare value: the field is fixed at it (any type the field takes).

A ``[robust]`` table sets the ranges of the randomised conditions (``wbc.tune.conditions.RobustConfig``).
``default_space.toml`` beside this file is the default, used without ``--space``; a file given with
``--space`` replaces it whole (its ``[robust]`` table, if any, only the keys it names).

Every value is checked when the file is read: an unknown table or field, a range on a non-number field, low
not below high, a log range not above 0, or an end outside the field's own range is a ``ConfigError`` naming
the file, the field and the value. A trial's values map onto the scenario with ``wbc.scenario.with_overrides``
(``Space.tables``).
"""

from __future__ import annotations

import math
import typing
from dataclasses import dataclass, fields, is_dataclass
from pathlib import Path
from typing import Any

from wbc.controller_config import ControllerConfig
from wbc.errors import ConfigError, InputError
from wbc.fields import Fields, dataclass_from_mapping, read_toml, shown
from wbc.planner import PlannerConfig
from wbc.tracking import TrackingConfig

DEFAULT_SPACE = Path(__file__).with_name("default_space.toml")
TABLES: dict[str, type] = {"tracking": TrackingConfig, "controller": ControllerConfig, "planner": PlannerConfig}
_RANGE_KEYS = ("low", "high", "log", "int")


@dataclass(frozen=True)
class Parameter:
    """One varied or fixed field: ``name`` dotted from the scenario's top ('tracking.hand_weight',
    'controller.obstacles.gain'); a range [low, high] (``log``, ``integer``) or a ``fixed`` value."""

    name: str
    low: float | None = None
    high: float | None = None
    log: bool = False
    integer: bool = False
    fixed: Any = None

    @property
    def varied(self) -> bool:
        return self.fixed is None

    def suggest(self, trial: Any) -> Any:
        """This parameter's value for an Optuna ``trial`` (its own value if fixed)."""
        if not self.varied:
            return self.fixed
        if self.integer:
            return trial.suggest_int(self.name, int(self.low), int(self.high), log=self.log)
        return trial.suggest_float(self.name, float(self.low), float(self.high), log=self.log)

    def distribution(self) -> Any:
        """The Optuna distribution of a varied parameter."""
        import optuna

        if self.integer:
            return optuna.distributions.IntDistribution(int(self.low), int(self.high), log=self.log)
        return optuna.distributions.FloatDistribution(float(self.low), float(self.high), log=self.log)


@dataclass(frozen=True)
class Space:
    """The parameters of a study (module docstring), the ``robust`` table as given (may be empty) and the file
    it came from."""

    parameters: tuple[Parameter, ...]
    robust: dict[str, Any]
    source: str

    @property
    def varied(self) -> tuple[Parameter, ...]:
        return tuple(p for p in self.parameters if p.varied)

    def suggest(self, trial: Any) -> dict[str, Any]:
        """Dotted name -> value for an Optuna trial (fixed ones included)."""
        return {p.name: p.suggest(trial) for p in self.parameters}

    def values_of(self, params: dict[str, Any]) -> dict[str, Any]:
        """Dotted name -> value of an Optuna trial's ``params``, the fixed ones added."""
        return {p.name: (params[p.name] if p.varied else p.fixed) for p in self.parameters if
                not p.varied or p.name in params}

    def fingerprint(self) -> list[list[Any]]:
        """The space as plain data, to compare the spaces of processes joining one study."""
        return [[p.name, p.low, p.high, p.log, p.integer, p.fixed] for p in self.parameters]


def tables(values: dict[str, Any]) -> dict[str, Any]:
    """Dotted name -> value as nested ``[controller]``, ``[tracking]``, ``[planner]`` tables (the ``--params``
    file format of ``wbc run``, ``wbc.scenario.with_overrides``)."""
    out: dict[str, Any] = {}
    for name, value in values.items():
        *path, leaf = name.split(".")
        table = out
        for key in path:
            table = table.setdefault(key, {})
        table[leaf] = value
    return out


def _field_types(cls: type) -> dict[str, Any]:
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in fields(cls)}


def _walk(table: Fields, cls: type, prefix: str, out: list[Parameter]) -> None:
    """The parameters of ``table`` (of dataclass ``cls``) into ``out``."""
    types = _field_types(cls)
    table.keys(types)
    for key, value in table.items():
        kind = types[key]
        name = f"{prefix}.{key}"
        if is_dataclass(kind):
            _walk(table.table(key), kind, name, out)
            continue
        if isinstance(value, dict):
            out.append(_range(table.table(key), kind, cls, key, name))
        else:
            _check_value(table, cls, key, value)
            out.append(Parameter(name, fixed=value))


def _check_value(table: Fields, cls: type, key: str, value: Any, label: str | None = None) -> None:
    """``value`` is one the field ``key`` of ``cls`` takes (its type and its own range), else a ``ConfigError``
    naming the space file and the field."""
    try:
        dataclass_from_mapping(cls, {key: value}, table.file, table.path)
    except ConfigError as exc:
        text = str(exc)
        raise ConfigError(text if label is None else f"{text} ({label} of the range)") from None
    except InputError as exc:  # a config whose own check raises InputError (TrackingConfig): name the file
        text = f"{table.file}: {table.path}.{exc}"
        raise ConfigError(text if label is None else f"{text} ({label} of the range)") from None


def _range(entry: Fields, kind: Any, cls: type, key: str, name: str) -> Parameter:
    entry.keys(_RANGE_KEYS, required=("low", "high"))
    if kind not in (float, int):
        raise ConfigError(f"{entry.file}: {entry.path} = {shown(dict(entry.data))}: expected a fixed value: "
                          f"{name} is not a number field, so it takes no range")
    integer = kind is int or (entry.boolean("int") if "int" in entry.data else False)
    log = entry.boolean("log") if "log" in entry.data else False
    low, high = entry.number("low"), entry.number("high")
    if integer:
        low, high = (entry.integer("low"), entry.integer("high"))
    if not low < high:
        raise entry.error("high", f"a number above low = {low}")
    if log and not low > 0:
        raise entry.error("low", "a number > 0 for a log range")
    parent = Fields({key: low}, entry.file, entry.path.rsplit(".", 1)[0])
    for label, value in (("low", low), ("high", high)):
        _check_value(parent, cls, key, int(value) if kind is int else float(value), label)
    if kind is float and not integer and not math.isfinite(high):
        raise entry.error("high", "a finite number")
    return Parameter(name, low, high, log, integer)


def parse_space(data: Any, source: str) -> Space:
    """A ``Space`` from parsed TOML ``data``; ``source`` names the file in errors."""
    top = Fields(data, source)
    top.keys((*TABLES, "robust"))
    out: list[Parameter] = []
    for key, cls in TABLES.items():
        if key in top.data:
            _walk(top.table(key), cls, key, out)
    robust = dict(top.table("robust", {}).data)
    from wbc.tune.conditions import RobustConfig  # the [robust] table's check

    RobustConfig.from_table(robust, source)
    if not any(p.varied for p in out):
        raise ConfigError(f"{source}: no parameter is varied (every entry is fixed; give a range {{ low, high }})")
    return Space(tuple(out), robust, source)


def load_space(path: str | Path | None = None) -> Space:
    """The space file at ``path`` (default ``DEFAULT_SPACE``); ``ConfigError`` naming the file and field."""
    path = DEFAULT_SPACE if path is None else Path(path)
    if not path.is_file():
        raise ConfigError(f"--space {path}: no such file")
    return parse_space(read_toml(path), str(path))


def scenario_values(space: Space, raw: dict[str, Any]) -> dict[str, Any]:
    """Dotted name -> the value a resolved scenario (``Scenario.raw``) has for each varied parameter of
    ``space``: the untuned controller, the study's first trial."""
    out = {}
    for p in space.varied:
        value: Any = raw
        for key in p.name.split("."):
            value = value[key]
        out[p.name] = value
    return out
