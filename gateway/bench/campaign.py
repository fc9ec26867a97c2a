"""FDIR evaluation campaign: Monte Carlo tables and plots against the document, peers and limit.

``accelgw bench fdir [--quick] [--layouts ...] [--faults ...] [--sizes ...] [--methods ...]
[--trials N] [--seed S] [--jobs J] [--json FILE] [--report DIR]``

Three experiments, every one seeded (fdir.evaluation has the pure core):

- ``limit``: the per-sample chi-square test of ``glt`` against its theoretical detection
  curve (fdir.theory): single-sample biases of known size during a coast, counted where the
  pipeline's statistic exceeds its threshold;
- ``fa``: fault-free flights of the standard profile and error model (docs/fdir-runtime.md)
  at the false-alarm experiment's budget, every method: false alarms per hour;
- ``faults``: layouts x fault types x sizes x methods, N seeded flights each (the same flights
  for every method), scored against the ground truth.

Work runs in a process pool; every unit of work is seeded by its own key, results are sorted
into a fixed order, and the JSON is written with sorted keys, so ``--jobs 4`` gives the same
bytes as ``--jobs 1``. Wall-clock figures (the per-sample cost of every method and layout, the
campaign's duration) are the one exception: they live in the JSON's top-level ``"timing"``
section only, which ``--no-timing`` leaves out and the determinism test ignores.
"""

from __future__ import annotations

import argparse
import datetime
import json
import logging
import math
import os
import sys
import time
from collections.abc import Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, replace
from typing import Any, TextIO

import numpy as np

from fdir.errors import ConfigurationError, UnknownPresetError
from fdir.evaluation import (
    DEFAULT_METHODS,
    FAULT_KINDS,
    PEER_METHODS,
    PROJECT_METHOD,
    RECOVERY_CLASS,
    RECOVERY_METHODS,
    SIZE_UNITS,
    CampaignConfig,
    LimitResult,
    TrialResult,
    TrialRunner,
    exercise_profile,
    recovery_factory,
    summarise,
)
from fdir.geometry import SensorArray
from fdir.presets import PRESET_NAMES
from gateway.bench.output import check_output_directory, check_output_file
from gateway.cli import UsageError

logger = logging.getLogger(__name__)

#: Fault sizes of the full campaign (units: fdir.evaluation.SIZE_UNITS).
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
            "recovery": ".".join(RECOVERY_CLASS) if recovery_factory() is not None else None,
            "recovery_methods": sorted(RECOVERY_METHODS),
        }


# -- units of work ------------------------------------------------------------------------

#: ("limit", layout, size) | ("fa", layout, trial) | ("fault", layout, fault, size, trial)
Unit = tuple[Any, ...]

_RUNNER: TrialRunner | None = None
_METHODS: tuple[str, ...] = ()


def _init_worker(cfg: CampaignConfig, methods: tuple[str, ...]) -> None:
    global _RUNNER, _METHODS
    _load_methods()
    _RUNNER = TrialRunner(cfg)
    _METHODS = methods


def _load_methods() -> None:
    from fdir.methods import load_methods

    load_methods()
    # the peer baselines register themselves on import
    import fdir.methods.ardupilot
    import fdir.methods.px4  # noqa: F401


def _run_unit(unit: Unit, seed: int) -> tuple[Unit, list[dict[str, Any]]]:
    runner = _RUNNER
    if runner is None:  # pragma: no cover - the pool initialiser always sets it
        raise RuntimeError("worker not initialised")
    kind = unit[0]
    if kind == "limit":
        _k, layout, size = unit
        return unit, [runner.limit_cell(layout, size, seed).to_dict()]
    if kind == "fa":
        _k, layout, trial = unit
        return unit, [r.to_dict() for r in runner.fa_trial(layout, trial, seed, _METHODS)]
    _k, layout, fault, size, trial = unit
    results = runner.fault_trials(layout, fault, size, trial, seed, _METHODS)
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


class Progress:
    """A one-line text progress bar on a stream (stderr); lines at 10 % steps if not a TTY."""

    def __init__(self, total: int, stream: TextIO | None, width: int = 30) -> None:
        self.total = max(total, 1)
        self.stream = stream
        self.width = width
        self.done = 0
        self.start = time.monotonic()
        self.tty = bool(stream is not None and hasattr(stream, "isatty") and stream.isatty())
        self._last_decile = -1

    def advance(self, k: int = 1) -> None:
        self.done += k
        if self.stream is None:
            return
        frac = self.done / self.total
        elapsed = time.monotonic() - self.start
        eta = elapsed / frac - elapsed if frac > 0 else math.nan
        filled = round(self.width * frac)
        bar = "#" * filled + "-" * (self.width - filled)
        text = (
            f"bench fdir [{bar}] {100 * frac:5.1f}% {self.done}/{self.total} "
            f"elapsed {elapsed:6.0f} s eta {eta:5.0f} s"
        )
        if self.tty:
            self.stream.write("\r" + text)
            if self.done >= self.total:
                self.stream.write("\n")
            self.stream.flush()
        else:
            decile = int(10 * frac)
            if decile != self._last_decile or self.done >= self.total:
                self._last_decile = decile
                self.stream.write(text + "\n")
                self.stream.flush()


def execute(
    plan: Plan, jobs: int, progress: TextIO | None
) -> tuple[list[LimitResult], list[TrialResult], list[TrialResult]]:
    """Run every unit (in ``jobs`` processes, or here when 1) and sort the results."""
    units = plan_units(plan)
    bar = Progress(len(units), progress)
    raw: list[tuple[Unit, list[dict[str, Any]]]] = []
    if jobs <= 1:
        _init_worker(plan.cfg, plan.methods)
        for u in units:
            raw.append(_run_unit(u, plan.seed))
            bar.advance()
    else:
        with ProcessPoolExecutor(
            max_workers=jobs, initializer=_init_worker, initargs=(plan.cfg, plan.methods)
        ) as pool:
            futures = [pool.submit(_run_unit, u, plan.seed) for u in units]
            for fut in as_completed(futures):
                raw.append(fut.result())
                bar.advance()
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


# -- results --------------------------------------------------------------------------------


def _fa_table(fa: Sequence[TrialResult], plan: Plan) -> list[dict[str, Any]]:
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


def _paired(
    trials: Sequence[TrialResult], a: str, b: str
) -> dict[tuple[str, str, float], tuple[int, int, int]]:
    """Per cell: (trials, a correct and b not, b correct and a not)."""
    by: dict[tuple[str, str, float, int], dict[str, bool]] = {}
    for r in trials:
        if not r.faulty:
            continue
        by.setdefault((r.layout, r.fault, r.size, r.trial), {})[r.method] = r.outcome == "correct"
    out: dict[tuple[str, str, float], tuple[int, int, int]] = {}
    for (lay, fault, size, _k), res in by.items():
        if a not in res or b not in res:
            continue
        n, ab, ba = out.get((lay, fault, size), (0, 0, 0))
        out[(lay, fault, size)] = (
            n + 1,
            ab + int(res[a] and not res[b]),
            ba + int(res[b] and not res[a]),
        )
    return out


def _sign_test_p(wins: int, losses: int) -> float:
    """Two-sided exact sign test p-value of ``wins`` against ``losses`` (ties dropped)."""
    n = wins + losses
    if n == 0:
        return 1.0
    k = min(wins, losses)
    tail = math.fsum(math.comb(n, i) for i in range(k + 1)) / 2.0**n
    return min(1.0, 2.0 * tail)


def comparisons(trials: Sequence[TrialResult], plan: Plan) -> list[dict[str, Any]]:
    """The default method against each peer, per cell, paired on the same flights."""
    out: list[dict[str, Any]] = []
    if PROJECT_METHOD not in plan.methods:
        return out
    for peer in PEER_METHODS:
        if peer not in plan.methods:
            continue
        for (lay, fault, size), (n, ours, theirs) in sorted(
            _paired(trials, PROJECT_METHOD, peer).items(),
            key=lambda kv: (plan.layouts.index(kv[0][0]), FAULT_KINDS.index(kv[0][1]), kv[0][2]),
        ):
            p = _sign_test_p(ours, theirs)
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
    fa_rows = _fa_table(fa, plan)
    comps = comparisons(trials, plan)
    return {
        "benchmark": "accelgw bench fdir",
        "format": 1,
        "config": plan.to_dict(),
        "limit": [r.to_dict() for r in limits],
        "false_alarms": fa_rows,
        "cells": cells,
        "comparisons": comps,
        "acceptance": acceptance(limits, fa_rows, cells, comps, plan),
        "trials": [r.to_dict() for r in trials],
    }


def dumps(doc: dict[str, Any]) -> str:
    """Canonical JSON text (sorted keys, fixed separators, NaN written as null)."""
    return json.dumps(_clean(doc), sort_keys=True, indent=1, separators=(",", ": ")) + "\n"


def _clean(x: Any) -> Any:
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, (np.floating, np.integer)):
        return _clean(x.item())
    return x


# -- timing (wall clock; kept out of the deterministic part) ----------------------------------


def measure_cost(
    layouts: Sequence[str], methods: Sequence[str], cfg: CampaignConfig, samples: int, seed: int
) -> list[dict[str, Any]]:
    """Median ``Pipeline.step`` cost and ``Pipeline.run`` cost per sample, microseconds."""
    from fdir.pipeline import Pipeline
    from fdir.scenario import ErrorModel, Scenario

    _load_methods()
    out = []
    for layout in layouts:
        runner = TrialRunner(cfg)
        arr = runner.array(layout)
        rng = np.random.default_rng(seed)
        duration = max(80.0, samples / cfg.rate_hz)
        sc = Scenario(
            arr,
            seed=seed,
            rate_hz=cfg.rate_hz,
            profile=exercise_profile(rng, duration),
            errors=ErrorModel(noise_sigma=cfg.noise_sigma),
        )
        k = min(samples, len(sc))
        for method in methods:
            pipe = Pipeline(
                arr,
                arr.scale_factors,
                cfg.noise_sigma,
                cfg.rate_hz,
                method,
                false_alarm_budget=cfg.budget,
            )
            ticks = np.empty(k)
            for i in range(k):
                t0 = time.perf_counter()
                pipe.step(float(sc.t[i]), sc.raw[i], sc.present[i])
                ticks[i] = time.perf_counter() - t0
            pipe.reset()
            t0 = time.perf_counter()
            pipe.run(sc.t, sc.raw, sc.present)
            batch = (time.perf_counter() - t0) / len(sc)
            out.append(
                {
                    "layout": layout,
                    "method": method,
                    "step_median_us": float(np.median(ticks) * 1e6),
                    "step_p99_us": float(np.quantile(ticks, 0.99) * 1e6),
                    "run_per_sample_us": float(batch * 1e6),
                    "samples_step": k,
                    "samples_run": len(sc),
                }
            )
    return out


# -- command line ---------------------------------------------------------------------------


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--quick", action="store_true", help="a small campaign: two layouts, three flights per cell"
    )
    parser.add_argument("--layouts", nargs="+", metavar="LAYOUT", help="presets (default: all)")
    parser.add_argument(
        "--faults", nargs="+", metavar="FAULT", help=f"fault kinds ({', '.join(FAULT_KINDS)})"
    )
    parser.add_argument(
        "--sizes",
        nargs="+",
        type=float,
        metavar="SIZE",
        help="fault sizes for every kind that has one (units: see the report)",
    )
    parser.add_argument("--methods", nargs="+", metavar="METHOD", help="diagnosis methods")
    parser.add_argument("--trials", type=int, help="flights per cell (default 6, quick 3)")
    parser.add_argument("--seed", type=int, default=1, help="campaign seed (default 1)")
    parser.add_argument(
        "--jobs", type=int, default=0, help="worker processes (default: the number of cores)"
    )
    parser.add_argument("--json", metavar="FILE", help="write every metric and the configuration")
    parser.add_argument(
        "--report", metavar="DIR", help="write report.md and the PNG plots into DIR"
    )
    parser.add_argument(
        "--experiments", nargs="+", choices=EXPERIMENTS, help="subset of limit, fa, faults"
    )
    parser.add_argument(
        "--budget", type=float, help="false alarms per hour of every method (default 0.01)"
    )
    parser.add_argument(
        "--fa-budget", type=float, help="budget of the false-alarm experiment (default 36/h)"
    )
    parser.add_argument(
        "--fa-flights", type=int, help="fault-free flights per layout (default 6, quick 2)"
    )
    parser.add_argument(
        "--fa-flight-s", type=float, help="length of a fault-free flight (default 600 s, quick 180)"
    )
    parser.add_argument(
        "--limit-sizes",
        nargs="+",
        type=float,
        metavar="SIGMA",
        help="bias sizes of the statistical-limit experiment (noise sigmas)",
    )
    parser.add_argument(
        "--limit-spikes", type=int, help="single-sample biases per size (default 3000, quick 1500)"
    )
    parser.add_argument(
        "--accept-trials", type=int, help="flights of the seed-9 scale >= 2x cells (default 100)"
    )
    parser.add_argument(
        "--no-timing", action="store_true", help="skip the wall-clock cost measurement"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")


def _choose(
    given: Sequence[str] | None, default: Sequence[str], known: Sequence[str], field: str
) -> tuple[str, ...]:
    chosen = tuple(given) if given else tuple(default)
    for x in chosen:
        if x not in known:
            raise UsageError(f"{field}: {x!r} is not one of {', '.join(known)}")
    if len(set(chosen)) != len(chosen):
        raise UsageError(f"{field}: {list(chosen)} lists a name twice")
    return chosen


def _positive_int(name: str, value: int | None, default: int, limit: int) -> int:
    v = default if value is None else value
    if not 1 <= v <= limit:
        raise UsageError(f"{name}: {v!r} outside 1..{limit}")
    return v


def available_layouts() -> tuple[str, ...]:
    """Presets whose axes are recorded (opt-N appear once the synthesis recorded them)."""
    out = []
    for name in PRESET_NAMES:
        try:
            SensorArray.preset(name)
        except UnknownPresetError:
            continue
        out.append(name)
    return tuple(out)


def make_plan(args: argparse.Namespace) -> Plan:
    """Validate the arguments into a Plan (UsageError names the field, value and limit)."""
    from fdir.methods import load_methods

    _load_methods()
    methods_known = tuple(sorted(load_methods()))
    layouts_known = available_layouts()
    quick = bool(args.quick)
    default_layouts = ("seed-6", "seed-9") if quick else layouts_known
    layouts = _choose(args.layouts, default_layouts, layouts_known, "layouts")
    default_faults = ("none", "bias", "scale") if quick else FAULT_KINDS
    faults = _choose(args.faults, default_faults, FAULT_KINDS, "faults")
    methods = _choose(args.methods, DEFAULT_METHODS, methods_known, "methods")
    sizes: dict[str, tuple[float, ...]] = {}
    for f in faults:
        if f in SIZELESS:
            sizes[f] = (0.0,)
        elif args.sizes:
            for s in args.sizes:
                if not math.isfinite(s) or not 0.0 < s <= 1e4:
                    raise UsageError(f"sizes: {s!r} outside (0, 10000]")
            sizes[f] = tuple(sorted(set(float(s) for s in args.sizes)))
        elif quick:
            sizes[f] = {"bias": (10.0,), "scale": (2.0,)}.get(f, DEFAULT_SIZES[f][:1])
        else:
            sizes[f] = DEFAULT_SIZES[f]
    trials = _positive_int("trials", args.trials, 3 if quick else 6, 100_000)
    accept = _positive_int("accept-trials", args.accept_trials, 3 if quick else 100, 100_000)
    if args.seed is None or args.seed < 0:
        raise UsageError(f"seed: {args.seed!r} must be an integer >= 0")
    experiments = _choose(args.experiments, EXPERIMENTS, EXPERIMENTS, "experiments")
    base = CampaignConfig()
    try:
        cfg = replace(
            base,
            budget=base.budget if args.budget is None else float(args.budget),
            fa_budget=base.fa_budget if args.fa_budget is None else float(args.fa_budget),
            limit_spikes=(
                (1500 if quick else base.limit_spikes)
                if args.limit_spikes is None
                else int(args.limit_spikes)
            ),
            fa_flight_s=(
                (180.0 if quick else base.fa_flight_s)
                if args.fa_flight_s is None
                else float(args.fa_flight_s)
            ),
        )
    except ConfigurationError as error:
        raise UsageError(str(error)) from error
    fa_flights = _positive_int("fa-flights", args.fa_flights, 2 if quick else 6, 100_000)
    limit_layouts = tuple(x for x in layouts if SensorArray.preset(x).n >= 4)
    if quick:
        limit_layouts = limit_layouts[-1:]
    limit_sizes = (4.0, 8.0, 12.0) if quick else LIMIT_SIZES
    if args.limit_sizes:
        for v in args.limit_sizes:
            if not math.isfinite(v) or not 0.0 <= v <= 1000.0:
                raise UsageError(f"limit-sizes: {v!r} outside [0, 1000] sigma")
        limit_sizes = tuple(sorted(set(float(v) for v in args.limit_sizes)))
    fa_layouts = layouts[-1:] if quick else layouts
    return Plan(
        layouts=layouts,
        faults=faults,
        sizes=sizes,
        methods=methods,
        trials=trials,
        accept_trials=accept,
        seed=int(args.seed),
        limit_layouts=limit_layouts,
        limit_sizes=limit_sizes,
        fa_layouts=fa_layouts,
        fa_flights=fa_flights,
        experiments=experiments,
        cfg=cfg,
    )


def run(args: argparse.Namespace, stdout: TextIO | None = None) -> int:
    """``accelgw bench fdir``: run the campaign, print the summary, write JSON and report."""
    out = sys.stdout if stdout is None else stdout
    plan = make_plan(args)
    jobs = args.jobs if args.jobs else (os.cpu_count() or 1)
    if not 1 <= jobs <= 256:
        raise UsageError(f"jobs: {jobs!r} outside 1..256")
    # checked before the campaign runs: its results must not be lost to a bad path
    json_path = check_output_file("--json", args.json) if args.json else None
    report_dir = check_output_directory("--report", args.report) if args.report else None
    progress = None if args.no_progress else sys.stderr
    t0 = time.monotonic()
    limits, fa, trials = execute(plan, jobs, progress)
    doc = build_document(plan, limits, fa, trials)
    if not args.no_timing:
        timing_layouts = plan.layouts[-1:] if args.quick else plan.layouts
        samples = 400 if args.quick else 2000
        cost = measure_cost(timing_layouts, plan.methods, plan.cfg, samples, plan.seed)
        doc["timing"] = {
            "campaign_s": time.monotonic() - t0,
            "jobs": jobs,
            "cores": os.cpu_count(),
            "date": datetime.date.today().isoformat(),
            "cost": cost,
        }
    from gateway.bench import report

    text = report.markdown(doc, command=command_line(args))
    out.write(report.summary(doc))
    if json_path is not None:
        json_path.write_text(dumps(doc), encoding="utf-8")
    if report_dir is not None:
        report_dir.mkdir(exist_ok=True)
        (report_dir / "report.md").write_text(text, encoding="utf-8")
        for name in report.plots(doc, report_dir):
            logger.info("wrote %s", name)
    return 0


def command_line(args: argparse.Namespace) -> str:
    """The command that reproduces this campaign (the options that were given)."""
    parts = ["accelgw", "bench", "fdir"]
    if args.quick:
        parts.append("--quick")
    for name in ("layouts", "faults", "sizes", "methods", "experiments", "limit_sizes"):
        values = getattr(args, name)
        if values:
            flag = "--" + name.replace("_", "-")
            parts += [flag, *(f"{v:g}" if isinstance(v, float) else str(v) for v in values)]
    for name in (
        "trials",
        "budget",
        "fa_budget",
        "fa_flights",
        "fa_flight_s",
        "limit_spikes",
        "accept_trials",
    ):
        value = getattr(args, name)
        if value is not None:
            parts += [
                f"--{name.replace('_', '-')}",
                f"{value:g}" if isinstance(value, float) else str(value),
            ]
    parts += ["--seed", str(args.seed)]
    return " ".join(parts)
