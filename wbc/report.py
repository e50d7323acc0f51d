"""One self-contained HTML page of one or more run folders (``wbc report DIR [DIR2 ...]``).

The page holds, for the runs side by side: the metrics table (one column per run, the per-phase numbers
below it); interactive curves of S(t) with its ceiling S*(t), the tracking error, the closest distances and
the conventional and proposed manipulability (plotly, from each run's ``record.npz``); each run's video;
its PNG plots; and the scenario and parameters it ran with (``scenario.json``, ``params.json``).

Self-contained, so it opens offline and can be mailed as one file: plotly.js is inlined once (the copy the
plotly wheel ships, ``plotly.offline.get_plotlyjs``), the PNG plots and the video are embedded as base64 data
URIs (a video is found as the run's ``params.json`` ``options.video``, else ``DIR/video.mp4``, else the
folder's first ``.mp4``), and nothing on the page refers to another file or to the network.
"""

from __future__ import annotations

import base64
import html
import json
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from wbc.errors import InputError
from wbc.record import RunRecord, load_record

MAX_CURVE_POINTS = 3000  # samples per interactive curve
SKIPPED_METRICS = ("hands", "stages", "phases")  # nested entries, shown apart or not at all
PHASE_KEYS = ("hand", "s_index_p05", "s_index_median", "s_ceiling_p05", "p95_tracking_error_m",
              "max_tracking_error_m")

_STYLE = """
body { font-family: system-ui, -apple-system, "Segoe UI", sans-serif; margin: 1.5em auto; max-width: 1200px;
       padding: 0 1em; color: #222; }
h1 { font-size: 1.6em; } h2 { margin-top: 1.6em; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; font-size: 0.9em; }
th, td { border: 1px solid #ddd; padding: 0.25em 0.6em; text-align: right; }
th:first-child, td:first-child { text-align: left; font-family: ui-monospace, monospace; }
thead th { background: #f3f3f3; }
.plot { width: 100%; height: 420px; }
.videos { display: flex; flex-wrap: wrap; gap: 1em; }
.videos figure { margin: 0; } video { max-width: 100%; width: 640px; background: #000; }
.pngs { display: flex; flex-wrap: wrap; gap: 0.8em; } .pngs img { max-width: 100%; border: 1px solid #eee; }
pre { background: #f7f7f7; padding: 0.6em; overflow-x: auto; font-size: 0.8em; max-height: 30em; }
.note { color: #666; }
"""


@dataclass
class RunFolder:
    """One run folder as the report reads it: ``label`` (unique on the page), ``metrics``, ``scenario`` and
    ``params`` (the JSON files; empty where missing), ``record`` (None where missing), ``plots`` (PNG paths)
    and ``video`` (an .mp4 path or None)."""

    path: Path
    label: str
    metrics: dict[str, Any]
    scenario: dict[str, Any] = field(default_factory=dict)
    params: dict[str, Any] = field(default_factory=dict)
    record: RunRecord | None = None
    plots: list[Path] = field(default_factory=list)
    video: Path | None = None


def _json(path: Path) -> dict[str, Any]:
    if not path.is_file():
        return {}
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not valid JSON ({exc})") from None


def find_video(folder: Path, params: dict[str, Any]) -> Path | None:
    """The run's video: params.json's ``options.video`` (as given, or relative to the folder) if it exists, else
    ``video.mp4`` in the folder, else its first ``.mp4``."""
    given = (params.get("options") or {}).get("video")
    candidates = [Path(given), folder / Path(given).name] if given else []
    candidates.append(folder / "video.mp4")
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    found = sorted(folder.glob("*.mp4"))
    return found[0] if found else None


def load_run(directory: str | Path, label: str | None = None) -> RunFolder:
    """A run folder (``InputError`` naming it when it has no ``metrics.json``)."""
    from wbc.plots import PLOT_NAMES  # the plots in their usual order, then any other PNG of the folder

    folder = Path(directory)
    if not (folder / "metrics.json").is_file():
        raise InputError(f"{directory}: no metrics.json (not a wbc run folder)")
    params = _json(folder / "params.json")
    record = load_record(folder / "record.npz") if (folder / "record.npz").is_file() else None
    plots = [folder / name for name in PLOT_NAMES if (folder / name).is_file()]
    plots += [p for p in sorted(folder.glob("*.png")) if p not in plots]
    return RunFolder(folder, label or folder.name, _json(folder / "metrics.json"), _json(folder / "scenario.json"),
                     params, record, plots, find_video(folder, params))


def _labels(directories: Sequence[str | Path]) -> list[str]:
    """Each folder's name, or its path as given where two names would be the same."""
    names = [Path(d).name or str(d) for d in directories]
    return [name if names.count(name) == 1 else str(d) for name, d in zip(names, directories, strict=True)]


def _cell(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float):
        return f"{value:.4g}"
    return html.escape(str(value))


def metrics_table(runs: Sequence[RunFolder]) -> str:
    """The metrics, one column per run, one row per scalar metric any run has (``wbc.run.METRIC_KEYS``
    first)."""
    from wbc.run import METRIC_KEYS

    keys: list[str] = [k for k in METRIC_KEYS if any(k in r.metrics for r in runs)]
    for run in runs:
        keys += [k for k, v in run.metrics.items() if k not in keys and k not in SKIPPED_METRICS
                 and not isinstance(v, dict | list)]
    head = "".join(f"<th>{html.escape(r.label)}</th>" for r in runs)
    rows = "".join(f"<tr><td>{html.escape(k)}</td>" + "".join(f"<td>{_cell(r.metrics.get(k))}</td>" for r in runs)
                   + "</tr>" for k in keys)
    return f'<table class="metrics"><thead><tr><th>metric</th>{head}</tr></thead><tbody>{rows}</tbody></table>'


def phase_table(runs: Sequence[RunFolder]) -> str:
    """Per run and path phase: the lead hand's S p05 and median, S* p05, tracking p95 and max."""
    rows = []
    for run in runs:
        for phase, values in (run.metrics.get("phases") or {}).items():
            rows.append(f"<tr><td>{html.escape(run.label)} / {html.escape(phase)}</td>"
                        + "".join(f"<td>{_cell(values.get(k))}</td>" for k in PHASE_KEYS) + "</tr>")
    if not rows:
        return '<p class="note">no path phase</p>'
    head = "".join(f"<th>{k}</th>" for k in PHASE_KEYS)
    return f'<table class="phases"><thead><tr><th>run / phase</th>{head}</tr></thead><tbody>{"".join(rows)}</tbody>' \
           f"</table>"


def _thin(t: np.ndarray) -> slice:
    return slice(None, None, max(1, -(-t.size // MAX_CURVE_POINTS)))


def _finite(values: np.ndarray) -> bool:
    return bool(np.isfinite(values).any())


def curve_figures(runs: Sequence[RunFolder]) -> list[tuple[str, Any]]:
    """(element id, plotly figure) of the interactive curves: S and S*, tracking error, distances,
    manipulability; every run's curves on each, over run time."""
    import plotly.graph_objects as go
    from plotly.colors import qualitative

    palette = qualitative.Plotly
    similarity, tracking, distance, manipulability = go.Figure(), go.Figure(), go.Figure(), go.Figure()
    colour = 0

    def line(dash: str = "solid", shape: str = "linear") -> dict[str, str]:
        return {"color": palette[colour % len(palette)], "dash": dash, "shape": shape}

    for run in runs:
        record = run.record
        if record is None or record.t.size == 0:
            continue
        t, step = record.t, _thin(record.t)

        for side, hand in record.hands.items():  # one colour per run and hand: S solid, S* dashed
            name = f"{run.label} {side}"
            if _finite(hand.s_index):
                similarity.add_trace(go.Scatter(x=t[step], y=hand.s_index[step], name=f"{name} S", mode="lines",
                                                line=line(), legendgroup=run.label))
            if _finite(hand.s_ceiling):
                similarity.add_trace(go.Scatter(x=hand.t_ceiling, y=hand.s_ceiling, name=f"{name} S*",
                                                mode="lines", line=line("dash", "hv"), legendgroup=run.label))
            error = hand.error
            if _finite(error):
                tracking.add_trace(go.Scatter(x=t[step], y=1e3 * error[step], name=name, mode="lines",
                                              line=line(), legendgroup=run.label))
            for label, values, dash in (("conventional", hand.manipulability_conventional, "solid"),
                                        ("proposed", hand.manipulability_proposed, "dot")):
                if _finite(values):
                    manipulability.add_trace(go.Scatter(x=t[step], y=values[step], name=f"{name} {label}",
                                                        mode="lines", line=line(dash), legendgroup=run.label))
            colour += 1
        for label, values, dash in (("obstacle", record.obstacle_distance, "solid"),
                                    ("self", record.self_distance, "dot")):
            if _finite(values):
                distance.add_trace(go.Scatter(x=t[step], y=1e3 * values[step], name=f"{run.label} {label}",
                                              mode="lines", line=line(dash), legendgroup=run.label))
    titles = (("curve-similarity", similarity, "similarity S(t) and static ceiling S*(t)", "S (1)"),
              ("curve-tracking", tracking, "tracking error", "error (mm)"),
              ("curve-distance", distance, "closest distances", "distance (mm)"),
              ("curve-manipulability", manipulability, "translational manipulability", "w (m³/rad³)"))
    out = []
    for element, figure, title, unit in titles:
        figure.update_layout(title=title, xaxis_title="t (s)", yaxis_title=unit, template="plotly_white",
                             margin={"l": 60, "r": 20, "t": 50, "b": 50}, hovermode="x unified")
        if element == "curve-similarity":
            figure.update_yaxes(range=[-0.03, 1.03])
        out.append((element, figure))
    return out


def _data_uri(path: Path, kind: str) -> str:
    return f"data:{kind};base64," + base64.b64encode(path.read_bytes()).decode("ascii")


def _pre(data: dict[str, Any]) -> str:
    return f"<pre>{html.escape(json.dumps(data, indent=1))}</pre>" if data else '<p class="note">missing</p>'


def build_report(directories: Sequence[str | Path], title: str | None = None) -> str:
    """The page (module docstring) of the run folders, as one HTML string."""
    import plotly
    from plotly.offline import get_plotlyjs

    from wbc import __version__

    if not directories:
        raise InputError("report: no run folder given")
    runs = [load_run(d, label) for d, label in zip(directories, _labels(directories), strict=True)]
    title = title or "wbc runs: " + ", ".join(r.label for r in runs)
    parts = [f"<h1>{html.escape(title)}</h1>",
             f'<p class="note">{len(runs)} run{"s" if len(runs) > 1 else ""}, made by wbc {__version__} on '
             f'{time.strftime("%Y-%m-%d %H:%M")} (plotly {plotly.__version__}); '
             f"scenarios: {html.escape(', '.join(str(r.metrics.get('scenario', '?')) for r in runs))}</p>",
             '<nav><a href="#metrics">metrics</a> · <a href="#curves">curves</a> · <a href="#videos">videos</a> · '
             '<a href="#plots">plots</a> · <a href="#setup">scenario and parameters</a></nav>',
             '<h2 id="metrics">Metrics</h2>', metrics_table(runs), "<h3>Per path phase</h3>", phase_table(runs),
             '<h2 id="curves">Curves</h2>']
    missing = [r.label for r in runs if r.record is None]
    if missing:
        parts.append(f'<p class="note">no record.npz in {html.escape(", ".join(missing))}: no curves of it</p>')
    for element, figure in curve_figures(runs):
        parts.append(figure.to_html(full_html=False, include_plotlyjs=False, div_id=element,
                                    default_height="420px", config={"displaylogo": False, "responsive": True}))
    parts.append('<h2 id="videos">Videos</h2>')
    videos = [r for r in runs if r.video is not None]
    if videos:
        parts.append('<div class="videos">' + "".join(
            f'<figure><video controls muted loop playsinline preload="metadata" '
            f'src="{_data_uri(r.video, "video/mp4")}"></video>'
            f"<figcaption>{html.escape(r.label)} ({html.escape(r.video.name)})</figcaption></figure>"
            for r in videos) + "</div>")
    else:
        parts.append('<p class="note">no video (wbc run ... --video, or wbc render DIR)</p>')
    parts.append('<h2 id="plots">Plots</h2>')
    for run in runs:
        images = "".join(f'<img class="plot-png" alt="{html.escape(p.name)}" title="{html.escape(p.name)}" '
                         f'src="{_data_uri(p, "image/png")}">' for p in run.plots)
        parts.append(f"<details open><summary>{html.escape(run.label)} ({len(run.plots)} plots)</summary>"
                     f'<div class="pngs">{images or "<p class=note>no plots</p>"}</div></details>')
    parts.append('<h2 id="setup">Scenario and parameters</h2>')
    for run in runs:
        parts.append(f"<details><summary>{html.escape(run.label)}: scenario.json</summary>{_pre(run.scenario)}"
                     f"</details><details><summary>{html.escape(run.label)}: params.json</summary>"
                     f"{_pre(run.params)}</details>")
    return (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>'
            f'<meta name="viewport" content="width=device-width, initial-scale=1"><style>{_STYLE}</style>'
            f'<script type="text/javascript">{get_plotlyjs()}</script></head><body>{"".join(parts)}</body></html>\n')


def write_report(directories: Sequence[str | Path], out: str | Path, title: str | None = None) -> int:
    """Write ``build_report`` to ``out``; returns its size in bytes."""
    page = build_report(directories, title).encode("utf-8")
    Path(out).write_bytes(page)
    return len(page)
