"""``wbc report`` (``wbc.report``): one self-contained page of run folders. Opened in headless Chromium (Debian's
``chromium``, driven over the DevTools pipe by ``tests/chromium.py``): the interactive plots drawn, the metrics
table, the PNG plots and a playable video present, no JavaScript error and no network request; a negative
control shows the request check sees a page that refers to the network. Bad input exits 2 naming it."""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import pytest

from tests.chromium import chromium, visit
from tests.see_runs import tiny_runs
from wbc.cli import main
from wbc.report import build_report


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, Path]:
    return tiny_runs(tmp_path_factory)


@pytest.fixture(scope="module")
def page(runs, tmp_path_factory) -> Path:
    """The report of the two runs side by side, written by ``wbc report``."""
    out = tmp_path_factory.mktemp("report") / "both.html"
    assert main(["report", str(runs["plain"]), str(runs["video"]), "--out", str(out)]) == 0
    return out


def need_chromium() -> None:
    if chromium() is None:
        if os.environ.get("CI"):
            pytest.fail("chromium is missing on CI: .ci/run installs Debian's chromium package")
        pytest.skip("chromium is not installed here (Debian's chromium package; .ci/run installs it)")


PAGE_STATE = """({
  plots: Array.from(document.querySelectorAll('.js-plotly-plot')).map(d => [d.id, (d.data || []).length,
                                                                             d.querySelectorAll('.main-svg').length]),
  columns: Array.from(document.querySelectorAll('table.metrics thead th')).map(th => th.textContent),
  rows: Array.from(document.querySelectorAll('table.metrics tbody tr')).map(tr => tr.firstChild.textContent),
  pngs: Array.from(document.querySelectorAll('img.plot-png')).map(i => i.complete && i.naturalWidth > 0),
  videos: Array.from(document.querySelectorAll('video')).map(v => ({ready: v.readyState, duration: v.duration,
                                                                   width: v.videoWidth,
                                                                   error: v.error && v.error.code})),
  links: Array.from(document.querySelectorAll('[src], [href]'))
    .map(e => e.getAttribute('src') || e.getAttribute('href'))
    .filter(u => !u.startsWith('data:') && !u.startsWith('#'))
})"""
READY = ("document.readyState === 'complete' && document.querySelectorAll('.js-plotly-plot .main-svg').length > 0"
         " && Array.from(document.querySelectorAll('video')).every(v => v.readyState >= 1 || v.error)")


def test_the_page_in_chromium_has_its_plots_table_and_video_and_makes_no_request(page, runs):
    need_chromium()
    seen = visit(page, PAGE_STATE, ready=READY, timeout=90.0)
    assert seen.ready, seen.value
    assert seen.network == [] and seen.exceptions == []
    assert seen.requests and seen.requests[0].startswith("file:")  # the check saw the page's own load
    state = seen.value
    plots = {element: (traces, svgs) for element, traces, svgs in state["plots"]}
    assert set(plots) == {"curve-similarity", "curve-tracking", "curve-distance", "curve-manipulability"}
    assert all(traces >= 2 and svgs >= 1 for traces, svgs in plots.values()), plots  # both runs, drawn
    assert state["columns"] == ["metric", "plain", "video"]
    assert {"s_index_p05", "s_ceiling_p05", "p95_tracking_error_m", "min_obstacle_distance_m"} <= set(state["rows"])
    assert len(state["pngs"]) == len(list(runs["video"].glob("*.png"))) >= 7 and all(state["pngs"])
    assert len(state["videos"]) == 1
    video = state["videos"][0]
    assert video["error"] is None and video["ready"] >= 1 and video["width"] == 320 and video["duration"] > 1.0
    assert state["links"] == []


def test_the_request_check_sees_a_page_that_refers_to_the_network(tmp_path):
    """Negative control: the same check on a page with an external script and image reports both (the names
    resolve to nothing here, so no connection is made)."""
    need_chromium()
    bad = tmp_path / "bad.html"
    bad.write_text('<!DOCTYPE html><html><head><script src="https://cdn.wbc-report-check.invalid/plotly.min.js">'
                   '</script></head><body><img src="http://images.wbc-report-check.invalid/x.png"><p>x</p></body>'
                   "</html>")
    seen = visit(bad, "document.querySelectorAll('p').length")
    assert seen.value == 1
    assert sorted(seen.network) == ["http://images.wbc-report-check.invalid/x.png",
                                    "https://cdn.wbc-report-check.invalid/plotly.min.js"]


def test_the_page_is_one_file_with_everything_inlined(runs):
    page = build_report([runs["video"]])
    assert page.count("<script") >= 5 and "data:video/mp4;base64," in page and "data:image/png;base64," in page
    markup = re.sub(r"<script[^>]*>.*?</script>", "", page, flags=re.S)  # the inlined code holds such strings
    assert not re.search(r"""(src|href)\s*=\s*["'](?!data:|#)""", markup)  # no reference to a file or a host
    assert json.loads((runs["video"] / "scenario.json").read_text())["name"] in page  # the scenario is shown


def test_report_of_one_folder_defaults_to_a_page_in_it(runs, capsys):
    assert main(["report", str(runs["plain"])]) == 0
    assert (runs["plain"] / "report.html").is_file() and "1 run)" in capsys.readouterr().out


@pytest.mark.parametrize(("make", "fragment"), [
    (lambda tmp, run: [str(tmp / "missing")], "missing: no metrics.json (not a wbc run folder)"),
    (lambda tmp, run: [str(run), "--out", str(tmp / "no" / "dir" / "r.html")], "cannot write: no directory"),
    (lambda tmp, run: [str(run), "--out", str(tmp)], "is a directory"),
    (lambda tmp, run: [str(run), "--out", str(run / "metrics.json" / "r.html")], "cannot write: no directory"),
    (lambda tmp, run: [str(run), "--out", str(tmp / "r.pdf")], "expected a .html or .htm file"),
])
def test_bad_report_input_exits_2_naming_it(make, fragment, runs, tmp_path, capsys):
    code = main(["report", *make(tmp_path, runs["plain"])])
    err = capsys.readouterr().err
    assert code == 2 and fragment in err and "Traceback" not in err, err
