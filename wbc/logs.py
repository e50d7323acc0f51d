"""Tick logs: one MCAP file per run, JSON messages, readable after a crash.

Format choice: MCAP (opens in Foxglove, typed channels) written *unchunked*, with the file flushed after
every message. A chunked MCAP keeps up to a whole chunk in memory, so a crash loses the last ticks (measured:
37 of 200 ticks with 4 kB chunks); unchunked, every message is a complete record in the file as soon as it
is flushed, and ``read_log`` returns every complete record of a truncated file (a missing footer or a
half-written last record only marks the log ``truncated``).

Channels: ``/meta`` (one message: rate, backend, joint names), ``/tick`` (one per tick: state, command,
timing, diagnostics) and ``/event`` (start, faults, stop reason). Log time is the loop time in ns.
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from mcap.exceptions import McapError
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader
from mcap.writer import Writer

from wbc.errors import ConfigError

CHANNELS = ("/meta", "/tick", "/event")


def _json_default(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        if value.dtype.kind == "f" and not np.all(np.isfinite(value)):
            return np.where(np.isfinite(value), value, None).tolist()  # JSON has no NaN: null
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"not JSON-serialisable: {type(value).__name__}")


def to_json(record: dict[str, Any]) -> bytes:
    """``record`` as compact JSON; numpy arrays become lists, their non-finite entries null."""
    return json.dumps(record, default=_json_default, separators=(",", ":")).encode()


class TickLog:
    """Writer of a run's log; every ``write`` is on disk (in the OS cache) when it returns.

    Args:
        path: the ``.mcap`` file to create (parent folders are created).
        metadata: JSON-serialisable description of the run, the ``/meta`` message.
    """

    def __init__(self, path: str | Path, metadata: dict[str, Any]) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: BinaryIO = self.path.open("wb")
        self._writer = Writer(self._file, use_chunking=False)
        self._writer.start(profile="", library="wbc")
        schema = self._writer.register_schema("wbc.json", "jsonschema", b'{"type":"object"}')
        self._channels = {name: self._writer.register_channel(name, "json", schema) for name in CHANNELS}
        self._open = True
        self.write("/meta", 0.0, metadata)

    def write(self, channel: str, t: float, record: dict[str, Any]) -> None:
        """Append ``record`` on ``channel`` at loop time ``t`` (s) and flush it to the OS."""
        stamp = max(0, round(t * 1e9))
        self._writer.add_message(self._channels[channel], stamp, to_json(record), stamp)
        self._file.flush()

    def close(self) -> None:
        """Write the MCAP summary and footer; safe to call twice."""
        if self._open:
            self._open = False
            self._writer.finish()
            self._file.close()


@dataclass
class LogContents:
    """What ``read_log`` found: the ``/meta`` record, the ticks and events in order, and whether the file
    ended before its footer (a crash or a kill)."""

    meta: dict[str, Any] = field(default_factory=dict)
    ticks: list[dict[str, Any]] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)
    truncated: bool = False


def read_log(path: str | Path) -> LogContents:
    """Read a tick log, tolerating a truncated tail (see the module docstring)."""
    path = Path(path)
    out = LogContents(truncated=True)
    channels: dict[int, str] = {}
    with path.open("rb") as stream:
        try:
            for record in StreamReader(stream, skip_magic=False).records:
                if isinstance(record, Channel):
                    channels[record.id] = record.topic
                elif isinstance(record, Message):
                    data = json.loads(record.data)
                    topic = channels.get(record.channel_id)
                    if topic == "/meta":
                        out.meta = data
                    elif topic == "/tick":
                        out.ticks.append(data)
                    elif topic == "/event":
                        out.events.append(data)
            out.truncated = False
        except (McapError, struct.error, json.JSONDecodeError) as exc:
            if not out.meta:
                raise ConfigError(f"{path}: not a wbc tick log ({exc})") from exc
    return out
