"""A worker process of ``wbc tune`` (``python -m wbc.tune.worker OPTIONS_JSON INDEX``): trials of one study
until it is full (``wbc.tune.study.work``). SIGTERM stops it as Ctrl-C does: the trial in hand is recorded as
failed."""

from __future__ import annotations

import json
import signal
import sys
from collections.abc import Sequence

from wbc.errors import WbcError
from wbc.tune.study import TuneOptions, work


def main(argv: Sequence[str]) -> int:
    options = TuneOptions(**json.loads(argv[0]))
    index = int(argv[1]) if len(argv) > 1 else 0

    def stop(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, stop)
    try:
        return work(options, index)
    except WbcError as exc:
        print(f"wbc tune worker {index}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main(sys.argv[1:]))
