"""`gateway.pipeline_setup`: the [fdir] table reaches the pipeline's diagnosis method."""

from __future__ import annotations

import pytest

from fdir import SensorArray
from fdir.methods.combined import Combined
from fdir.methods.glt import GLT
from gateway.config import ConfigError, parse_config
from gateway.pipeline_setup import pipeline_from_config


@pytest.mark.parametrize("method", ["combined", "glt", "sequential", "relations"])
def test_the_pair_scale_limit_reaches_the_glt(method: str) -> None:
    config = parse_config({"fdir": {"method": method, "pair_scale_limit": 0.0}})
    pipe = pipeline_from_config(SensorArray.preset("opt-5"), [1.0] * 5, config.fdir, 200.0)
    glt = pipe.method.glt if isinstance(pipe.method, Combined) else pipe.method
    if method in ("combined", "glt"):
        assert isinstance(glt, GLT) and glt.pair_scale_limit == 0.0
    else:
        assert not isinstance(glt, GLT)
    default = parse_config({"fdir": {"method": method}})
    pipe = pipeline_from_config(SensorArray.preset("opt-5"), [1.0] * 5, default.fdir, 200.0)
    glt = pipe.method.glt if isinstance(pipe.method, Combined) else pipe.method
    if isinstance(glt, GLT):
        assert glt.pair_scale_limit == pytest.approx(1e-2)


def test_the_pair_scale_limit_is_checked() -> None:
    with pytest.raises(ConfigError, match=r"fdir.pair_scale_limit: value 2 outside \[0, 1\]"):
        parse_config({"fdir": {"pair_scale_limit": 2}})
