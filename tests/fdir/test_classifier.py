"""`FaultClassifier` on its own: residual sums in, a fault type out.

The residuals are synthetic and seeded: a sensor whose residual follows its axis reading is a
scale fault, a constant one a bias, one that scatters far beyond the noise is noisy.
"""

from __future__ import annotations

import numpy as np
import pytest

from fdir import SensorArray
from fdir.classifier import MIN_CLASSIFY_SAMPLES, FaultClassifier
from fdir.reconstruction import GeometryTable, SubsetGeometry, mask_of

ARRAY = SensorArray.preset("seed-9")
SIGMA = np.full(ARRAY.n, 2e-3)
FULL_SCALE = 50.0 * 9.80665
MARGIN = 10.83  # chi-square(1) at 1 - 1e-3, the pipeline's isolation margin
FAILED_SENSOR = 4


def _classifier(noisy_ratio: float = 4.0) -> FaultClassifier:
    return FaultClassifier(SIGMA, FULL_SCALE, noisy_ratio, MARGIN)


def _geometry_without(j: int) -> SubsetGeometry:
    """The set in service once sensor j has failed (j outside it)."""
    table = GeometryTable.shared(ARRAY, SIGMA)
    return table.get(mask_of(k for k in range(ARRAY.n) if k != j))


def _feed(
    clf: FaultClassifier,
    *,
    scale_error: float = 0.0,
    bias: float = 0.0,
    noise_factor: float = 1.0,
    samples: int = 400,
    seed: int = 3,
) -> None:
    """Samples of a varying excitation; sensor FAILED_SENSOR (FAILED, outside the set) reads
    ``(1 + scale_error) h . a + bias`` plus noise; the others are healthy."""
    rng = np.random.default_rng(seed)
    geo = _geometry_without(FAILED_SENSOR)
    n = ARRAY.n
    failed = np.zeros(n, dtype=bool)
    failed[FAILED_SENSOR] = True
    suspect = np.zeros(n, dtype=bool)
    present = np.ones(n, dtype=bool)
    for _ in range(samples):
        # the excitation changes (1 g in a random direction each sample): scale and bias
        # separate
        direction = rng.normal(size=3)
        force = 9.80665 * direction / np.linalg.norm(direction)
        truth = ARRAY.H @ force
        m = truth + rng.normal(0.0, 2e-3, n)
        m[FAILED_SENSOR] = (
            (1.0 + scale_error) * truth[FAILED_SENSOR] + bias + rng.normal(0.0, 2e-3 * noise_factor)
        )
        mc = np.where(geo.w > 0.0, m, 0.0)
        mc[FAILED_SENSOR] = 0.0
        y = geo.stack @ mc
        u = y[3 : 3 + n]
        z = y[3 + n + geo.dof :]
        clf.add(m, u, z, geo, present, suspect, failed)


def test_a_residual_that_follows_the_axis_reading_is_a_scale_fault() -> None:
    clf = _classifier()
    _feed(clf, scale_error=5e-3)
    assert clf.classify(FAILED_SENSOR) == "scale"


def test_a_constant_residual_is_a_bias() -> None:
    clf = _classifier()
    _feed(clf, bias=0.05)
    assert clf.classify(FAILED_SENSOR) == "bias"


def test_a_reversed_gain_is_a_sign_fault_not_a_drift() -> None:
    clf = _classifier()
    _feed(clf, scale_error=-2.0)
    assert clf.classify(FAILED_SENSOR) == "sign"


def test_scatter_far_beyond_the_noise_is_noisy() -> None:
    clf = _classifier()
    _feed(clf, noise_factor=10.0)
    assert clf.classify(FAILED_SENSOR) == "noisy"


def test_the_noisy_ratio_sets_where_noisy_begins() -> None:
    # a scatter of 3 sigma (variance ratio 9) is noisy at the default ratio 4, not at 16
    strict, lenient = _classifier(4.0), _classifier(16.0)
    _feed(strict, noise_factor=3.0)
    _feed(lenient, noise_factor=3.0)
    assert strict.classify(FAILED_SENSOR) == "noisy"
    assert lenient.classify(FAILED_SENSOR) != "noisy"


def test_a_healthy_residual_names_no_type() -> None:
    clf = _classifier()
    _feed(clf)
    assert clf.classify(FAILED_SENSOR) == ""


def test_too_few_samples_name_no_type_and_only_tracked_sensors_count() -> None:
    clf = _classifier()
    _feed(clf, bias=0.05, samples=MIN_CLASSIFY_SAMPLES - 1)
    assert clf.count(FAILED_SENSOR) == MIN_CLASSIFY_SAMPLES - 1
    assert clf.classify(FAILED_SENSOR) == ""
    # the healthy sensors are neither SUSPECT nor FAILED: nothing summed for them
    others = [j for j in range(ARRAY.n) if j != FAILED_SENSOR]
    assert all(clf.count(j) == 0 for j in others)


def test_forget_and_reset_start_the_sums_afresh() -> None:
    clf = _classifier()
    _feed(clf, bias=0.05)
    clf.forget(FAILED_SENSOR)
    assert clf.count(FAILED_SENSOR) == 0
    assert clf.classify(FAILED_SENSOR) == ""
    _feed(clf, bias=0.05)
    clf.reset()
    assert not clf.sums.any()


def test_an_absent_or_out_of_range_value_is_not_summed() -> None:
    clf = _classifier()
    geo = _geometry_without(FAILED_SENSOR)
    n = ARRAY.n
    failed = np.zeros(n, dtype=bool)
    failed[FAILED_SENSOR] = True
    none = np.zeros(n, dtype=bool)
    m = np.zeros(n)
    m[FAILED_SENSOR] = 1e9  # beyond full scale
    with np.errstate(all="raise"):
        clf.add(m, np.zeros(n), np.zeros(n), geo, np.ones(n, dtype=bool), none, failed)
        m[FAILED_SENSOR] = np.nan  # absent: garbage must not even be squared
        absent = np.ones(n, dtype=bool)
        absent[FAILED_SENSOR] = False
        clf.add(m, np.zeros(n), np.zeros(n), geo, absent, none, failed)
    assert clf.count(FAILED_SENSOR) == 0


@pytest.mark.parametrize("scale_error", [3e-3, -3e-3])
def test_block_sums_equal_the_sums_of_single_samples(scale_error: float) -> None:
    rng = np.random.default_rng(11)
    geo = _geometry_without(FAILED_SENSOR)
    n, count = ARRAY.n, 64
    failed = np.zeros(n, dtype=bool)
    failed[FAILED_SENSOR] = True
    forces = rng.normal(0.0, 5.0, (count, 3))
    mb = forces @ ARRAY.H.T + rng.normal(0.0, 2e-3, (count, n))
    mb[:, FAILED_SENSOR] *= 1.0 + scale_error
    ub = forces @ ARRAY.H.T
    present = np.ones((count, n), dtype=bool)
    single, block = _classifier(), _classifier()
    for k in range(count):
        single.add(mb[k], ub[k], np.zeros(n), geo, present[k], np.zeros(n, dtype=bool), failed)
    block.add_block(mb, ub, geo, present, failed)
    np.testing.assert_allclose(block.sums, single.sums, rtol=1e-12, atol=1e-12)
