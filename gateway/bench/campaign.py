"""FDIR evaluation campaign: Monte Carlo tables and plots against the document, peers and limit.

``accelgw bench fdir [--quick] [--layouts ...] [--faults ...] [--sizes ...] [--methods ...]
[--trials N] [--seed S] [--jobs J] [--json FILE] [--report DIR]``

The campaign itself (its three experiments, trials, scoring and statistics) is the
`evaluation` package; this module is its command line: it validates the arguments into an
`evaluation.campaign.Plan`, runs the units of work in a process pool with a progress bar,
measures the wall-clock cost and writes the summary, the JSON and the report.

Every unit of work is seeded by its own key, results are sorted into a fixed order, and the
JSON is written with sorted keys, so ``--jobs 4`` gives the same bytes as ``--jobs 1``.
Wall-clock figures (the per-sample cost of every method and layout, the campaign's duration)
are the one exception: they live in the JSON's top-level ``"timing"`` section only, which
``--no-timing`` leaves out and the determinism test ignores.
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
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import replace
from typing import Any, TextIO

import numpy as np

from evaluation.campaign import (
    DEFAULT_SIZES,
    EXPERIMENTS,
    LIMIT_SIZES,
    SIZELESS,
    Plan,
    Unit,
    build_document,
    plan_units,
    run_unit,
    sort_results,
)
from evaluation.runner import LimitResult, TrialRunner
from evaluation.scoring import TrialResult
from evaluation.trials import DEFAULT_METHODS, FAULT_KINDS, CampaignConfig, exercise_profile
from fdir.errors import ConfigurationError, UnknownPresetError
from fdir.geometry import SensorArray
from fdir.methods import load_methods
from fdir.pipeline import Pipeline
from fdir.presets import PRESET_NAMES
from fdir.scenario import ErrorModel, Scenario
from gateway.bench import report
from gateway.bench.output import check_output_directory, check_output_file
from gateway.cli import UsageError

logger = logging.getLogger(__name__)

_RUNNER: TrialRunner | None = None
_METHODS: tuple[str, ...] = ()


def _init_worker(cfg: CampaignConfig, methods: tuple[str, ...]) -> None:
    global _RUNNER, _METHODS
    load_methods()
    _RUNNER = TrialRunner(cfg)
    _METHODS = methods


def _run_unit(unit: Unit, seed: int) -> tuple[Unit, list[dict[str, Any]]]:
    runner = _RUNNER
    if runner is None:  # pragma: no cover - the pool initialiser always sets it
        raise RuntimeError("worker not initialised")
    return run_unit(runner, unit, seed, _METHODS)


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
    return sort_results(plan, raw)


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
    load_methods()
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
