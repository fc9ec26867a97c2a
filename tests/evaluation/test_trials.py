"""Trial definitions (evaluation.trials): seeds, the configuration, sensors and faults."""

from __future__ import annotations

import numpy as np
import pytest

from evaluation.trials import (
    CampaignConfig,
    FaultRecord,
    _crc,
    first_sensor,
    make_faults,
    method_seed,
    scenario_seed,
    second_sensor,
    size_key,
)
from fdir.errors import ConfigurationError


def test_seeds_are_stable_and_shared_by_the_methods() -> None:
    a = scenario_seed(1, "seed-9", "bias", 10.0, 3)
    assert a == scenario_seed(1, "seed-9", "bias", 10.0, 3)
    others = {
        scenario_seed(2, "seed-9", "bias", 10.0, 3),
        scenario_seed(1, "seed-8", "bias", 10.0, 3),
        scenario_seed(1, "seed-9", "scale", 10.0, 3),
        scenario_seed(1, "seed-9", "bias", 5.0, 3),
        scenario_seed(1, "seed-9", "bias", 10.0, 4),
    }
    assert a not in others and len(others) == 5
    # independently: the documented derivation
    ss = np.random.SeedSequence(
        1,
        spawn_key=(_crc("seed-9"), _crc("bias"), size_key(10.0), 3),
    )
    assert a == int(ss.generate_state(1, dtype=np.uint64)[0])
    assert method_seed(1, "seed-9", "bias", 10.0, "glt", 3) != method_seed(
        1, "seed-9", "bias", 10.0, "px4", 3
    )
    with pytest.raises(ConfigurationError, match="seed"):
        scenario_seed(-1, "seed-9", "bias", 1.0, 0)
    with pytest.raises(ConfigurationError, match="trial"):
        scenario_seed(1, "seed-9", "bias", 1.0, -2)


def test_campaign_config_validation() -> None:
    CampaignConfig()
    with pytest.raises(ConfigurationError, match="budget"):
        CampaignConfig(budget=0.0)
    with pytest.raises(ConfigurationError, match="flight_s"):
        CampaignConfig(flight_s=30.0)
    with pytest.raises(ConfigurationError, match="onset"):
        CampaignConfig(onset_min_s=9.0, onset_max_s=8.0)
    with pytest.raises(ConfigurationError, match="limit_spikes"):
        CampaignConfig(limit_spikes=0)


def test_trial_sensors_cover_the_layout() -> None:
    n = 9
    firsts = [first_sensor("seed-9", "bias", 10.0, k, n) for k in range(n)]
    assert sorted(firsts) == list(range(n))
    for k in range(3 * n):
        s = first_sensor("seed-7", "bias2", 10.0, k, 7)
        assert second_sensor(s, k, 7) != s
    partners = {second_sensor(0, k, n) for k in range(0, n * (n - 1), n)}
    assert partners == set(range(1, n))


def test_fault_specs_follow_the_size_units() -> None:
    cfg = CampaignConfig()
    faults, truth = make_faults("bias", 10.0, 3, 5.0, 0, cfg)
    assert faults[0].kind == "bias_step" and faults[0].size == pytest.approx(10 * cfg.noise_sigma)
    assert truth == [FaultRecord(3, "bias", 5.0)]
    faults, _ = make_faults("scale", 2.0, 1, 5.0, 0, cfg)
    assert faults[0].size == pytest.approx(2 * cfg.admissible_scale_error)
    faults, truth = make_faults("scale2", 2.0, 1, 5.0, 4, cfg, 9)
    assert [f.size for f in faults] == pytest.approx([2e-3, 3e-3])
    assert {r.sensor for r in truth} == {1, second_sensor(1, 4, 9)}
    faults, truth = make_faults("noise", 5.0, 2, 4.0, 0, cfg)
    assert truth[0].t_end == pytest.approx(4.0 + cfg.burst_s)
    assert make_faults("none", 0.0, 0, 1.0, 0, cfg) == ([], [])
    with pytest.raises(ConfigurationError, match="fault"):
        make_faults("melt", 1.0, 0, 1.0, 0, cfg)
    with pytest.raises(ConfigurationError, match="double fault"):
        make_faults("bias2", 1.0, 0, 1.0, 0, cfg)
