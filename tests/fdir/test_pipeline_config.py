"""`PipelineConfig`: frozen, checked once, and the same pipeline as the keyword arguments."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from fdir import Pipeline, Scenario, SensorArray
from fdir.errors import ConfigurationError
from fdir.pipeline_config import PipelineConfig, PipelineOptions
from fdir.scenario import Fault

ARRAY = SensorArray.preset("seed-9")


@pytest.mark.parametrize(
    ("fields", "words"),
    [
        ({"rate_hz": 0.0}, ["rate_hz", "0.0", "> 0"]),
        ({"rate_hz": 2e5}, ["rate_hz", "200000", "100000"]),
        ({"method": "nonsense"}, ["method", "nonsense", "combined"]),
        ({"method_options": 3}, ["method_options", "3", "mapping"]),
        ({"false_alarm_budget": math.nan}, ["false_alarm_budget", "nan", "> 0"]),
        ({"false_alarm_budget": 1e9}, ["false_alarm_budget", "1000000000", "0.5"]),
        ({"admissible_error": -1.0}, ["admissible_error", "-1.0", "> 0"]),
        ({"healthy_scale_error": -1e-4}, ["healthy_scale_error", "-0.0001", ">= 0"]),
        ({"healthy_scale_error": "x"}, ["healthy_scale_error", "'x'", "not a number"]),
        ({"window_s": True}, ["window_s", "True", "not a number"]),
        ({"offline_after": 0}, ["offline_after", "0", ">= 1"]),
        ({"online_after": 1.5}, ["online_after", "1.5", "integer"]),
        ({"dead_after": -3}, ["dead_after", "-3", ">= 1"]),
        ({"intermittent_limit": 0}, ["intermittent_limit", "0", ">= 1"]),
        ({"intermittent_window_s": 0.0}, ["intermittent_window_s", "0.0", "> 0"]),
        ({"noisy_ratio": math.inf}, ["noisy_ratio", "inf", "finite"]),
        ({"classify_every": 0}, ["classify_every", "0", ">= 1"]),
        ({"block_size": 15}, ["block_size", "15", ">= 16"]),
        ({"exclude_other_faults": 1}, ["exclude_other_faults", "1", "bool"]),
    ],
)
def test_a_bad_field_is_refused_in_one_line_naming_field_value_and_limit(
    fields: dict[str, object], words: list[str]
) -> None:
    with pytest.raises(ConfigurationError) as info:
        PipelineConfig(**fields)  # type: ignore[arg-type]
    message = str(info.value)
    assert "\n" not in message
    for word in words:
        assert word in message, (word, message)


def test_the_record_is_frozen_and_normalised() -> None:
    config = PipelineConfig(rate_hz=100, confirm_samples=np.int64(7), window_s=10)
    assert config.rate_hz == 100.0 and isinstance(config.rate_hz, float)
    assert config.confirm_samples == 7 and type(config.confirm_samples) is int
    assert isinstance(config.window_s, float)
    with pytest.raises(dataclasses.FrozenInstanceError):
        config.rate_hz = 50.0  # type: ignore[misc]


def test_method_options_are_a_read_only_copy() -> None:
    options = {"glt": {"max_faults": 1}}
    config = PipelineConfig(method_options=options)
    options["sequential"] = {}
    assert config.method_options is not None
    assert set(config.method_options) == {"glt"}
    with pytest.raises(TypeError):
        config.method_options["x"] = 1  # type: ignore[index]


def test_replace_checks_again() -> None:
    config = PipelineConfig().replace(clear_samples=10)
    assert config.clear_samples == 10
    with pytest.raises(ConfigurationError, match="clear_samples"):
        config.replace(clear_samples=0)


def test_the_keyword_options_are_the_config_fields() -> None:
    fields = {f.name for f in dataclasses.fields(PipelineConfig)}
    assert set(PipelineOptions.__annotations__) | {"rate_hz", "method"} == fields


def test_pipeline_takes_a_config_and_the_keywords_change_it() -> None:
    config = PipelineConfig(rate_hz=100.0, method="glt", confirm_samples=8)
    pipe = Pipeline(ARRAY, config=config)
    assert pipe.config is config
    assert (pipe.rate_hz, pipe.method_name, pipe.confirm_samples) == (100.0, "glt", 8)
    changed = Pipeline(ARRAY, None, 2e-3, 50.0, config=config, clear_samples=7)
    assert changed.config == config.replace(rate_hz=50.0, clear_samples=7)
    assert Pipeline(ARRAY).config == PipelineConfig()


def test_pipeline_refuses_what_is_no_config() -> None:
    with pytest.raises(ConfigurationError, match="config: 3 is not"):
        Pipeline(ARRAY, config=3)  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="confirm_sample"):
        Pipeline(ARRAY, confirm_sample=3)  # type: ignore[call-arg]


def test_a_config_gives_the_same_results_as_the_keywords() -> None:
    flight = Scenario(
        ARRAY, seed=4, duration=20.0, faults=[Fault.bias_step(2, 5.0, 0.05, end=12.0)]
    )
    keywords = Pipeline(ARRAY, flight.scale_factors, confirm_samples=4, clear_samples=30)
    config = PipelineConfig(confirm_samples=4, clear_samples=30)
    configured = Pipeline(ARRAY, flight.scale_factors, config=config)
    a = keywords.run(flight.t, flight.raw, flight.present)
    b = configured.run(flight.t, flight.raw, flight.present)
    np.testing.assert_array_equal(a.status, b.status)
    np.testing.assert_array_equal(a.specific_force, b.specific_force)
    assert [e.kind for e in a.events] == [e.kind for e in b.events]
    assert any(e.kind == "confirmed" for e in a.events)
