"""Pipeline: the cost of one ``Pipeline.step`` and the batch throughput of ``Pipeline.run``.

``accelgw bench pipeline [--quick] [--preset seed-9] [--method combined] [--steps N]
[--seconds S] [--seed K] [--presets A,B,...|opt]`` measures, in this process:

1. **step**: a seeded standard flight (profile and error model of docs/fdir-runtime.md) goes
   sample by sample through ``Pipeline.step`` after a warm-up; each call is timed with
   ``perf_counter``.
   Reported: median, mean and 99th percentile in microseconds, and process CPU per step. The
   issue's target is a median of at most 50 us on ``seed-9``.
2. **run**: the same flight, ``--seconds`` long, through ``Pipeline.run`` in one call, fault
   free and again with a 0.5 % scale-factor step on one sensor (so one sensor is FAILED and
   classified for most of the flight). Reported: samples per second, wall clock and process
   CPU. The target is at least 200 000 samples/s on one core.
3. **per layout** (``--presets``, ``opt`` for opt-4 to opt-9): the two ``run`` flights of
   item 2 on each layout, one table row each, against the throughput goals of issue 16 (at
   least 1 000 000 samples/s per core fault free and 500 000 on the faulty flight, for every
   n = 4..9). The flights are shorter by default (``--seconds``) and the step timing is not
   repeated.

The scenario is generated before the clock starts; only the pipeline is timed.

A benchmark reports: a target that is not met (a busy machine, a slow one) is printed as "NOT
met" and the exit code stays 0. Only a wrong result exits 1: a fault declared in the fault-free
flight, or a healthy sensor blamed in the faulted one (whether the step is caught in a short
flight is reported, not required).
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

from fdir.estimate import RunResult
from fdir.geometry import SensorArray
from fdir.pipeline import Pipeline
from fdir.scenario import Fault, Scenario
from gateway.errors import UsageError

#: The issue's targets.
TARGET_STEP_US = 50.0
TARGET_RUN_SPS = 200_000.0
#: Issue 16's goals for Pipeline.run on every preset of 4 to 9 sensors (samples/s per core).
GOAL_FREE_SPS = 1_000_000.0
GOAL_FAULTY_SPS = 500_000.0
#: ``--presets opt``.
OPT_PRESETS = tuple(f"opt-{n}" for n in range(4, 10))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``accelgw bench pipeline``."""
    parser.add_argument("--quick", action="store_true", help="fewer steps, a shorter flight")
    parser.add_argument("--preset", default="seed-9", help="layout (seed-9)")
    parser.add_argument("--method", default="combined", help="diagnosis method (combined)")
    parser.add_argument("--steps", type=int, default=None, help="timed steps (20000; quick 5000)")
    parser.add_argument(
        "--seconds", type=float, default=None, help="flight for run, s (1800; quick 300)"
    )
    parser.add_argument("--seed", type=int, default=9, help="scenario seed (9)")
    parser.add_argument(
        "--presets",
        default=None,
        help="comma-separated layouts (or 'opt': opt-4..opt-9) whose run throughput is "
        "measured instead, one row each",
    )


def _check(args: argparse.Namespace) -> tuple[int, float]:
    steps = args.steps if args.steps is not None else (5000 if args.quick else 20000)
    seconds = args.seconds if args.seconds is not None else (300.0 if args.quick else 1800.0)
    if not 100 <= steps <= 1_000_000:
        raise UsageError(f"--steps: value {steps} outside 100..1000000")
    if not 10.0 <= seconds <= 7200.0:
        raise UsageError(f"--seconds: value {seconds} outside 10..7200")
    if args.seed < 0:
        raise UsageError(f"--seed: value {args.seed} must be >= 0")
    return steps, seconds


def time_steps(pipe: Pipeline, sc: Scenario, steps: int, warmup: int = 1000) -> dict[str, float]:
    """Time ``steps`` calls of ``step`` after ``warmup`` untimed ones."""
    t, raw, present = sc.t, sc.raw, sc.present
    total = min(len(sc), warmup + steps)
    for k in range(min(warmup, total)):
        pipe.step(t[k], raw[k], present[k])
    cost = np.empty(total - warmup)
    clock = time.perf_counter
    cpu0 = time.process_time()
    for i, k in enumerate(range(warmup, total)):
        t0 = clock()
        pipe.step(t[k], raw[k], present[k])
        cost[i] = clock() - t0
    cpu = time.process_time() - cpu0
    us = cost * 1e6
    return {
        "steps": float(us.size),
        "median_us": float(np.median(us)),
        "mean_us": float(us.mean()),
        "p99_us": float(np.percentile(us, 99)),
        "cpu_us": cpu / us.size * 1e6,
    }


#: Events that blame a sensor: any of them on a healthy sensor is a wrong result.
BLAMING_EVENTS: tuple[str, ...] = ("isolated", "confirmed")


def blamed_sensors(result: RunResult) -> set[int]:
    """Sensors that the run isolated or confirmed as faulty."""
    return {e.sensor for e in result.events if e.kind in BLAMING_EVENTS and e.sensor >= 0}


def time_run(pipe: Pipeline, sc: Scenario) -> tuple[dict[str, float], RunResult]:
    """Time one ``run`` over the whole scenario; the figures and the run's result."""
    w0, c0 = time.perf_counter(), time.process_time()
    result = pipe.run(sc.t, sc.raw, sc.present)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    figures = {
        "samples": float(len(sc)),
        "wall_s": wall,
        "cpu_s": cpu,
        "sps_wall": len(sc) / wall,
        "sps_cpu": len(sc) / cpu if cpu > 0 else float("inf"),
        "events": float(len(result.events)),
    }
    return figures, result


def _flights(array: SensorArray, seed: int, seconds: float) -> list[tuple[str, Scenario, set[int]]]:
    """The fault-free flight and the one with a 0.5 % scale step on sensor 0."""
    return [
        ("fault free", Scenario(array, seed=seed, duration=seconds), set()),
        (
            "0.5 % scale step on sensor 0 at 10 % of the flight",
            Scenario(
                array,
                seed=seed,
                duration=seconds,
                faults=[Fault.scale_step(0, 0.1 * seconds, 5e-3)],
            ),
            {0},
        ),
    ]


def _preset_list(text: str) -> list[str]:
    names = list(OPT_PRESETS) if text == "opt" else [p for p in text.split(",") if p]
    if not names:
        raise UsageError("--presets: no layout given (a comma-separated list, or 'opt')")
    return names


def run_presets(args: argparse.Namespace, seconds: float) -> int:
    """One row per layout: both run flights against issue 16's goals."""
    names = _preset_list(args.presets)
    arrays = [SensorArray.preset(name) for name in names]
    print(
        f"pipeline run per layout: method {args.method}, seed {args.seed}, {seconds:g} s "
        f"flights; Python {platform.python_version()}, numpy {np.__version__}, "
        f"{os.cpu_count()} cores, load average {_load():.1f}"
    )
    print(f"{'layout':12s} {'fault free':>14s} {'faulty':>14s}  samples/s per core (events)")
    status = 0
    missed = []
    for array in arrays:
        row = []
        for _label, flight, faulty in _flights(array, args.seed, seconds):
            pipe = Pipeline(array, flight.scale_factors, 2e-3, flight.rate_hz, method=args.method)
            rt, result = time_run(pipe, flight)
            goal = GOAL_FAULTY_SPS if faulty else GOAL_FREE_SPS
            if rt["sps_cpu"] < goal:
                missed.append(f"{array.name} {'faulty' if faulty else 'fault free'}")
            row.append(f"{rt['sps_cpu']:>10,.0f} ({int(rt['events'])})")
            if blamed_sensors(result) - faulty:
                status = 1
                row[-1] += " WRONG"
        print(f"{array.name:12s} {row[0]:>14s} {row[1]:>14s}")
    print(
        f"goal (issue 16): >= {GOAL_FREE_SPS:,.0f} fault free and >= {GOAL_FAULTY_SPS:,.0f} "
        f"faulty per core: {'met' if not missed else 'NOT met: ' + '; '.join(missed)}"
    )
    if status:
        print("result: WRONG, a healthy sensor blamed (rows marked WRONG)")
    else:
        print("result: correct, no healthy sensor blamed")
    return status


def _load() -> float:
    return os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")


def run(args: argparse.Namespace) -> int:
    steps, seconds = _check(args)
    if args.presets is not None:
        return run_presets(args, seconds if args.seconds is not None else min(seconds, 600.0))
    array = SensorArray.preset(args.preset)
    load = _load()
    print(
        f"pipeline benchmark: {array.name} ({array.n} sensors), method {args.method}, "
        f"seed {args.seed}; Python {platform.python_version()}, numpy {np.__version__}, "
        f"{os.cpu_count()} cores, load average {load:.1f}"
    )
    step_flight = max(seconds, (steps + 1000) / 200.0 + 1.0)
    sc = Scenario(array, seed=args.seed, duration=step_flight)
    pipe = Pipeline(array, sc.scale_factors, 2e-3, sc.rate_hz, method=args.method)
    st = time_steps(pipe, sc, steps)
    ok_step = st["median_us"] <= TARGET_STEP_US
    print(
        f"step: {int(st['steps'])} samples, median {st['median_us']:.1f} us, mean "
        f"{st['mean_us']:.1f} us, p99 {st['p99_us']:.1f} us, CPU {st['cpu_us']:.1f} us per step"
    )
    print(f"target median <= {TARGET_STEP_US:g} us: {'met' if ok_step else 'NOT met'}")
    status = 0
    flights = _flights(array, args.seed, seconds)
    for label, flight, faulty in flights:
        pipe = Pipeline(array, flight.scale_factors, 2e-3, flight.rate_hz, method=args.method)
        rt, result = time_run(pipe, flight)
        ok_run = rt["sps_cpu"] >= TARGET_RUN_SPS
        print(
            f"run ({label}): {int(rt['samples'])} samples in {rt['wall_s']:.2f} s wall, "
            f"{rt['cpu_s']:.2f} s CPU: {rt['sps_wall']:,.0f} samples/s wall, "
            f"{rt['sps_cpu']:,.0f} samples/s per core; {int(rt['events'])} events"
        )
        print(
            f"target >= {TARGET_RUN_SPS:,.0f} samples/s on one core: "
            f"{'met' if ok_run else 'NOT met'}"
        )
        blamed = blamed_sensors(result)
        wrong = sorted(blamed - faulty)
        if wrong:
            status = 1
            names = ", ".join(array.labels[i] for i in wrong)
            print(f"result: WRONG, healthy sensor(s) blamed: {names}")
        elif faulty:
            caught = "caught" if faulty <= blamed else "not caught in this flight"
            print(f"result: correct, no healthy sensor blamed; the fault {caught}")
        else:
            print("result: correct, no fault declared")
    return status
