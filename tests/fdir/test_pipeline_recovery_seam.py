"""The pipeline's side of the recovery seam: attach once, reset after attach."""

from __future__ import annotations

from fdir import Pipeline, SensorArray
from fdir.recovery import PipelineView, Recovery


class CountingRecovery(Recovery):
    """A recovery that keeps no reference to its pipeline, only counts the calls."""

    def __init__(self) -> None:
        self.calls: list[str] = []

    def attach(self, pipeline: PipelineView) -> None:
        self.calls.append("attach")

    def reset(self) -> None:
        self.calls.append("reset")


def test_any_recovery_is_reset_by_the_pipeline_it_is_attached_to() -> None:
    recovery = CountingRecovery()
    pipe = Pipeline(SensorArray.preset("seed-9"), recovery=recovery)
    assert recovery.calls == ["attach"]  # construction resets the pipeline before attaching
    pipe.reset()
    assert recovery.calls == ["attach", "reset"]
