"""The campaign's pure core (fdir.evaluation): seeds, scoring against the truth, summaries."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fdir import evaluation as ev
from fdir.errors import ConfigurationError
from fdir.geometry import SensorArray

N = 9
RATE = 200.0
OK, SUSPECT, FAILED, CALIBRATING, EXCLUDED, OFFLINE = range(6)
NOMINAL, DEGRADED, UNISOLATED, LOST = range(4)


def _flight(samples: int = 2000) -> dict[str, np.ndarray]:
    t = np.arange(samples) / RATE
    a = np.column_stack([np.full(samples, 9.8), np.zeros(samples), np.zeros(samples)])
    return {
        "t": t,
        "status": np.zeros((samples, N), dtype=np.int8),
        "mode": np.zeros(samples, dtype=np.int8),
        "a_true": a,
        "a_hat": a + 1e-3,
        "valid": np.ones(samples, dtype=bool),
    }


def _score(f: dict[str, np.ndarray], truth: list[ev.FaultRecord], **kw: object) -> ev.TrialResult:
    array = SensorArray.preset("seed-9")
    key = ev.TrialKey("seed-9", "bias", 10.0, "glt", 0)
    return ev.score_trial(key, h=array.H, sigma=2e-3, truth=truth, **f, **kw)  # type: ignore[arg-type]


def test_seeds_are_stable_and_shared_by_the_methods() -> None:
    a = ev.scenario_seed(1, "seed-9", "bias", 10.0, 3)
    assert a == ev.scenario_seed(1, "seed-9", "bias", 10.0, 3)
    others = {
        ev.scenario_seed(2, "seed-9", "bias", 10.0, 3),
        ev.scenario_seed(1, "seed-8", "bias", 10.0, 3),
        ev.scenario_seed(1, "seed-9", "scale", 10.0, 3),
        ev.scenario_seed(1, "seed-9", "bias", 5.0, 3),
        ev.scenario_seed(1, "seed-9", "bias", 10.0, 4),
    }
    assert a not in others and len(others) == 5
    # independently: the documented derivation
    ss = np.random.SeedSequence(
        1,
        spawn_key=(ev._crc("seed-9"), ev._crc("bias"), ev.size_key(10.0), 3),
    )
    assert a == int(ss.generate_state(1, dtype=np.uint64)[0])
    assert ev.method_seed(1, "seed-9", "bias", 10.0, "glt", 3) != ev.method_seed(
        1, "seed-9", "bias", 10.0, "px4", 3
    )
    with pytest.raises(ConfigurationError, match="seed"):
        ev.scenario_seed(-1, "seed-9", "bias", 1.0, 0)
    with pytest.raises(ConfigurationError, match="trial"):
        ev.scenario_seed(1, "seed-9", "bias", 1.0, -2)


def test_correct_isolation_with_delays() -> None:
    f = _flight()
    onset = 500
    f["status"][onset + 3 :, 4] = SUSPECT
    f["status"][onset + 8 :, 4] = FAILED
    f["status"][onset + 50 :, 4] = EXCLUDED
    f["mode"][onset + 8 :] = DEGRADED
    r = _score(f, [ev.FaultRecord(4, "bias", onset / RATE)])
    assert r.outcome == "correct"
    assert r.blamed == [4] and r.faulty == [4]
    assert r.detection_delay_s == pytest.approx(3 / RATE)
    assert r.isolation_delay_s == pytest.approx(8 / RATE)
    assert r.false_alarms == 0
    assert r.suspects == 1
    assert r.sf_rms == pytest.approx(math.sqrt(3) * 1e-3)
    assert r.valid_fraction == 1.0
    assert r.flight_s == pytest.approx(2000 / RATE)
    assert r.fault_s == pytest.approx((2000 - onset) / RATE)


def test_wrong_unisolated_missed_and_false_alarms() -> None:
    f = _flight()
    f["status"][600:, 2] = FAILED  # a healthy sensor blamed
    wrong = _score(f, [ev.FaultRecord(4, "bias", 2.0)])
    assert wrong.outcome == "wrong" and wrong.false_alarms == 1

    f = _flight()
    f["mode"][450:] = UNISOLATED
    f["valid"][400:] = False
    un = _score(f, [ev.FaultRecord(4, "bias", 2.0)])
    assert un.outcome == "unisolated"
    assert un.detection_delay_s == pytest.approx(50 / RATE)
    assert un.sf_rms is None and un.valid_fraction == 0.0
    assert un.false_alarms == 0  # the unisolated alarm came while the fault was present

    missed = _score(_flight(), [ev.FaultRecord(4, "bias", 2.0)])
    assert missed.outcome == "missed" and missed.detection_delay_s is None

    f = _flight()
    f["mode"][100:140] = UNISOLATED
    f["mode"][300:320] = UNISOLATED
    f["status"][700:, 1] = FAILED
    clean = _score(f, [])
    assert clean.outcome == "false_alarm" and clean.false_alarms == 3
    assert _score(_flight(), []).outcome == "clean"


def test_two_faults_need_both_blamed_and_offline_counts() -> None:
    f = _flight()
    f["status"][500:, 1] = OFFLINE
    r = _score(f, [ev.FaultRecord(1, "dead", 2.0), ev.FaultRecord(6, "bias", 2.0)])
    assert r.outcome == "unisolated"
    f["status"][900:, 6] = FAILED
    r = _score(f, [ev.FaultRecord(1, "dead", 2.0), ev.FaultRecord(6, "bias", 2.0)])
    assert r.outcome == "correct"
    assert r.isolation_delay_s == pytest.approx(900 / RATE - 2.0)


def test_recalibration_error_in_ppm() -> None:
    f = _flight()
    f["status"][500:900, 3] = FAILED
    k_true = np.ones((2000, N))
    k_true[400:, 3] = 1.002
    recal = [(3, 900 / RATE, 1.002 * (1 + 40e-6))]
    r = _score(
        f, [ev.FaultRecord(3, "scale", 2.0)], recalibrations=recal, true_scale_factors=k_true
    )
    assert r.outcome == "correct"
    assert r.recal_ppm == pytest.approx(40.0, rel=1e-6)
    assert r.recal_time_s == pytest.approx(900 / RATE - 2.0)


def test_score_rejects_bad_shapes() -> None:
    f = _flight()
    f["status"] = f["status"][:, :5]
    with pytest.raises(ConfigurationError, match="status"):
        _score(f, [])
    with pytest.raises(ConfigurationError, match="sensor index"):
        _score(_flight(), [ev.FaultRecord(12, "bias", 1.0)])


def test_optimum_rms_against_monte_carlo_least_squares() -> None:
    array = SensorArray.preset("seed-7")
    healthy = [0, 1, 2, 3, 5, 6]
    sigma = 2e-3
    rng = np.random.default_rng(7)
    h = array.H[healthy]
    noise = rng.normal(0.0, sigma, size=(20000, len(healthy)))
    err = np.linalg.lstsq(h, noise.T, rcond=None)[0].T  # LS estimate of a = 0
    mc = math.sqrt(float(np.mean(np.sum(err**2, axis=1))))
    assert ev.optimum_rms(array.H, healthy, sigma) == pytest.approx(mc, rel=0.02)
    assert ev.optimum_rms(array.H, [0, 1], sigma) == math.inf


def test_summaries_and_intervals() -> None:
    lo, hi = ev.wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=1e-4)
    lo, hi = ev.wilson_interval(50, 100)
    assert lo == pytest.approx(0.4038, abs=1e-4) and hi == pytest.approx(0.5962, abs=1e-4)
    base = dict(
        layout="seed-9",
        fault="bias",
        size=10.0,
        method="glt",
        flight_s=3600.0,
        fault_s=3000.0,
        detection_delay_s=0.1,
        isolation_delay_s=0.2,
        suspects=0,
        sf_rms=0.003,
        sf_rms_optimum=0.002,
        valid_fraction=1.0,
        recal_ppm=None,
        recal_time_s=None,
    )
    rs = [
        ev.TrialResult(trial=k, outcome=o, faulty=[k % 9], blamed=b, false_alarms=fa, **base)
        for k, (o, b, fa) in enumerate(
            [("correct", [0], 0), ("correct", [1], 0), ("wrong", [5], 1), ("missed", [], 0)]
        )
    ]
    (s,) = ev.summarise(list(reversed(rs)))
    assert s.trials == 4 and s.counts == {"correct": 2, "wrong": 1, "missed": 1}
    assert s.p_correct == 0.5 and s.p_wrong == 0.25 and s.p_missed == 0.25
    assert s.flight_hours == pytest.approx(4.0)
    assert s.false_alarms_per_hour == pytest.approx(0.25)
    assert s.detection_delay_median_s == pytest.approx(0.1)
    other = ev.TrialResult(
        trial=0, outcome="clean", faulty=[], blamed=[], false_alarms=0, **{**base, "method": "px4"}
    )
    cells = ev.summarise([*rs, other])
    assert [c.method for c in cells] == ["glt", "px4"]


def test_campaign_config_validation() -> None:
    ev.CampaignConfig()
    with pytest.raises(ConfigurationError, match="budget"):
        ev.CampaignConfig(budget=0.0)
    with pytest.raises(ConfigurationError, match="flight_s"):
        ev.CampaignConfig(flight_s=30.0)
    with pytest.raises(ConfigurationError, match="onset"):
        ev.CampaignConfig(onset_min_s=9.0, onset_max_s=8.0)
    with pytest.raises(ConfigurationError, match="limit_spikes"):
        ev.CampaignConfig(limit_spikes=0)


def test_status_codes_agree_with_the_runtime() -> None:
    estimate = pytest.importorskip("fdir.estimate")
    assert estimate.STATUS_NAMES == ev.STATUS_NAMES
    assert estimate.MODE_NAMES == ev.MODE_NAMES


def test_trial_sensors_cover_the_layout() -> None:
    n = 9
    firsts = [ev.first_sensor("seed-9", "bias", 10.0, k, n) for k in range(n)]
    assert sorted(firsts) == list(range(n))
    for k in range(3 * n):
        s = ev.first_sensor("seed-7", "bias2", 10.0, k, 7)
        assert ev.second_sensor(s, k, 7) != s
    partners = {ev.second_sensor(0, k, n) for k in range(0, n * (n - 1), n)}
    assert partners == set(range(1, n))


def test_fault_specs_follow_the_size_units() -> None:
    cfg = ev.CampaignConfig()
    faults, truth = ev.make_faults("bias", 10.0, 3, 5.0, 0, cfg)
    assert faults[0].kind == "bias_step" and faults[0].size == pytest.approx(10 * cfg.noise_sigma)
    assert truth == [ev.FaultRecord(3, "bias", 5.0)]
    faults, _ = ev.make_faults("scale", 2.0, 1, 5.0, 0, cfg)
    assert faults[0].size == pytest.approx(2 * cfg.admissible_scale_error)
    faults, truth = ev.make_faults("scale2", 2.0, 1, 5.0, 4, cfg, 9)
    assert [f.size for f in faults] == pytest.approx([2e-3, 3e-3])
    assert {r.sensor for r in truth} == {1, ev.second_sensor(1, 4, 9)}
    faults, truth = ev.make_faults("noise", 5.0, 2, 4.0, 0, cfg)
    assert truth[0].t_end == pytest.approx(4.0 + cfg.burst_s)
    assert ev.make_faults("none", 0.0, 0, 1.0, 0, cfg) == ([], [])
    with pytest.raises(ConfigurationError, match="fault"):
        ev.make_faults("melt", 1.0, 0, 1.0, 0, cfg)
    with pytest.raises(ConfigurationError, match="double fault"):
        ev.make_faults("bias2", 1.0, 0, 1.0, 0, cfg)
