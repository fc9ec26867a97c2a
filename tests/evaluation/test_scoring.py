"""One trial's score against the ground truth (evaluation.scoring)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from evaluation.scoring import BLAMED_CODES, OK_CODE, TrialResult, optimum_rms, score_trial
from evaluation.trials import FaultRecord, TrialKey
from fdir.errors import ConfigurationError
from fdir.geometry import SensorArray
from fdir.health import SensorStatus

N = 9
RATE = 200.0
OK, SUSPECT, FAILED, CALIBRATING, EXCLUDED, OFFLINE = range(6)
NOMINAL, DEGRADED, UNISOLATED, LOST = range(4)


def _quiet_trial(samples: int = 2000) -> dict[str, np.ndarray]:
    """A trial's record at 1 g along x: every sensor OK, NOMINAL, the estimate 1e-3 off."""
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


def _score(f: dict[str, np.ndarray], truth: list[FaultRecord], **kw: object) -> TrialResult:
    array = SensorArray.preset("seed-9")
    key = TrialKey("seed-9", "bias", 10.0, "glt", 0)
    return score_trial(key, h=array.H, sigma=2e-3, truth=truth, **f, **kw)  # type: ignore[arg-type]


def test_correct_isolation_with_delays() -> None:
    f = _quiet_trial()
    onset = 500
    f["status"][onset + 3 :, 4] = SUSPECT
    f["status"][onset + 8 :, 4] = FAILED
    f["status"][onset + 50 :, 4] = EXCLUDED
    f["mode"][onset + 8 :] = DEGRADED
    r = _score(f, [FaultRecord(4, "bias", onset / RATE)])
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
    f = _quiet_trial()
    f["status"][600:, 2] = FAILED  # a healthy sensor blamed
    wrong = _score(f, [FaultRecord(4, "bias", 2.0)])
    assert wrong.outcome == "wrong" and wrong.false_alarms == 1

    f = _quiet_trial()
    f["mode"][450:] = UNISOLATED
    f["valid"][400:] = False
    un = _score(f, [FaultRecord(4, "bias", 2.0)])
    assert un.outcome == "unisolated"
    assert un.detection_delay_s == pytest.approx(50 / RATE)
    assert un.sf_rms is None and un.valid_fraction == 0.0
    assert un.false_alarms == 0  # the unisolated alarm came while the fault was present

    missed = _score(_quiet_trial(), [FaultRecord(4, "bias", 2.0)])
    assert missed.outcome == "missed" and missed.detection_delay_s is None

    f = _quiet_trial()
    f["mode"][100:140] = UNISOLATED
    f["mode"][300:320] = UNISOLATED
    f["status"][700:, 1] = FAILED
    clean = _score(f, [])
    assert clean.outcome == "false_alarm" and clean.false_alarms == 3
    assert _score(_quiet_trial(), []).outcome == "clean"


def test_two_faults_need_both_blamed_and_offline_counts() -> None:
    f = _quiet_trial()
    f["status"][500:, 1] = OFFLINE
    r = _score(f, [FaultRecord(1, "dead", 2.0), FaultRecord(6, "bias", 2.0)])
    assert r.outcome == "unisolated"
    f["status"][900:, 6] = FAILED
    r = _score(f, [FaultRecord(1, "dead", 2.0), FaultRecord(6, "bias", 2.0)])
    assert r.outcome == "correct"
    assert r.isolation_delay_s == pytest.approx(900 / RATE - 2.0)


def test_recalibration_error_in_ppm() -> None:
    f = _quiet_trial()
    f["status"][500:900, 3] = FAILED
    k_true = np.ones((2000, N))
    k_true[400:, 3] = 1.002
    recal = [(3, 900 / RATE, 1.002 * (1 + 40e-6))]
    r = _score(f, [FaultRecord(3, "scale", 2.0)], recalibrations=recal, true_scale_factors=k_true)
    assert r.outcome == "correct"
    assert r.recal_ppm == pytest.approx(40.0, rel=1e-6)
    assert r.recal_time_s == pytest.approx(900 / RATE - 2.0)


def test_what_a_wrong_blame_costs() -> None:
    f = _quiet_trial()
    f["status"][500:900, 2] = CALIBRATING  # healthy 2 blamed for 400 samples, then back
    f["status"][1500:, 6] = EXCLUDED  # healthy 6 out of use to the end: 500 samples
    f["status"][800:, 4] = FAILED  # the faulty one
    k_true = np.ones((2000, N))
    k_true[:, 2] = 1.0 + 30e-6  # its healthy error, which the written value is compared with
    recal = [(2, 900 / RATE, (1.0 + 30e-6) * (1.0 - 250e-6)), (4, 950 / RATE, 1.0)]
    r = _score(f, [FaultRecord(4, "bias", 3.0)], recalibrations=recal, healthy_scale_factors=k_true)
    assert r.outcome == "wrong" and r.blamed == [2, 4, 6]
    ((sensor, t, ppm),) = r.healthy_recalibrations
    assert (sensor, t) == (2, 900 / RATE)
    assert ppm == pytest.approx(-250.0, rel=1e-6)
    assert r.healthy_out_at_end == [6]
    assert r.healthy_blamed_s == pytest.approx((400 + 500) / RATE)
    # without the truth the write is still counted, its error unknown
    plain = _score(f, [FaultRecord(4, "bias", 3.0)], recalibrations=recal)
    assert plain.healthy_recalibrations == [[2, 900 / RATE, None]]
    clean = _score(_quiet_trial(), [FaultRecord(4, "bias", 3.0)])
    assert (clean.healthy_recalibrations, clean.healthy_out_at_end) == ([], [])
    assert clean.healthy_blamed_s == 0.0


def test_score_rejects_bad_shapes() -> None:
    f = _quiet_trial()
    f["status"] = f["status"][:, :5]
    with pytest.raises(ConfigurationError, match="status"):
        _score(f, [])
    with pytest.raises(ConfigurationError, match="sensor index"):
        _score(_quiet_trial(), [FaultRecord(12, "bias", 1.0)])


def test_optimum_rms_against_monte_carlo_least_squares() -> None:
    array = SensorArray.preset("seed-7")
    healthy = [0, 1, 2, 3, 5, 6]
    sigma = 2e-3
    rng = np.random.default_rng(7)
    h = array.H[healthy]
    noise = rng.normal(0.0, sigma, size=(20000, len(healthy)))
    err = np.linalg.lstsq(h, noise.T, rcond=None)[0].T  # LS estimate of a = 0
    mc = math.sqrt(float(np.mean(np.sum(err**2, axis=1))))
    assert optimum_rms(array.H, healthy, sigma) == pytest.approx(mc, rel=0.02)
    assert optimum_rms(array.H, [0, 1], sigma) == math.inf


def test_blamed_states_are_the_runtimes_codes() -> None:
    blamed = (
        SensorStatus.FAILED,
        SensorStatus.CALIBRATING,
        SensorStatus.EXCLUDED,
        SensorStatus.OFFLINE,
    )
    assert sorted(BLAMED_CODES) == sorted(int(s) for s in blamed)
    assert OK_CODE == SensorStatus.OK == OK
