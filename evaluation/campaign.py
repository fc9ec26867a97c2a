"""The campaign as a whole: what it runs (`Plan`), its units of work, the JSON document.

Three experiments, every one seeded:

- ``limit``: the per-sample chi-square test of ``glt`` against its theoretical detection
  curve (fdir.theory): single-sample biases of known size during a coast, counted where the
  pipeline's statistic exceeds its threshold;
- ``fa``: fault-free flights of the standard profile and error model (docs/fdir-runtime.md)
  at the false-alarm experiment's budget, every method: false alarms per hour;
- ``faults``: layouts x fault types x sizes x methods, N seeded flights each (the same flights
  for every method), scored against the ground truth.

Every unit of work is seeded by its own key and `sort_results` puts the results into a fixed
order, so the document is the same whatever order (and in whichever processes) the units ran.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

from evaluation.isolability import isolable
from evaluation.runner import RECOVERY_METHODS, LimitResult, TrialRunner, recovery_name
from evaluation.scoring import TrialResult
from evaluation.statistics import paired_counts, sign_test_p, summarise
from evaluation.trials import FAULT_KINDS, PEER_METHODS, PROJECT_METHOD, SIZE_UNITS, CampaignConfig

#: Fault sizes of the full campaign (units: evaluation.trials.SIZE_UNITS).
DEFAULT_SIZES: dict[str, tuple[float, ...]] = {
    "none": (0.0,),
    "bias": (5.0, 10.0, 20.0),
    "scale": (1.0, 2.0, 4.0),
    "ramp": (2.0,),
    "stuck": (0.0,),
    "dead": (0.0,),
    "noise": (5.0,),
    "spike": (20.0,),
    "sign": (0.0,),
    "bias2": (10.0,),
    "scale2": (2.0,),
}
#: Kinds that take no size.
SIZELESS = frozenset({"none", "stuck", "dead", "sign"})
#: Bias sizes (sigma) of the statistical-limit experiment.
LIMIT_SIZES: tuple[float, ...] = (0.0, 4.0, 6.0, 8.0, 10.0, 12.0, 16.0)
#: The acceptance cell: scale-factor faults of at least twice the admissible error on seed-9.
ACCEPT_LAYOUT = "seed-9"
ACCEPT_SIZES: tuple[float, ...] = (2.0, 4.0)
EXPERIMENTS: tuple[str, ...] = ("limit", "fa", "faults")


@dataclass(frozen=True)
class Plan:
    """What a campaign runs (recorded in the JSON's ``config``)."""

    layouts: tuple[str, ...]
    faults: tuple[str, ...]
    sizes: dict[str, tuple[float, ...]]
    methods: tuple[str, ...]
    trials: int
    accept_trials: int
    seed: int
    limit_layouts: tuple[str, ...]
    limit_sizes: tuple[float, ...]
    fa_layouts: tuple[str, ...]
    fa_flights: int
    experiments: tuple[str, ...]
    cfg: CampaignConfig

    def to_dict(self) -> dict[str, Any]:
        return {
            "layouts": list(self.layouts),
            "faults": list(self.faults),
            "sizes": {k: list(v) for k, v in self.sizes.items()},
            "size_units": {k: SIZE_UNITS[k] for k in self.faults},
            "methods": list(self.methods),
            "trials": self.trials,
            "accept_trials": self.accept_trials,
            "seed": self.seed,
            "limit_layouts": list(self.limit_layouts),
            "limit_sizes": list(self.limit_sizes),
            "fa_layouts": list(self.fa_layouts),
            "fa_flights": self.fa_flights,
            "experiments": list(self.experiments),
            "campaign": self.cfg.to_dict(),
            "recovery": recovery_name(),
            "recovery_methods": sorted(RECOVERY_METHODS),
        }


# -- units of work ------------------------------------------------------------------------

#: ("limit", layout, size) | ("fa", layout, trial) | ("fault", layout, fault, size, trial)
Unit = tuple[Any, ...]


def run_unit(
    runner: TrialRunner, unit: Unit, seed: int, methods: Sequence[str]
) -> tuple[Unit, list[dict[str, Any]]]:
    """One unit of work with ``runner``: its results as JSON-ready rows."""
    kind = unit[0]
    if kind == "limit":
        _k, layout, size = unit
        return unit, [runner.limit_cell(layout, size, seed).to_dict()]
    if kind == "fa":
        _k, layout, trial = unit
        return unit, [r.to_dict() for r in runner.fa_trial(layout, trial, seed, methods)]
    _k, layout, fault, size, trial = unit
    results = runner.fault_trials(layout, fault, size, trial, seed, methods)
    return unit, [r.to_dict() for r in results]


def plan_units(plan: Plan) -> list[Unit]:
    """Every unit of work, in the order they are submitted (heavy layouts together)."""
    units: list[Unit] = []
    if "limit" in plan.experiments:
        units += [("limit", lay, s) for lay in plan.limit_layouts for s in plan.limit_sizes]
    if "fa" in plan.experiments:
        units += [("fa", lay, k) for lay in plan.fa_layouts for k in range(plan.fa_flights)]
    if "faults" in plan.experiments:
        for lay in plan.layouts:
            for fault in plan.faults:
                for size in plan.sizes[fault]:
                    n = plan.trials
                    if lay == ACCEPT_LAYOUT and fault == "scale" and size >= ACCEPT_SIZES[0]:
                        n = max(n, plan.accept_trials)
                    units += [("fault", lay, fault, size, k) for k in range(n)]
    return units


def sort_results(
    plan: Plan, raw: Iterable[tuple[Unit, list[dict[str, Any]]]]
) -> tuple[list[LimitResult], list[TrialResult], list[TrialResult]]:
    """The rows of every unit, in any order, as limit, false-alarm and fault results, sorted."""
    limits: list[LimitResult] = []
    fa: list[TrialResult] = []
    trials: list[TrialResult] = []
    for unit, rows in raw:
        if unit[0] == "limit":
            limits += [LimitResult(**r) for r in rows]
        elif unit[0] == "fa":
            fa += [TrialResult(**r) for r in rows]
        else:
            trials += [TrialResult(**r) for r in rows]
    order = {name: i for i, name in enumerate(plan.methods)}
    lay_order = {
        name: i
        for i, name in enumerate(_unique(plan.layouts + plan.limit_layouts + plan.fa_layouts))
    }
    fault_order = {name: i for i, name in enumerate(FAULT_KINDS)}
    limits.sort(key=lambda r: (lay_order[r.layout], r.size))
    fa.sort(key=lambda r: (lay_order[r.layout], order[r.method], r.trial))
    trials.sort(
        key=lambda r: (lay_order[r.layout], fault_order[r.fault], r.size, order[r.method], r.trial)
    )
    return limits, fa, trials


def _unique(items: Iterable[str]) -> tuple[str, ...]:
    seen: dict[str, None] = {}
    for x in items:
        seen.setdefault(x, None)
    return tuple(seen)


# -- the document ---------------------------------------------------------------------------


def fa_table(fa: Sequence[TrialResult], plan: Plan) -> list[dict[str, Any]]:
    out = []
    for s in summarise(fa):
        out.append(
            {
                "layout": s.layout,
                "method": s.method,
                "budget_per_hour": plan.cfg.fa_budget,
                "flights": s.trials,
                "hours": s.flight_hours,
                "false_alarms": s.false_alarms,
                "per_hour": s.false_alarms_per_hour,
                "per_hour_upper95": s.false_alarms_per_hour_upper,
                "ratio_to_budget": s.false_alarms_per_hour / plan.cfg.fa_budget,
                "suspects_per_hour": s.suspects_per_hour,
            }
        )
    return out


def wrong_blame_costs(
    fa: Sequence[TrialResult], trials: Sequence[TrialResult], plan: Plan
) -> list[dict[str, Any]]:
    """What healthy sensors blamed cost, per experiment, layout and method.

    A wrong blame costs a scale factor written to a healthy sensor (it outlives the flight
    in the device), a healthy sensor still out of use at the end of the flight (redundancy
    lost), and the time healthy sensors spent blamed.
    """
    groups: dict[tuple[str, str, str], list[TrialResult]] = {}
    for experiment, results in (("fa", fa), ("faults", trials)):
        for r in results:
            groups.setdefault((experiment, r.layout, r.method), []).append(r)
    out: list[dict[str, Any]] = []
    for (experiment, layout, method), rs in sorted(
        groups.items(),
        key=lambda kv: (kv[0][0], plan.layouts.index(kv[0][1]), plan.methods.index(kv[0][2])),
    ):
        written = [rec for r in rs for rec in r.healthy_recalibrations]
        ppm = sorted(abs(float(e)) for _s, _t, e in written if e is not None)
        out.append(
            {
                "experiment": experiment,
                "layout": layout,
                "method": method,
                "flights": len(rs),
                "flights_with_healthy_blamed": sum(
                    1 for r in rs if r.healthy_blamed_s > 0 or r.healthy_recalibrations
                ),
                "healthy_recalibrations": len(written),
                "healthy_recal_abs_ppm_median": ppm[len(ppm) // 2] if ppm else None,
                "healthy_recal_abs_ppm_max": ppm[-1] if ppm else None,
                "healthy_out_at_end": sum(len(r.healthy_out_at_end) for r in rs),
                "healthy_blamed_hours": math.fsum(r.healthy_blamed_s for r in rs) / 3600.0,
            }
        )
    return out


def isolable_trials(trials: Iterable[TrialResult]) -> list[TrialResult]:
    """The fault trials whose fault the layout's geometry can isolate (`evaluation.isolability`)."""
    return [r for r in trials if r.faulty and isolable(r.layout, r.fault, r.faulty)]


def comparisons(trials: Sequence[TrialResult], plan: Plan) -> list[dict[str, Any]]:
    """The default method against each peer, per cell, paired on the same flights.

    Only the flights whose fault is isolable count: where the geometry cannot tell the
    culprit, a method that names one guesses, and its lucky guesses are no better isolation.
    """
    out: list[dict[str, Any]] = []
    if PROJECT_METHOD not in plan.methods:
        return out
    trials = isolable_trials(trials)
    for peer in PEER_METHODS:
        if peer not in plan.methods:
            continue
        for (lay, fault, size), (n, ours, theirs) in sorted(
            paired_counts(trials, PROJECT_METHOD, peer).items(),
            key=lambda kv: (plan.layouts.index(kv[0][0]), FAULT_KINDS.index(kv[0][1]), kv[0][2]),
        ):
            p = sign_test_p(ours, theirs)
            out.append(
                {
                    "layout": lay,
                    "fault": fault,
                    "size": size,
                    "peer": peer,
                    "trials": n,
                    "default_only_correct": ours,
                    "peer_only_correct": theirs,
                    "peer_better": theirs > ours,
                    "sign_test_p": p,
                    "peer_significantly_better": theirs > ours and p < 0.05,
                }
            )
    return out


def acceptance(
    limits: Sequence[LimitResult],
    fa_rows: Sequence[dict[str, Any]],
    cells: Sequence[dict[str, Any]],
    comps: Sequence[dict[str, Any]],
    plan: Plan,
    trials: Sequence[TrialResult] = (),
) -> dict[str, Any]:
    """The acceptance points of the evaluation issue, each with its numbers and verdict."""
    out: dict[str, Any] = {}
    if limits:
        worst = max(limits, key=lambda r: abs(r.diff))
        out["limit_within_3pp"] = {
            "holds": all(abs(r.diff) <= 0.03 for r in limits),
            "worst_layout": worst.layout,
            "worst_size": worst.size,
            "worst_diff_pp": 100.0 * worst.diff,
            "cells": len(limits),
        }
    if fa_rows:
        budget = plan.cfg.fa_budget
        per_method: dict[str, dict[str, float]] = {}
        for m in plan.methods:
            rows = [r for r in fa_rows if r["method"] == m]
            hours = math.fsum(r["hours"] for r in rows)
            count = sum(r["false_alarms"] for r in rows)
            per_method[m] = {
                "hours": hours,
                "false_alarms": count,
                "per_hour": count / hours if hours else 0.0,
                "holds": (count / hours if hours else 0.0) <= 1.5 * budget,
            }
        hours_default = per_method.get(PROJECT_METHOD, {}).get("hours", 0.0)
        out["false_alarms_le_1p5_budget"] = {
            "budget_per_hour": budget,
            "per_method": per_method,
            "holds_for_default": per_method.get(PROJECT_METHOD, {}).get("holds", False),
            # fewer than 30 alarms expected at the budget: Poisson noise decides the verdict
            "conclusive": hours_default * budget >= 30.0,
        }
    acc = [
        c
        for c in cells
        if c["layout"] == ACCEPT_LAYOUT
        and c["fault"] == "scale"
        and c["size"] >= ACCEPT_SIZES[0]
        and c["method"] == PROJECT_METHOD
    ]
    if acc:
        n = sum(c["trials"] for c in acc)
        k = sum(c["counts"].get("correct", 0) for c in acc)
        out["seed9_scale_ge_2x_correct_ge_99pct"] = {
            "trials": n,
            "correct": k,
            "p_correct": k / n if n else 0.0,
            "holds": n > 0 and k / n >= 0.99,
        }
    ours = [c for c in cells if c["method"] == PROJECT_METHOD and c["fault"] != "none"]
    if ours:
        n = sum(c["trials"] for c in ours)
        wrong = sum(c["counts"].get("wrong", 0) for c in ours)
        out["wrong_isolations_le_0p5pct"] = {
            "trials": n,
            "wrong": wrong,
            "p_wrong": wrong / n if n else 0.0,
            "holds": n > 0 and wrong / n <= 0.005,
        }
    if trials:
        guesses = [
            r
            for r in trials
            if r.method == PROJECT_METHOD and r.faulty and not isolable(r.layout, r.fault, r.faulty)
        ]
        out["no_wrong_isolation_where_not_isolable"] = {
            "trials": len(guesses),
            "wrong": sum(1 for r in guesses if r.outcome == "wrong"),
            "holds": not any(r.outcome == "wrong" for r in guesses),
        }
    if comps:
        wins = [c for c in comps if c["peer_better"]]
        out["default_never_worse_than_peers"] = {
            # strict: no cell where a peer has more trials that only it isolated correctly
            "holds": not wins,
            "holds_at_5pct_significance": not any(c["peer_significantly_better"] for c in comps),
            "cells_compared": len(comps),
            "cells_where_a_peer_wins": len(wins),
            "cells_where_a_peer_wins_significantly": sum(
                1 for c in comps if c["peer_significantly_better"]
            ),
        }
    return out


def build_document(
    plan: Plan,
    limits: Sequence[LimitResult],
    fa: Sequence[TrialResult],
    trials: Sequence[TrialResult],
) -> dict[str, Any]:
    """The JSON document without wall-clock data (identical bytes for identical input)."""
    cells = [c.to_dict() for c in summarise(trials)]
    fa_rows = fa_table(fa, plan)
    comps = comparisons(trials, plan)
    return {
        "benchmark": "accelgw bench fdir",
        "format": 1,
        "config": plan.to_dict(),
        "limit": [r.to_dict() for r in limits],
        "false_alarms": fa_rows,
        "cells": cells,
        "comparisons": comps,
        "acceptance": acceptance(limits, fa_rows, cells, comps, plan, trials),
        "wrong_blame_costs": wrong_blame_costs(fa, trials, plan),
        "trials": [r.to_dict() for r in trials],
    }
