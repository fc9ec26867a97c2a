"""Markdown tables and PNG plots of the FDIR evaluation campaign (gateway.bench.campaign).

Everything here reads the campaign's JSON document (a plain dict), so a report can be rebuilt
from a saved ``--json`` file. matplotlib is imported only by `plots`, with the Agg backend
(install it with the ``plots`` extra: ``pip install -e '.[plots]'``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from evaluation.trials import PEER_METHODS, PROJECT_METHOD, SIZE_UNITS
from gateway.cli import UsageError

#: Line styles of the methods, in the configured order.
MARKERS: tuple[str, ...] = ("s-", "o-", "^-", "D-", "v--", "x--", "*-", "+-")
#: Fault kinds whose cells are plotted as correct isolation against size.
PLOTTED_FAULTS: tuple[str, ...] = ("bias", "scale")


def _fmt(x: Any, digits: int = 3) -> str:
    if x is None:
        return "-"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, int):
        return str(x)
    if isinstance(x, float):
        if not math.isfinite(x):
            return "-"
        return f"{x:.{digits}g}"
    return str(x)


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100.0 * x:.1f}"


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    out.append("")
    return out


def summary(doc: dict[str, Any]) -> str:
    """A few lines for the terminal: the acceptance points and where to look."""
    lines = ["accelgw bench fdir"]
    acc = doc.get("acceptance", {})
    for name, item in acc.items():
        holds = item.get("holds", item.get("holds_for_default"))
        verdict = "holds" if holds else "DOES NOT HOLD"
        if item.get("conclusive") is False:
            verdict += " (inconclusive: too few flight hours)"
        lines.append(f"  {name}: {verdict}")
    lim = acc.get("limit_within_3pp")
    if lim:
        lines.append(
            f"    worst |empirical - theory| {abs(lim['worst_diff_pp']):.2f} pp "
            f"({lim['worst_layout']}, {lim['worst_size']:g} sigma) over {lim['cells']} cells"
        )
    fa = acc.get("false_alarms_le_1p5_budget")
    if fa:
        per = ", ".join(f"{m} {v['per_hour']:.3g}/h" for m, v in sorted(fa["per_method"].items()))
        lines.append(f"    budget {fa['budget_per_hour']:g}/h: {per}")
    s9 = acc.get("seed9_scale_ge_2x_correct_ge_99pct")
    if s9:
        lines.append(
            f"    seed-9 scale >= 2x: {s9['correct']}/{s9['trials']} correct "
            f"({100 * s9['p_correct']:.1f} %)"
        )
    cmp_ = acc.get("default_never_worse_than_peers")
    if cmp_:
        lines.append(
            f"    a peer wins in {cmp_['cells_where_a_peer_wins']} of {cmp_['cells_compared']} "
            f"cells ({cmp_['cells_where_a_peer_wins_significantly']} significantly at 5 %)"
        )
    timing = doc.get("timing")
    if timing:
        lines.append(f"  campaign {timing['campaign_s']:.0f} s with {timing['jobs']} processes")
    return "\n".join(lines) + "\n"


def _cells(doc: dict[str, Any]) -> dict[tuple[str, str, float, str], dict[str, Any]]:
    return {(c["layout"], c["fault"], c["size"], c["method"]): c for c in doc.get("cells", [])}


def markdown(doc: dict[str, Any], command: str) -> str:
    """The campaign as a Markdown report (tables; the plots are referenced by file name).

    One function per section, each returning its lines (none when the campaign has no data
    for it), in the order they appear.
    """
    out = _header_section(doc, command)
    for section in (
        _acceptance_section,
        _limit_section,
        _false_alarm_section,
        _fault_trial_section,
        _wrong_blame_section,
        _peer_section,
        _cost_section,
    ):
        out += section(doc)
    return "\n".join(out)


def _header_section(doc: dict[str, Any], command: str) -> list[str]:
    """Title, command, when and where it ran, the campaign's settings."""
    cfg = doc["config"]
    camp = cfg["campaign"]
    out: list[str] = ["# FDIR evaluation campaign", ""]
    out += [f"Command: `{command}`", ""]
    timing = doc.get("timing")
    if timing:
        out += [
            f"Run {timing['date']} on {timing['cores']} cores with {timing['jobs']} processes "
            f"in {timing['campaign_s']:.0f} s.",
            "",
        ]
    out += [
        f"Seed {cfg['seed']}; {camp['rate_hz']:g} Hz; noise {camp['noise_sigma']:g} m/s^2; "
        f"false-alarm budget {camp['budget']:g}/h in the fault trials, "
        f"{camp['fa_budget']:g}/h in the false-alarm experiment.",
        "",
    ]
    return out


def _acceptance_section(doc: dict[str, Any]) -> list[str]:
    """Each acceptance point with its verdict and numbers."""
    acc = doc.get("acceptance", {})
    if not acc:
        return []
    out: list[str] = []
    out += ["## Acceptance", ""]
    rows = []
    for name, item in acc.items():
        holds = item.get("holds", item.get("holds_for_default"))
        detail = ", ".join(
            f"{k} {_fmt(v)}" for k, v in item.items() if not isinstance(v, dict) and k != "holds"
        )
        rows.append([name, "holds" if holds else "**does not hold**", detail])
    out += _table(["point", "verdict", "numbers"], rows)

    return out


def _limit_section(doc: dict[str, Any]) -> list[str]:
    """The statistical limit: empirical per-sample detection against theory."""
    if not doc.get("limit"):
        return []
    out: list[str] = []
    out += [
        "## The statistical limit: glt per-sample detection against theory",
        "",
        "Single-sample biases of the given size (noise sigmas), cycling over the sensors, "
        "during a coast; empirical = share of them where the pipeline's chi-square "
        "statistic exceeded its threshold; theory = the non-central chi-square "
        "(fdir.theory) at the same threshold. Tolerance: 3 percentage points "
        "(halfwidth = 4 binomial standard errors, for scale).",
        "",
        "![limit](limit.png)",
        "",
    ]
    rows = [
        [
            r["layout"],
            _fmt(r["size"]),
            str(r["spikes"]),
            _pct(r["empirical"]),
            _pct(r["theory"]),
            f"{100 * r['diff']:+.2f}",
            f"{100 * r['halfwidth']:.2f}",
            "yes" if abs(r["diff"]) <= 0.03 else "**no**",
        ]
        for r in doc["limit"]
    ]
    out += _table(
        [
            "layout",
            "bias (sigma)",
            "spikes",
            "empirical %",
            "theory %",
            "diff pp",
            "4 s.e. pp",
            "within 3 pp",
        ],
        rows,
    )

    return out


def _false_alarm_section(doc: dict[str, Any]) -> list[str]:
    """False alarms per hour on fault-free flights, per layout and method."""
    if not doc.get("false_alarms"):
        return []
    camp = doc["config"]["campaign"]
    out: list[str] = []
    out += [
        "## False alarms on fault-free flights",
        "",
        "The standard profile and error model (docs/fdir-runtime.md, scenario generator), "
        f"{camp['fa_flight_s']:g} s flights, "
        f"every method's thresholds set for {camp['fa_budget']:g} false alarms per hour. "
        "A false alarm: a healthy sensor confirmed failed (or excluded), or the module "
        "declaring an unisolated fault. 'upper' is an approximate 95 % Poisson bound.",
        "",
        "![false alarms](false_alarms.png)",
        "",
    ]
    rows = [
        [
            r["layout"],
            r["method"],
            _fmt(r["hours"]),
            str(r["false_alarms"]),
            _fmt(r["per_hour"]),
            _fmt(r["per_hour_upper95"]),
            _fmt(r["ratio_to_budget"]),
            _fmt(r["suspects_per_hour"]),
        ]
        for r in doc["false_alarms"]
    ]
    out += _table(
        [
            "layout",
            "method",
            "hours",
            "alarms",
            "per hour",
            "upper",
            "/ budget",
            "suspect episodes per hour",
        ],
        rows,
    )

    return out


def _fault_trial_section(doc: dict[str, Any]) -> list[str]:
    """The fault trials: how they fly, then the three tables of their cells."""
    cells = _cells(doc)
    if not cells:
        return []
    cfg = doc["config"]
    camp = cfg["campaign"]
    out: list[str] = []
    out += [
        "## Fault trials",
        "",
        f"Each flight: the exercise profile (evaluation.trials.exercise_profile, "
        f"{camp['flight_s']:g} s; stuck and dead faults {camp['short_flight_s']:g} s), one "
        "fault on sensor (trial + cell offset) mod n (evaluation.trials.first_sensor; double "
        "faults also on evaluation.trials.second_sensor) from a seeded onset in "
        f"[{camp['onset_min_s']:g}, {camp['onset_max_s']:g}] s; the same flights for every "
        "method. Sizes: "
        + "; ".join(f"{k}: {SIZE_UNITS[k]}" for k in cfg["faults"] if SIZE_UNITS[k] != "-")
        + ".",
        "",
    ]
    for fault in PLOTTED_FAULTS:
        if fault in cfg["faults"]:
            out += [f"![{fault}](isolation_{fault}.png)", ""]
    return out + _isolation_table(doc, cells) + _cell_table(doc) + _fault_free_table(doc)


def _isolation_table(
    doc: dict[str, Any], cells: dict[tuple[str, str, float, str], dict[str, Any]]
) -> list[str]:
    """Correct isolation per cell, one column per method."""
    cfg = doc["config"]
    methods: list[str] = cfg["methods"]
    layouts: list[str] = cfg["layouts"]
    out: list[str] = ["### Correct isolation (%)", ""]
    header = ["layout", "fault", "size", *methods]
    rows = []
    for lay in layouts:
        for fault in cfg["faults"]:
            if fault == "none":
                continue
            for size in cfg["sizes"][fault]:
                row = [lay, fault, _fmt(size)]
                for m in methods:
                    c = cells.get((lay, fault, size, m))
                    row.append("-" if c is None else _pct(c["p_correct"]))
                rows.append(row)
    return out + _table(header, rows)


def _cell_table(doc: dict[str, Any]) -> list[str]:
    """Outcomes, delays and errors of every fault cell."""
    out: list[str] = ["### Outcomes, delays and errors per cell", ""]
    rows = []
    for c in doc["cells"]:
        if c["fault"] == "none":
            continue
        rows.append(
            [
                c["layout"],
                c["fault"],
                _fmt(c["size"]),
                c["method"],
                str(c["trials"]),
                _pct(c["p_correct"]),
                _pct(c["p_wrong"]),
                _pct(c["p_unisolated"]),
                _pct(c["p_missed"]),
                _fmt(c["detection_delay_median_s"]),
                _fmt(c["isolation_delay_median_s"]),
                _fmt(c["sf_rms_mean"]),
                _fmt(c["sf_rms_optimum_mean"]),
                _fmt(c["recal_ppm_median"]),
                _fmt(c["recal_time_median_s"]),
            ]
        )
    out += _table(
        [
            "layout",
            "fault",
            "size",
            "method",
            "n",
            "correct %",
            "wrong %",
            "unisolated %",
            "missed %",
            "detect s",
            "isolate s",
            "sf rms m/s^2",
            "LS optimum",
            "recal ppm",
            "recal s",
        ],
        rows,
    )
    return out


def _fault_free_table(doc: dict[str, Any]) -> list[str]:
    """The fault-free flights among the fault trials (at the fault trials' budget)."""
    none = [c for c in doc["cells"] if c["fault"] == "none"]
    out: list[str] = []
    if none:
        out += ["### Fault-free trial flights (at the fault trials' budget)", ""]
        out += _table(
            ["layout", "method", "flights", "hours", "false alarms"],
            [
                [
                    c["layout"],
                    c["method"],
                    str(c["trials"]),
                    _fmt(c["flight_hours"]),
                    str(c["false_alarms"]),
                ]
                for c in none
            ],
        )
    return out


def _peer_section(doc: dict[str, Any]) -> list[str]:
    """The project's method against the peer baselines, paired on the same flights."""
    comps = doc.get("comparisons", [])
    if not comps:
        return []
    out: list[str] = []
    wins = [c for c in comps if c["peer_better"]]
    out += [
        f"## {PROJECT_METHOD} against the peer baselines ({', '.join(PEER_METHODS)})",
        "",
        "Paired on the same flights: trials where only one of the two isolated correctly. "
        "Only the flights whose fault the layout's geometry can isolate count "
        "(evaluation.isolability: elsewhere a named culprit is a guess). "
        "A peer 'wins' a cell when it has more such trials; 'significant' when the exact "
        "sign test gives p < 0.05.",
        "",
    ]
    if wins:
        out += [f"A peer baseline does better than {PROJECT_METHOD} in these cells:", ""]
        out += _table(
            [
                "layout",
                "fault",
                "size",
                "peer",
                "trials",
                f"only {PROJECT_METHOD}",
                "only peer",
                "sign-test p",
            ],
            [
                [
                    c["layout"],
                    c["fault"],
                    _fmt(c["size"]),
                    c["peer"],
                    str(c["trials"]),
                    str(c["default_only_correct"]),
                    str(c["peer_only_correct"]),
                    _fmt(c["sign_test_p"]),
                ]
                for c in wins
            ],
        )
    else:
        out += [f"No cell where a peer baseline isolates better than {PROJECT_METHOD}.", ""]

    return out


def _wrong_blame_section(doc: dict[str, Any]) -> list[str]:
    """What the healthy sensors that were blamed cost: scale factors written, redundancy lost."""
    rows = [r for r in doc.get("wrong_blame_costs", []) if r["flights_with_healthy_blamed"]]
    if not doc.get("wrong_blame_costs"):
        return []
    out: list[str] = ["## What a wrong blame costs", ""]
    out += [
        "Rows with at least one flight where a healthy sensor was blamed (FAILED, CALIBRATING, "
        "EXCLUDED or OFFLINE, or recalibrated); every other experiment, layout and method "
        "blamed no healthy sensor. `written` counts scale factors written to healthy sensors, "
        "with their error against the true value; `out at end`, healthy sensors still out of "
        "use when the flight ended; `blamed h`, sensor-hours healthy sensors spent blamed.",
        "",
    ]
    if not rows:
        return [*out, "No healthy sensor was blamed in any flight.", ""]
    out += _table(
        [
            "experiment",
            "layout",
            "method",
            "flights",
            "with a healthy blamed",
            "written",
            "|error| median ppm",
            "|error| max ppm",
            "out at end",
            "blamed h",
        ],
        [
            [
                r["experiment"],
                r["layout"],
                r["method"],
                str(r["flights"]),
                str(r["flights_with_healthy_blamed"]),
                str(r["healthy_recalibrations"]),
                _fmt(r["healthy_recal_abs_ppm_median"]),
                _fmt(r["healthy_recal_abs_ppm_max"]),
                str(r["healthy_out_at_end"]),
                _fmt(r["healthy_blamed_hours"]),
            ]
            for r in rows
        ],
    )
    return out


def _cost_section(doc: dict[str, Any]) -> list[str]:
    """The wall-clock cost per sample (only when the campaign measured it)."""
    timing = doc.get("timing")
    if not (timing and timing.get("cost")):
        return []
    out: list[str] = []
    out += [
        "## Per-sample cost (wall clock, one process)",
        "",
        "![cost](cost.png)",
        "",
    ]
    out += _table(
        ["layout", "method", "step median us", "step p99 us", "run us/sample"],
        [
            [
                r["layout"],
                r["method"],
                _fmt(r["step_median_us"]),
                _fmt(r["step_p99_us"]),
                _fmt(r["run_per_sample_us"]),
            ]
            for r in timing["cost"]
        ],
    )
    return out


def plots(doc: dict[str, Any], folder: Path) -> list[str]:
    """Write the PNG plots of a campaign document into ``folder``; returns the file names."""
    try:
        import matplotlib
    except ImportError as error:  # pragma: no cover - depends on the installation
        raise UsageError(
            "report: matplotlib is not installed (pip install -e '.[plots]')"
        ) from error
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written: list[str] = []
    cfg = doc["config"]

    def save(fig: Any, name: str) -> None:
        fig.tight_layout()
        fig.savefig(folder / name, dpi=110, metadata={"Software": None})
        plt.close(fig)
        written.append(name)

    limit = doc.get("limit", [])
    if limit:
        lays = list(dict.fromkeys(r["layout"] for r in limit))
        cols = min(4, len(lays))
        rows = math.ceil(len(lays) / cols)
        fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.6 * rows), squeeze=False)
        for ax, lay in zip(axes.flat, lays, strict=False):
            rs = [r for r in limit if r["layout"] == lay]
            x = [r["size"] for r in rs]
            ax.plot(x, [r["theory"] for r in rs], "-", color="0.3", label="theory")
            ax.plot(x, [r["empirical"] for r in rs], "o", ms=4, label="glt (empirical)")
            ax.set_title(f"{lay} (dof {rs[0]['dof']})", fontsize=9)
            ax.set_xlabel("bias / sigma", fontsize=8)
            ax.set_ylim(-0.02, 1.02)
            ax.tick_params(labelsize=7)
        for ax in list(axes.flat)[len(lays) :]:
            ax.axis("off")
        axes.flat[0].legend(fontsize=7)
        axes.flat[0].set_ylabel("P(detect) per sample", fontsize=8)
        save(fig, "limit.png")

    fa = doc.get("false_alarms", [])
    if fa:
        lays = [x for x in cfg["fa_layouts"] if any(r["layout"] == x for r in fa)]
        methods = [m for m in cfg["methods"] if any(r["method"] == m for r in fa)]
        fig, ax = plt.subplots(figsize=(max(6.0, 0.7 * len(lays) * len(methods) / 3), 3.2))
        width = 0.8 / max(len(methods), 1)
        for i, m in enumerate(methods):
            vals = []
            for lay in lays:
                row = next((r for r in fa if r["layout"] == lay and r["method"] == m), None)
                vals.append(0.0 if row is None else row["per_hour"])
            ax.bar([k + i * width for k in range(len(lays))], vals, width, label=m)
        ax.axhline(cfg["campaign"]["fa_budget"], color="k", lw=0.8, ls="--", label="budget")
        ax.axhline(
            1.5 * cfg["campaign"]["fa_budget"], color="r", lw=0.8, ls=":", label="1.5 x budget"
        )
        ax.set_xticks([k + 0.4 - width / 2 for k in range(len(lays))])
        ax.set_xticklabels(lays, rotation=45, ha="right", fontsize=7)
        ax.set_ylabel("false alarms per hour")
        ax.legend(fontsize=7, ncol=3)
        save(fig, "false_alarms.png")

    cells = doc.get("cells", [])
    for fault in PLOTTED_FAULTS:
        fc = [c for c in cells if c["fault"] == fault]
        if not fc:
            continue
        present = {c["layout"] for c in fc}
        lays = [x for x in cfg["layouts"] if x in present]
        methods = [m for m in cfg["methods"] if any(c["method"] == m for c in fc)]
        cols = min(4, len(lays))
        rows = math.ceil(len(lays) / cols)
        fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.6 * rows), squeeze=False)
        for ax, lay in zip(axes.flat, lays, strict=False):
            for k, m in enumerate(methods):
                cs = sorted(
                    (c for c in fc if c["layout"] == lay and c["method"] == m),
                    key=lambda c: c["size"],
                )
                # a small horizontal shift per method keeps coinciding curves visible
                shift = 2.0 ** (0.04 * (k - (len(methods) - 1) / 2))
                ax.plot(
                    [c["size"] * shift for c in cs],
                    [c["p_correct"] for c in cs],
                    MARKERS[k % len(MARKERS)],
                    ms=4,
                    lw=1,
                    label=m,
                )
            ax.set_title(lay, fontsize=9)
            ax.set_ylim(-0.02, 1.02)
            ax.set_xscale("log", base=2)
            ax.tick_params(labelsize=7)
        for ax in list(axes.flat)[len(lays) :]:
            ax.axis("off")
        axes.flat[0].set_ylabel("P(correct isolation)", fontsize=8)
        axes.flat[0].legend(fontsize=6)
        for ax in axes[-1]:
            ax.set_xlabel(f"{fault} size ({SIZE_UNITS[fault]})", fontsize=7)
        save(fig, f"isolation_{fault}.png")

    cost = (doc.get("timing") or {}).get("cost", [])
    if cost:
        lays = list(dict.fromkeys(r["layout"] for r in cost))
        methods = list(dict.fromkeys(r["method"] for r in cost))
        fig, ax = plt.subplots(figsize=(max(6.0, 0.7 * len(lays) * len(methods) / 3), 3.2))
        width = 0.8 / max(len(methods), 1)
        for i, m in enumerate(methods):
            vals = [
                next(
                    (r["step_median_us"] for r in cost if r["layout"] == lay and r["method"] == m),
                    0.0,
                )
                for lay in lays
            ]
            ax.bar([k + i * width for k in range(len(lays))], vals, width, label=m)
        ax.set_xticks([k + 0.4 - width / 2 for k in range(len(lays))])
        ax.set_xticklabels(lays, rotation=45, ha="right", fontsize=7)
        ax.set_ylabel("median step cost (us)")
        ax.legend(fontsize=7, ncol=3)
        save(fig, "cost.png")
    return written
