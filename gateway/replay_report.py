"""The report of ``accelgw replay --report DIR``: ``index.html`` and its PNG plots.

Plots (matplotlib, the optional extra ``plots``, imported only here and only when a report is
asked for): each sensor's isolation statistic against its threshold, the health timeline of
every sensor and of the module, the specific force with the samples that were not valid
shaded, and the scale factors with the estimates the self-calibration made (and their
standard errors). ``index.html`` shows them with the table of events and, when the log held
the gateway's own Health frames, the live run's status changes next to the replay's.

Long runs are drawn from at most `MAX_POINTS` points per curve: buckets of consecutive samples
keep their largest statistic and their worst status, so that a short excursion still shows.
"""

from __future__ import annotations

import html
import math
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from fdir.estimate import MODE_NAMES, STATUS_NAMES
from gateway.replay import ReplayResult

__all__ = ["MAX_POINTS", "PLOTS", "residuals", "write_report"]

#: Points per curve at most (buckets of samples beyond).
MAX_POINTS = 4000
#: The PNG files written, with their titles, in the order index.html shows them.
PLOTS: tuple[tuple[str, str], ...] = (
    ("statistic.png", "Isolation statistic per sensor (1.0 = its threshold)"),
    ("health.png", "Health timeline"),
    ("force.png", "Specific force (grey: sample not valid)"),
    ("scale.png", "Scale factors and the self-calibration's estimates"),
    ("residuals.png", "Residual per sensor: its output / K - its axis . estimate (band: 3 sigma)"),
)
_STATUS_COLOURS = ("#4caf50", "#ffc107", "#f44336", "#2196f3", "#9e9e9e", "#000000")
_MODE_COLOURS = ("#4caf50", "#ffc107", "#f44336", "#000000")


def _buckets(count: int) -> int:
    """Samples per plotted point."""
    return max(1, math.ceil(count / MAX_POINTS))


def _reduce(values: npt.NDArray[Any], step: int, how: str = "max") -> npt.NDArray[Any]:
    """Buckets of ``step`` rows reduced to one (largest, or first)."""
    if step == 1:
        return values
    count = values.shape[0] // step * step
    head = values[:count].reshape(count // step, step, *values.shape[1:])
    reduced = np.nanmax(head, axis=1) if how == "max" else head[:, 0]
    tail = values[count:]
    if tail.shape[0]:
        last = np.nanmax(tail, axis=0) if how == "max" else tail[0]
        reduced = np.concatenate([reduced, last[np.newaxis]])
    return reduced


def write_report(result: ReplayResult, directory: Path) -> Path:
    """Write the plots and ``index.html`` into ``directory`` (made if missing).

    Returns
    -------
    pathlib.Path
        The path of ``index.html``.
    """
    import matplotlib

    matplotlib.use("Agg")  # files only: never a window, whatever the environment says
    import matplotlib.pyplot as plt

    directory.mkdir(exist_ok=True)
    step = _buckets(max(result.samples, 1))
    drawers = (_statistic, _health, _force, _scale, _residuals)
    for (name, title), draw in zip(PLOTS, drawers, strict=True):
        figure = draw(plt, result, step)
        figure.suptitle(title)
        figure.tight_layout(rect=(0.0, 0.0, 1.0, 0.95))  # room for the title
        figure.savefig(directory / name, dpi=90)
        plt.close(figure)
    index = directory / "index.html"
    index.write_text(_html(result), encoding="utf-8")
    return index


def _time(result: ReplayResult, step: int) -> npt.NDArray[np.float64]:
    return _reduce(result.t, step, "first")


def _statistic(plt: Any, result: ReplayResult, step: int) -> Any:
    n = len(result.labels)
    columns = 3
    rows = math.ceil(n / columns)
    figure, axes = plt.subplots(rows, columns, figsize=(12, 2.4 * rows), sharex=True, squeeze=False)
    t = _time(result, step)
    evidence = _reduce(result.run.evidence.astype(np.float64), step)
    for j, label in enumerate(result.labels):
        ax = axes[j // columns][j % columns]
        ax.plot(t, evidence[:, j], lw=0.8, color="#1565c0")
        ax.axhline(1.0, color="#c62828", ls="--", lw=0.8, label="threshold")
        ax.set_title(label, fontsize=9)
        ax.set_ylim(bottom=0.0)
        if j == 0:
            ax.legend(fontsize=7, loc="upper left")
    for k in range(n, rows * columns):
        axes[k // columns][k % columns].set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    return figure


def _health(plt: Any, result: ReplayResult, step: int) -> Any:
    from matplotlib.colors import BoundaryNorm, ListedColormap
    from matplotlib.patches import Patch

    labels = result.labels
    t = _time(result, step)
    status = _reduce(result.run.status.astype(np.float64), step)  # worst per bucket
    mode = _reduce(result.run.mode.astype(np.float64), step)
    figure, (ax_s, ax_m) = plt.subplots(
        2, 1, figsize=(12, 1.0 + 0.35 * len(labels)), sharex=True, height_ratios=[len(labels), 1]
    )
    # cells drawn at the samples' own times: the SYNC may have paused (a stalled start)
    edges = np.append(t, t[-1] + (t[-1] - t[0]) / max(len(t), 1)) if t.size else t
    cmap = ListedColormap(_STATUS_COLOURS)
    norm = BoundaryNorm(np.arange(len(STATUS_NAMES) + 1) - 0.5, cmap.N)
    rows = np.arange(len(labels) + 1) - 0.5
    if t.size:
        ax_s.pcolormesh(edges, rows, status.T, cmap=cmap, norm=norm)
    ax_s.invert_yaxis()
    ax_s.set_yticks(range(len(labels)), labels)
    ax_s.legend(
        handles=[
            Patch(color=c, label=s) for c, s in zip(_STATUS_COLOURS, STATUS_NAMES, strict=True)
        ],
        loc="upper left",
        bbox_to_anchor=(1.0, 1.0),
        fontsize=8,
    )
    mode_cmap = ListedColormap(_MODE_COLOURS)
    mode_norm = BoundaryNorm(np.arange(len(MODE_NAMES) + 1) - 0.5, mode_cmap.N)
    if t.size:
        ax_m.pcolormesh(edges, [-0.5, 0.5], mode[np.newaxis, :], cmap=mode_cmap, norm=mode_norm)
    ax_m.set_yticks([0], ["mode"])
    ax_m.legend(
        handles=[Patch(color=c, label=m) for c, m in zip(_MODE_COLOURS, MODE_NAMES, strict=True)],
        loc="upper left",
        bbox_to_anchor=(1.0, 1.0),
        fontsize=8,
    )
    ax_m.set_xlabel("t [s]")
    return figure


def _force(plt: Any, result: ReplayResult, step: int) -> Any:
    t = _time(result, step)
    force = _reduce(result.run.specific_force, step, "first")
    invalid = _reduce((~result.run.valid).astype(np.float64), step) > 0  # any in the bucket
    figure, axes = plt.subplots(3, 1, figsize=(12, 6), sharex=True)
    for k, (ax, axis) in enumerate(zip(axes, "xyz", strict=True)):
        ax.plot(t, force[:, k], lw=0.8, color="#1565c0")
        if invalid.any():
            low, high = ax.get_ylim()
            ax.fill_between(t, low, high, where=invalid, color="#bdbdbd", alpha=0.6, step="mid")
            ax.set_ylim(low, high)
        ax.set_ylabel(f"f{axis} [m/s^2]")
    axes[-1].set_xlabel("t [s]")
    return figure


def residuals(result: ReplayResult) -> npt.NDArray[np.float64]:
    """Each sensor's residual against the estimate, m/s^2, shape (N, n).

    ``raw_j / K_j - h_j . a_hat`` with the scale factor the pipeline believed at that sample
    (the start's, then each "recalibrated" or "restored" event's new one): what a fault on
    sensor j adds to its own output, beside the noise of its healthy peers. NaN where the
    output is absent or no estimate was formed.
    """
    run = result.run
    scale = np.tile(np.asarray(result.scale_factors, dtype=np.float64), (result.samples, 1))
    for event in run.events:
        if event.kind in ("recalibrated", "restored") and event.sensor >= 0:
            since = int(np.searchsorted(result.t, event.t))
            scale[since:, event.sensor] = event.new
    h = np.asarray(result.setup.array.H, dtype=np.float64)
    raw = np.where(result.present, result.raw, np.nan)
    with np.errstate(invalid="ignore", divide="ignore"):
        out: npt.NDArray[np.float64] = raw / scale - run.specific_force @ h.T
    return out


def _residuals(plt: Any, result: ReplayResult, step: int) -> Any:
    n = len(result.labels)
    columns = 3
    rows = math.ceil(n / columns)
    figure, axes = plt.subplots(rows, columns, figsize=(12, 2.4 * rows), sharex=True, squeeze=False)
    t = _time(result, step)
    r = _reduce(residuals(result), step, "first")
    band = 3.0 * float(result.setup.fdir.noise_sigma)
    for j, label in enumerate(result.labels):
        ax = axes[j // columns][j % columns]
        ax.plot(t, r[:, j], lw=0.6, color="#1565c0")
        ax.axhspan(-band, band, color="#c8e6c9", alpha=0.6, lw=0)
        ax.set_title(label, fontsize=9)
    for k in range(n, rows * columns):
        axes[k // columns][k % columns].set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    for row in axes:
        row[0].set_ylabel("m/s^2")
    return figure


def _scale(plt: Any, result: ReplayResult, step: int) -> Any:
    labels = result.labels
    end = float(result.t[-1]) if result.samples else 1.0
    figure, ax = plt.subplots(figsize=(12, 4))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    shown = False
    for j, label in enumerate(labels):
        colour = colours[j % len(colours)]
        times, values = [0.0], [result.scale_factors[j]]
        for event in result.run.events:
            if event.sensor != j or not math.isfinite(event.new):
                continue
            sigma = event.new * (1.0 - event.confidence) if math.isfinite(event.confidence) else 0.0
            if event.kind in ("recalibrated", "restored"):
                times.append(event.t)
                values.append(event.new)
                ax.errorbar(event.t, event.new, yerr=sigma, fmt="o", color=colour, ms=4)
            elif event.kind == "proposed":
                ax.errorbar(event.t, event.new, yerr=sigma, fmt="x", color=colour, ms=5)
            shown = True
        times.append(end)
        values.append(values[-1])
        ax.step(times, values, where="post", color=colour, lw=1.0, label=label)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("K [raw/(m/s^2)]")
    ax.legend(fontsize=8, ncol=min(len(labels), 9), loc="upper center")
    if not shown:
        ax.text(
            0.5,
            0.1,
            "no scale-factor estimate in this run (o: adopted, x: proposed)",
            transform=ax.transAxes,
            ha="center",
            fontsize=9,
        )
    return figure


def _table(rows: list[dict[str, Any]], columns: tuple[str, ...]) -> str:
    head = "".join(f"<th>{html.escape(c)}</th>" for c in columns)
    body = "".join(
        "<tr>" + "".join(f"<td>{html.escape(_cell(row.get(c)))}</td>" for c in columns) + "</tr>"
        for row in rows
    )
    return f"<table><tr>{head}</tr>{body}</table>" if rows else "<p>none</p>"


def _cell(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.3f}"
    return str(value)


def _html(result: ReplayResult) -> str:
    summary = result.summary()
    counters = summary["counters"]
    parts = [
        "<!DOCTYPE html><html><head><meta charset='utf-8'>",
        f"<title>accelgw replay {html.escape(summary['log'])}</title>",
        "<style>body{font-family:sans-serif;margin:1em 2em}table{border-collapse:collapse}"
        "td,th{border:1px solid #ccc;padding:2px 8px;font-size:90%}img{max-width:100%}</style>",
        "</head><body>",
        f"<h1>accelgw replay {html.escape(summary['log'])}</h1>",
        f"<p>Layout {html.escape(summary['layout'])}; {summary['samples']} samples over "
        f"{summary['duration_s']:.1f} s ({counters['complete']} complete, {counters['valid']} "
        f"valid); {counters['frames']} frames read, {counters['bad_frames']} bad skipped; "
        f"final mode {html.escape(summary['final_mode'])}.</p>",
        "<h2>Initial scale factors</h2>",
        _table(
            [
                {"sensor": label, "K": entry["value"], "from": entry["from"]}
                for label, entry in summary["scale_factors"].items()
            ],
            ("sensor", "K", "from"),
        ),
    ]
    for name, title in PLOTS:
        parts.append(f"<h2>{html.escape(title)}</h2><img src='{name}' alt='{html.escape(title)}'>")
    parts.append("<h2>Events</h2>")
    parts.append(_table(summary["events"], ("t", "cycle", "sensor", "kind", "fault")))
    live = summary["live"]
    if live is not None:
        verdict = (
            "the same status changes in the same cycles"
            if live["equal"]
            else f"DIFFERENT: first difference {html.escape(str(live['first_difference']))}"
        )
        parts += [
            "<h2>Live run against the replay</h2>",
            f"<p>{live['health_frames']} Health frames of the live gateway in the log "
            f"({live['lost_frames']} lost, {live['unusable_frames']} unusable); "
            f"{live['compared_samples']} samples compared: {verdict}.</p>",
            "<h3>Live (from its Health frames)</h3>",
            _table(live["live_transitions"], ("cycle", "t", "sensor", "from", "to")),
            "<h3>Replay</h3>",
            _table(live["replay_transitions"], ("cycle", "t", "sensor", "from", "to")),
        ]
    parts.append("</body></html>\n")
    return "\n".join(parts)
