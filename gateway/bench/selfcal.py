"""Self-calibration: the cost of continuous calibration per step, and the precision it reaches.

``accelgw bench selfcal`` flies the seeded ``seed-9`` scenario (the error model of
docs/fdir-runtime.md: 50 ppm scale-factor errors, drifts up to 100 ppm/h, 2e-3 m/s^2 noise at
200 Hz) through two Pipelines, one without a recovery component and one with
`fdir.selfcal.SelfCalibration` (continuous calibration on), and reports:

- the cost of `Pipeline.step`, both Pipelines stepped in turn on the same samples (median, 90th
  and 99th percentiles, maximum) and the extra median cost of the calibration;
- the batch throughput of `Pipeline.run` over the whole flight, with and without;
- per sensor, at the end of the flight: the continuous calibration's relative scale-factor
  error against the truth (common mode removed), its reported standard deviation, the recent
  data's standard deviation and the excitation along the axis: the precision each sensor
  reaches and why.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from fdir.geometry import SensorArray
from fdir.pipeline import Pipeline
from fdir.scenario import Scenario
from fdir.selfcal import SelfCalibration
from gateway.errors import UsageError

#: The per-step target of the issue (the whole step, calibration included), microseconds.
TARGET_US = 50.0

#: Bounds of ``--steps``: percentiles need one timed step; more than a million is hours.
STEPS_LIMITS = (1, 1_000_000)
#: Bounds of ``--duration``, s: a calibration block is one second of flight; a day at most.
DURATION_LIMITS = (1.0, 86400.0)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``accelgw bench selfcal``."""
    parser.add_argument("--quick", action="store_true", help="a 10-minute flight, fewer steps")
    parser.add_argument("--seed", type=int, default=9, help="scenario seed (9)")
    parser.add_argument("--layout", default="seed-9", help="sensor layout preset (seed-9)")
    parser.add_argument(
        "--duration", type=float, default=None, help="flight length, s (3600; quick: 600)"
    )
    parser.add_argument(
        "--steps", type=int, default=None, help="samples timed with step() (20000; quick: 4000)"
    )


def _percentiles(ns: np.ndarray) -> str:
    us = ns / 1e3
    p50, p90, p99 = np.percentile(us, [50, 90, 99])
    return f"median {p50:6.1f} us  p90 {p90:6.1f}  p99 {p99:7.1f}  max {us.max():8.1f}"


def _check(args: argparse.Namespace) -> tuple[float, int]:
    """(duration, steps) of the run; UsageError names the option, its value and the limit."""
    duration = args.duration if args.duration is not None else (600.0 if args.quick else 3600.0)
    steps: int = args.steps if args.steps is not None else (4000 if args.quick else 20000)
    low, high = DURATION_LIMITS
    if not low <= duration <= high:  # NaN fails too
        raise UsageError(f"--duration: value {duration:g} outside {low:g}..{high:g} s")
    first, last = STEPS_LIMITS
    if not first <= steps <= last:
        raise UsageError(f"--steps: value {steps} outside {first}..{last}")
    return duration, steps


def run(args: argparse.Namespace) -> int:
    """Run the benchmark and print its figures."""
    duration, steps = _check(args)
    array = SensorArray.preset(args.layout)
    scen = Scenario(array, seed=args.seed, duration=duration)
    kh, sigma, rate = scen.scale_factors, scen.errors.noise_sigma, scen.rate_hz
    count = len(scen)
    steps = min(steps, count)
    print(
        f"self-calibration benchmark: {array.name}, seed {args.seed}, {duration:g} s at "
        f"{rate:g} Hz ({count} samples), noise {sigma:g} m/s^2"
    )

    # -- step(): both pipelines in turn on the same samples --------------------------------
    off = Pipeline(array, kh, sigma, rate)
    on = Pipeline(array, kh, sigma, rate, recovery=SelfCalibration())
    t_off = np.empty(steps, dtype=np.int64)
    t_on = np.empty(steps, dtype=np.int64)
    clock = time.perf_counter_ns
    for k in range(steps):
        tk, rk, pk = float(scen.t[k]), scen.raw[k], scen.present[k]
        c0 = clock()
        off.step(tk, rk, pk)
        c1 = clock()
        on.step(tk, rk, pk)
        c2 = clock()
        t_off[k] = c1 - c0
        t_on[k] = c2 - c1
    extra = float(np.median(t_on) - np.median(t_off)) / 1e3
    print(f"step, calibration off: {_percentiles(t_off)}  ({steps} samples)")
    print(f"step, calibration on:  {_percentiles(t_on)}")
    med_on = float(np.median(t_on)) / 1e3
    verdict = "met" if med_on <= TARGET_US else "NOT met"
    print(
        f"extra median cost of the calibration: {extra:.1f} us; target whole step <= "
        f"{TARGET_US:g} us: {verdict}"
    )
    share = float(np.mean(t_on > 200_000))
    print(f"steps above 200 us with calibration (block ends, once per second): {share:.2%}")

    # -- run(): batch throughput over the whole flight -------------------------------------
    for name, rec in (("off", None), ("on", SelfCalibration())):
        pipe = Pipeline(array, kh, sigma, rate, recovery=rec)
        w0, p0 = time.perf_counter(), time.process_time()
        res = pipe.run(scen.t, scen.raw, scen.present)
        dt, cpu = time.perf_counter() - w0, time.process_time() - p0
        faults = len(res.events_of("confirmed"))
        print(
            f"run, calibration {name}: {count / dt:10.0f} samples/s wall ({dt:.2f} s), "
            f"{count / cpu:10.0f} samples/s per core ({cpu:.2f} s CPU), faults declared: {faults}"
        )
        if rec is None:
            continue
        status = rec.status
        if status.array is None or status.observability is None:
            print("no calibration estimate (no block accepted)")
            continue
        est = status.array
        t_end = float(scen.t[-1])
        truth = scen.scale_error + scen.drift * t_end
        anchor = list(est.anchor)
        truth = truth - truth[anchor].mean()
        print("sensor  error ppm  std ppm  |z|   recent std ppm  excitation rms m/s^2")
        for i, label in enumerate(array.labels):
            err = (est.scale_error[i] - truth[i]) * 1e6
            std = est.scale_std[i] * 1e6
            rec_std = status.observability.sensors[i].recent_std * 1e6
            print(
                f"{label:6s} {err:9.1f} {std:8.1f} {abs(err) / std:5.2f} {rec_std:14.1f} "
                f"{est.excitation_rms[i]:18.3f}"
            )
        # duplicates on one axis (x and x', ...): the precision of their difference, which
        # does not depend on the anchor
        pairs = []
        for i, label in enumerate(array.labels):
            if label + "'" in array.labels:
                j = array.labels.index(label + "'")
                cov = est.scale_correlation[i, j] * est.scale_std[i] * est.scale_std[j]
                var = est.scale_std[i] ** 2 + est.scale_std[j] ** 2 - 2.0 * cov
                err = (est.scale_error[i] - est.scale_error[j]) - (truth[i] - truth[j])
                std = float(np.sqrt(max(var, 0.0)))
                pairs.append(f"{label}-{label}' {err * 1e6:+.1f} ppm (std {std * 1e6:.1f})")
        if pairs:
            print("differences of duplicates, error (std): " + ", ".join(pairs))
        print(f"blocks used {est.blocks_used}, rejected {est.blocks_rejected}")
    return 0
