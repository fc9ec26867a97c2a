"""Flying the trials: one Pipeline per (layout, method, variant), every method on every flight.

`TrialRunner` builds the seeded scenario of a trial (evaluation.trials), runs it through each
method (the project's, the document's and the peers' baselines px4 and ardupilot, all from
`fdir.methods`) and scores it (evaluation.scoring); `TrialRunner.limit_cell` measures the
per-sample detection of the chi-square test against its theory (fdir.theory).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from evaluation.scoring import TrialResult, score_trial
from evaluation.trials import (
    PROJECT_METHOD,
    SHORT_FAULTS,
    CampaignConfig,
    FaultRecord,
    TrialKey,
    exercise_profile,
    first_sensor,
    make_faults,
    scenario_seed,
    true_scale_factors,
)
from fdir.errors import ConfigurationError
from fdir.estimate import RunResult
from fdir.flight_profile import FlightProfile
from fdir.geometry import FloatArray, SensorArray
from fdir.health import STATUS_NAMES
from fdir.pipeline import Pipeline
from fdir.scenario import ErrorModel, Fault, Scenario
from fdir.selfcal import SelfCalibration
from fdir.theory import binomial_halfwidth, detection_at_threshold

#: Methods that run with the self-calibration component: the project's own; the peer
#: baselines have none, and the document's recovery is part of the pipeline.
RECOVERY_METHODS: frozenset[str] = frozenset({PROJECT_METHOD})
#: The self-calibration component a trial of RECOVERY_METHODS gets (a fresh one per trial).
RECOVERY = SelfCalibration


def recovery_name() -> str:
    """The recovery component's dotted name, as the campaign's JSON records it."""
    return f"{RECOVERY.__module__}.{RECOVERY.__qualname__}"


@dataclass
class LimitResult:
    """Empirical per-sample detection of the chi-square test beside its theoretical value.

    ``spikes`` single-sample biases of ``size`` sigma, cycling over the sensors, during a coast;
    ``hits`` of them exceeded the pipeline's threshold. ``theory`` is the mean over the same
    spikes of ``ncx2.sf(threshold, dof, size^2 w_jj)`` (fdir.theory).
    """

    layout: str
    size: float
    spikes: int
    hits: int
    empirical: float
    theory: float
    threshold: float
    dof: int
    p_false_alarm: float
    diff: float
    halfwidth: float

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class TrialRunner:
    """Runs campaign trials; keeps one Pipeline per (layout, method, variant) and resets it.

    Building a Pipeline precomputes the geometry of every sensor subset (the expensive part),
    so a runner reuses them: before each trial the believed scale factors are restored and
    `Pipeline.reset` clears every state. Trials are independent of what ran before (the
    campaign checks it: a parallel run, where each process sees other trials, must equal the
    serial one).
    """

    def __init__(self, cfg: CampaignConfig) -> None:
        self.cfg = cfg
        self._arrays: dict[str, SensorArray] = {}
        self._pipes: dict[tuple[str, str, str], Pipeline] = {}

    def array(self, layout: str) -> SensorArray:
        arr = self._arrays.get(layout)
        if arr is None:
            arr = SensorArray.preset(layout)
            self._arrays[layout] = arr
        return arr

    def pipeline(self, layout: str, method: str, variant: str = "faults") -> Pipeline:
        """A reset Pipeline; variants: "faults" (budget), "fa" (fa_budget), "limit" (glt)."""
        key = (layout, method, variant)
        pipe = self._pipes.get(key)
        arr = self.array(layout)
        if pipe is None:
            cfg = self.cfg
            if variant not in ("faults", "fa", "limit"):
                raise ConfigurationError(f"variant: {variant!r} is not faults, fa or limit")
            extra: dict[str, Any] = {}
            if variant == "limit":
                # the per-sample test alone: no intermittent-fault logic on repeated spikes, and
                # a blamed sensor cleared after one clean sample (the spikes are one sample)
                extra = {"intermittent_limit": 10**9, "clear_samples": 1}
            pipe = Pipeline(
                arr,
                arr.scale_factors,
                cfg.noise_sigma,
                cfg.rate_hz,
                method,
                false_alarm_budget=cfg.fa_budget if variant == "fa" else cfg.budget,
                admissible_scale_error=cfg.admissible_scale_error,
                **extra,
            )
            self._pipes[key] = pipe
        else:
            kh = pipe.scale_factors
            for j in np.flatnonzero(kh != arr.scale_factors):
                pipe.set_scale_factor(int(j), float(arr.scale_factors[j]))
        pipe.reset()
        # a fresh self-calibration component per trial, for the project's method only
        if variant == "faults" and method in RECOVERY_METHODS:
            rec = RECOVERY()
            pipe.recovery = rec
            rec.attach(pipe)
        return pipe

    # -- the fault campaign -------------------------------------------------------------------

    def scenario(
        self, layout: str, fault: str, size: float, trial: int, seed: int
    ) -> tuple[Scenario, list[FaultRecord]]:
        """The seeded flight of one trial (the same for every method)."""
        cfg = self.cfg
        arr = self.array(layout)
        s = scenario_seed(seed, layout, fault, size, trial)
        rng = np.random.default_rng(np.random.SeedSequence(s, spawn_key=(101,)))
        duration = cfg.short_flight_s if fault in SHORT_FAULTS else cfg.flight_s
        profile = exercise_profile(rng, duration)
        onset = float(rng.uniform(cfg.onset_min_s, cfg.onset_max_s))
        sensor = first_sensor(layout, fault, size, trial, arr.n)
        faults, truth = make_faults(fault, size, sensor, onset, trial, cfg, arr.n)
        sc = Scenario(
            arr,
            seed=s,
            rate_hz=cfg.rate_hz,
            profile=profile,
            faults=faults,
            errors=ErrorModel(noise_sigma=cfg.noise_sigma),
        )
        return sc, truth

    def fault_trials(
        self, layout: str, fault: str, size: float, trial: int, seed: int, methods: Sequence[str]
    ) -> list[TrialResult]:
        """One flight, diagnosed by every method in ``methods``."""
        sc, truth = self.scenario(layout, fault, size, trial, seed)
        k_true = true_scale_factors(sc) if any(f.is_scale_factor for f in sc.faults) else None
        out = []
        for method in methods:
            res = self.pipeline(layout, method, "faults").run(sc.t, sc.raw, sc.present)
            out.append(
                self._score(
                    TrialKey(layout, fault, float(size), method, trial), sc, truth, res, k_true
                )
            )
        return out

    def _score(
        self,
        key: TrialKey,
        sc: Scenario,
        truth: Sequence[FaultRecord],
        res: RunResult,
        k_true: FloatArray | None,
    ) -> TrialResult:
        recal = [(e.sensor, e.t, e.new) for e in res.events if e.kind == "recalibrated"]
        faulty = {f.sensor for f in truth}
        # the truth behind a scale factor written to a healthy sensor, computed only then
        k_healthy = k_true
        if k_healthy is None and any(s not in faulty for s, _t, _k in recal):
            k_healthy = true_scale_factors(sc)
        return score_trial(
            key,
            t=sc.t,
            truth=truth,
            status=res.status,
            mode=res.mode,
            a_true=sc.specific_force,
            a_hat=res.specific_force,
            valid=res.valid,
            h=sc.array.H,
            sigma=self.cfg.noise_sigma,
            recalibrations=recal,
            true_scale_factors=k_true,
            healthy_scale_factors=k_healthy,
        )

    # -- false alarms ---------------------------------------------------------------------

    def fa_trial(
        self, layout: str, trial: int, seed: int, methods: Sequence[str], ideal: bool = False
    ) -> list[TrialResult]:
        """A fault-free standard flight (docs/fdir-runtime.md's profile) at ``fa_budget``.

        With ``ideal`` the sensors have white noise only (no scale-factor error, drift or
        offset): the model the thresholds are derived for.
        """
        cfg = self.cfg
        arr = self.array(layout)
        s = scenario_seed(seed, layout, "fa", 0.0, trial)
        model = ErrorModel.ideal(cfg.noise_sigma) if ideal else ErrorModel(cfg.noise_sigma)
        sc = Scenario(arr, seed=s, duration=cfg.fa_flight_s, rate_hz=cfg.rate_hz, errors=model)
        out = []
        for method in methods:
            res = self.pipeline(layout, method, "fa").run(sc.t, sc.raw, sc.present)
            out.append(self._score(TrialKey(layout, "fa", 0.0, method, trial), sc, [], res, None))
        return out

    # -- the statistical limit -------------------------------------------------------------

    def limit_cell(self, layout: str, size: float, seed: int, method: str = "glt") -> LimitResult:
        """Per-sample detection of single-sample biases of ``size`` sigma during a coast."""
        cfg = self.cfg
        arr = self.array(layout)
        n = arr.n
        spacing = cfg.limit_spacing_s
        count = int(cfg.limit_spikes)
        lead = 1.0  # seconds of clean coast before the first spike
        duration = lead + count * spacing + 1.0
        dt = 1.0 / cfg.rate_hz
        starts = lead + spacing * np.arange(count)
        # snap the spikes onto sample times so that each covers exactly one sample
        idx = np.round(starts * cfg.rate_hz).astype(np.int64)
        faults = [
            Fault.bias_step(
                int(k % n),
                float(i) * dt - 0.25 * dt,
                size * cfg.noise_sigma,
                float(i) * dt + 0.5 * dt,
            )
            for k, i in enumerate(idx)
        ]
        s = scenario_seed(seed, layout, "limit", size, 0)
        # white noise only: the theory's model (healthy offsets would shift the curve)
        sc = Scenario(
            arr,
            seed=s,
            rate_hz=cfg.rate_hz,
            profile=FlightProfile([], duration),
            faults=faults,
            errors=ErrorModel.ideal(cfg.noise_sigma),
        )
        pipe = self.pipeline(layout, method, "limit")
        res = pipe.run(sc.t, sc.raw, sc.present)
        in_service = np.isin(res.status, [STATUS_NAMES.index("OK"), STATUS_NAMES.index("SUSPECT")])
        full_before = in_service[idx - 1].all(axis=1)
        use = idx[full_before]
        sensors = (np.arange(count) % n)[full_before]
        hits = int(np.sum(res.statistic[use] > res.threshold[use]))
        spikes = int(use.size)
        dof = n - 3
        thr = pipe.thresholds.chi2_value(dof)
        w = pipe.geometry.get(pipe.geometry.full_mask).w
        per_sensor = np.array(
            [float(detection_at_threshold([size], float(w[j]), dof, thr)[0]) for j in range(n)]
        )
        expected = float(per_sensor[sensors].mean()) if spikes else math.nan
        empirical = hits / spikes if spikes else math.nan
        return LimitResult(
            layout=layout,
            size=float(size),
            spikes=spikes,
            hits=hits,
            empirical=empirical,
            theory=expected,
            threshold=float(thr),
            dof=dof,
            p_false_alarm=float(pipe.thresholds.chi2[dof].p_false_alarm),
            diff=empirical - expected,
            halfwidth=binomial_halfwidth(expected, max(spikes, 1)),
        )
