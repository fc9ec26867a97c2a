"""The campaign's plan, units of work and their order (evaluation.campaign), without a pool."""

from __future__ import annotations

from evaluation.campaign import Plan, plan_units, run_unit, sort_results
from evaluation.runner import TrialRunner
from evaluation.trials import CampaignConfig


def _plan(**changes: object) -> Plan:
    fields: dict[str, object] = dict(
        layouts=("seed-6", "seed-9"),
        faults=("none", "scale"),
        sizes={"none": (0.0,), "scale": (2.0,)},
        methods=("glt", "px4"),
        trials=2,
        accept_trials=3,
        seed=1,
        limit_layouts=("seed-9",),
        limit_sizes=(8.0,),
        fa_layouts=("seed-9",),
        fa_flights=1,
        experiments=("limit", "fa", "faults"),
        cfg=CampaignConfig(flight_s=80.0, fa_flight_s=60.0, limit_spikes=20),
    )
    fields.update(changes)
    return Plan(**fields)  # type: ignore[arg-type]


def test_units_cover_every_experiment_and_the_acceptance_cell() -> None:
    units = plan_units(_plan())
    assert units[0] == ("limit", "seed-9", 8.0) and units[1] == ("fa", "seed-9", 0)
    faults = [u for u in units if u[0] == "fault"]
    # two trials per cell, three for the acceptance cell (seed-9, scale >= 2)
    assert len([u for u in faults if u[1:4] == ("seed-9", "scale", 2.0)]) == 3
    assert len([u for u in faults if u[1:4] == ("seed-6", "scale", 2.0)]) == 2
    assert plan_units(_plan(experiments=("fa",))) == [("fa", "seed-9", 0)]


def test_results_come_out_in_one_order_whatever_order_the_units_ran() -> None:
    plan = _plan(
        layouts=("seed-6",),
        faults=("scale",),
        sizes={"scale": (2.0,)},
        trials=2,
        experiments=("faults",),
    )
    runner = TrialRunner(plan.cfg)
    raw = [run_unit(runner, unit, plan.seed, plan.methods) for unit in plan_units(plan)]
    # the units in the other order, each run by a runner that saw other trials before
    again = [run_unit(runner, unit, plan.seed, plan.methods) for unit in reversed(plan_units(plan))]
    _limits, _fa, in_order = sort_results(plan, raw)
    _limits, _fa, reordered = sort_results(plan, again)
    assert [r.to_dict() for r in in_order] == [r.to_dict() for r in reordered]
    assert [(r.trial, r.method) for r in in_order] == [
        (0, "glt"),
        (1, "glt"),
        (0, "px4"),
        (1, "px4"),
    ]
