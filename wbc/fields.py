"""Typed reading of input files and values: every loader reads its file and fields through these.

A file is read as bytes and decoded as UTF-8, then parsed; a value is checked for its type (table, number,
integer, string, list) and range. Every failure is one ``ConfigError`` (or the caller's ``error`` class)
whose message names the file, the field and the value, e.g. ``robot.toml: base.wheel_radius = 'big':
expected a finite number > 0``; a loader never lets a raw ``TypeError``, ``OverflowError`` or
``UnicodeDecodeError`` through.
"""

from __future__ import annotations

import json
import math
import numbers
import sys
import typing
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import fields, is_dataclass
from pathlib import Path
from typing import Any

import numpy as np

from wbc.errors import ConfigError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

_MISSING: Any = object()
_SHOWN = 60  # characters of a value shown in a message


def shown(value: Any) -> str:
    """``repr(value)`` cut to a readable length (a fuzzer's 401-digit integer would fill the screen)."""
    try:
        text = repr(value)
    except ValueError:  # an int beyond Python's int-to-str digit limit
        text = "<an integer too long to print>"
    return text if len(text) <= _SHOWN else text[: _SHOWN - 3] + "..."


def read_text(path: Path) -> str:
    """The file's text, decoded as UTF-8; ``ConfigError`` if it cannot be read or is not UTF-8."""
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from exc
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        raise ConfigError(f"{path}: not UTF-8 text: byte {raw[exc.start]:#04x} on line {line}") from None


def parse_json(text: str, where: str, error: type[Exception] = ConfigError) -> Any:
    """JSON ``text``; ``error`` naming ``where`` if it is not valid JSON."""
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise error(f"{where}: not valid JSON ({exc.msg} at position {exc.pos}): {shown(text)}") from None
    except (ValueError, RecursionError) as exc:  # integers beyond the digit limit, nesting beyond the stack
        raise error(f"{where}: not valid JSON: {exc}") from None


def parse_toml(text: str, where: str) -> dict[str, Any]:
    """TOML ``text``; ``ConfigError`` naming ``where`` if it is not valid TOML."""
    try:
        return tomllib.loads(text)
    except (ValueError, RecursionError) as exc:  # TOMLDecodeError is a ValueError, as is a too-long integer
        raise ConfigError(f"{where}: invalid TOML: {exc}") from None


def read_toml(path: Path) -> dict[str, Any]:
    """A TOML file, read and parsed; ``ConfigError`` naming the file."""
    return parse_toml(read_text(path), str(path))


def _fail(error: type[Exception], field: str, value: Any, expected: str) -> Exception:
    return error(f"{field} = {shown(value)}: expected {expected}")


def _range(at_least: float | None, above: float | None, below: float | None, at_most: float | None) -> str:
    low = f"[{at_least}" if at_least is not None else f"({above}" if above is not None else None
    high = f"{at_most}]" if at_most is not None else f"{below})" if below is not None else None
    if low and high:
        return f" in {low}, {high}"
    if low:
        return f" {'>=' if at_least is not None else '>'} {low[1:]}"
    if high:
        return f" {'<=' if at_most is not None else '<'} {high[:-1]}"
    return ""


def _in_range(x: float, at_least: float | None, above: float | None, below: float | None,
              at_most: float | None) -> bool:
    return ((at_least is None or x >= at_least) and (above is None or x > above)
            and (below is None or x < below) and (at_most is None or x <= at_most))


def number(value: Any, field: str, *, at_least: float | None = None, above: float | None = None,
           below: float | None = None, at_most: float | None = None, finite: bool = True,
           error: type[Exception] = ConfigError) -> float:
    """``value`` as a float: an int or float (not a bool) that fits a float, finite unless ``finite`` is
    False (NaN is never accepted), inside the given bounds; else ``error`` naming ``field`` and the value."""
    x = math.nan
    if isinstance(value, numbers.Real) and not isinstance(value, bool):
        try:
            x = float(value)
        except OverflowError:  # an integer beyond the float range
            pass
    if math.isnan(x) or (finite and math.isinf(x)) or not _in_range(x, at_least, above, below, at_most):
        kind = "a finite number" if finite else "a number"
        raise _fail(error, field, value, kind + _range(at_least, above, below, at_most))
    return x


def integer(value: Any, field: str, *, at_least: int | None = None, at_most: int | None = None,
            error: type[Exception] = ConfigError) -> int:
    """``value`` as an int (an integral type, not a bool), inside the given bounds; else ``error``."""
    if (not isinstance(value, numbers.Integral) or isinstance(value, bool)
            or not _in_range(int(value), at_least, None, None, at_most)):
        raise _fail(error, field, value, "an integer" + _range(at_least, None, None, at_most))
    return int(value)


def string(value: Any, field: str, error: type[Exception] = ConfigError) -> str:
    """``value`` if it is a non-empty string; else ``error``."""
    if not isinstance(value, str) or not value:
        raise _fail(error, field, value, "a non-empty string")
    return value


def _sequence(value: Any) -> bool:
    return isinstance(value, Sequence) and not isinstance(value, (str, bytes))


def strings(value: Any, field: str) -> tuple[str, ...]:
    """``value`` as a tuple of non-empty strings; else ``ConfigError``."""
    if not _sequence(value) or not all(isinstance(v, str) and v for v in value):
        raise _fail(ConfigError, field, value, "a list of non-empty strings")
    return tuple(value)


def numbers_of(value: Any, field: str, length: int) -> np.ndarray:
    """``value`` as ``length`` finite numbers, shape (length,); else ``ConfigError``."""
    if _sequence(value) and len(value) == length:
        try:
            return np.array([number(v, field) for v in value])
        except ConfigError:
            pass
    raise _fail(ConfigError, field, value, f"{length} finite numbers")


class Fields:
    """One table of a file, at dotted ``path`` (empty: the top level); its getters check a field's type and
    range, and name ``file: path.key`` in every error."""

    def __init__(self, data: Any, file: str, path: str = "") -> None:
        if not isinstance(data, Mapping):
            raise _fail(ConfigError, f"{file}: {path or 'top level'}", data, "a table")
        self.data: Mapping[str, Any] = data
        self.file, self.path = file, path

    def name(self, key: str) -> str:
        """The dotted path of ``key``."""
        return f"{self.path}.{key}" if self.path else str(key)

    def label(self, key: str) -> str:
        """``file: path.key``, the start of every message about ``key``."""
        return f"{self.file}: {self.name(key)}"

    def error(self, key: str, expected: str) -> ConfigError:
        """A ``ConfigError`` for a present ``key`` whose value is not the ``expected``."""
        return ConfigError(f"{self.label(key)} = {shown(self.data[key])}: expected {expected}")

    def keys(self, known: Iterable[str] | None = None, required: Iterable[str] = ()) -> None:
        """Every key is ``known`` (None: any) and every ``required`` key is present."""
        if known is not None:
            known = list(known)
            unknown = sorted(str(k) for k in self.data if k not in known)
            if unknown:
                raise ConfigError(f"{self.file}: {self.path or 'top level'}: unknown field(s) {unknown} "
                                  f"(fields: {known})")
        for key in required:
            self.get(key)

    def get(self, key: str, default: Any = _MISSING) -> Any:
        """The raw value of ``key``, ``default`` if absent; without a default a missing key is an error."""
        if key in self.data:
            return self.data[key]
        if default is _MISSING:
            raise ConfigError(f"{self.file}: missing field {self.name(key)}")
        return default

    def items(self) -> Iterator[tuple[str, Any]]:
        return iter(self.data.items())

    def table(self, key: str, default: Any = _MISSING) -> Fields:
        """The sub-table ``key`` (``default``, a mapping, if absent)."""
        return Fields(self.get(key, default), self.file, self.name(key))

    def number(self, key: str, default: Any = _MISSING, **bounds: Any) -> float:
        """A number field (``number``'s bounds); ``default`` if absent."""
        value = self.get(key, default)
        return value if value is default else number(value, self.label(key), **bounds)

    def integer(self, key: str, default: Any = _MISSING, **bounds: Any) -> int:
        value = self.get(key, default)
        return value if value is default else integer(value, self.label(key), **bounds)

    def string(self, key: str, default: Any = _MISSING) -> str:
        value = self.get(key, default)
        return value if value is default else string(value, self.label(key))

    def boolean(self, key: str) -> bool:
        value = self.get(key)
        if not isinstance(value, bool):
            raise self.error(key, "true or false")
        return value

    def strings(self, key: str) -> tuple[str, ...]:
        return strings(self.get(key), self.label(key))

    def numbers(self, key: str, length: int) -> np.ndarray:
        return numbers_of(self.get(key), self.label(key), length)


def dataclass_from_mapping(cls: type, data: Any, source: str, path: str = "") -> Any:
    """The dataclass ``cls`` from the table at ``path`` of ``source`` (nested dataclasses from sub-tables):
    each field read as its annotated type (its range is the dataclass's own check, a ``ConfigError``), errors
    naming ``source: path.field``."""
    table = Fields(data, source, path)
    table.keys(f.name for f in fields(cls))
    hints = typing.get_type_hints(cls)
    kwargs: dict[str, Any] = {}
    for name, value in table.items():
        kind = hints[name]
        if is_dataclass(kind):
            kwargs[name] = dataclass_from_mapping(kind, value, source, table.name(name))
        elif kind is bool:
            kwargs[name] = table.boolean(name)
        elif kind is int:
            kwargs[name] = table.integer(name)
        elif kind is float:
            kwargs[name] = table.number(name, finite=False)  # whether inf is allowed is the dataclass's check
        else:
            kwargs[name] = table.string(name)
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        raise ConfigError(f"{source}: {path + '.' if path else ''}{exc}") from None
