"""``wbc tune``'s bad input: a clear error naming the file, field or value, exit code 2, no traceback, and
nothing written."""

from __future__ import annotations

import subprocess
import sys

import pytest

from wbc.cli import main


@pytest.mark.parametrize("args, words", [
    (["--space", "{space_bad}"], ["space.toml", "tracking.hand_gain.high", "0.1"]),
    (["--space", "{missing}"], ["--space", "no such file"]),
    (["--storage", "redis://localhost"], ["--storage", "redis://localhost", "expected a database URL"]),
    (["--sampler", "cmaes"], ["cmaes", "--objective weighted"]),
    (["--trials", "0"], ["--trials", "0"]),
    (["--quantile", "1.5"], ["--quantile", "1.5"]),
])
def test_bad_input_exits_2_naming_it(tmp_path, capsys, args, words):
    bad = tmp_path / "space.toml"
    bad.write_text("[tracking]\nhand_gain = { low = 0.2, high = 0.1 }\n")
    args = [a.format(space_bad=bad, missing=tmp_path / "none.toml") for a in args]
    out = tmp_path / "out"
    assert main(["tune", "obstacle_reach", "--out", str(out), *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith("wbc: error:") and "Traceback" not in err
    for word in words:
        assert word in err, err
    assert not out.exists()


def test_unknown_sampler_and_scenario(capsys, tmp_path):
    with pytest.raises(SystemExit) as info:
        main(["tune", "obstacle_reach", "--sampler", "bayes"])
    assert info.value.code == 2
    assert "--sampler" in capsys.readouterr().err
    assert main(["tune", "no_such_scenario", "--out", str(tmp_path / "o")]) == 2
    assert "no_such_scenario" in capsys.readouterr().err


def test_unreachable_storage_is_a_clear_error(tmp_path):
    out = tmp_path / "out"
    run = subprocess.run([sys.executable, "-m", "wbc.cli", "tune", "obstacle_reach", "--out", str(out), "--storage",
                          "postgresql://wbc:secret@127.0.0.1:1/none"], capture_output=True, text=True, timeout=120)
    assert run.returncode == 2
    assert "--storage postgresql://wbc:***@127.0.0.1:1/none: cannot open the study storage" in run.stderr
    assert "secret" not in run.stderr and "Traceback" not in run.stderr
    assert not out.exists()
