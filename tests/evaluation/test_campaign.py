"""The campaign's plan, units of work and their order (evaluation.campaign), without a pool."""

from __future__ import annotations

from evaluation.campaign import (
    Plan,
    acceptance,
    comparisons,
    plan_units,
    run_unit,
    sort_results,
    wrong_blame_costs,
)
from evaluation.runner import TrialRunner
from evaluation.scoring import TrialResult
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


def _result(method: str, layout: str, trial: int, **score: object) -> TrialResult:
    base: dict[str, object] = dict(
        layout=layout,
        fault="bias",
        size=10.0,
        method=method,
        trial=trial,
        outcome="correct",
        faulty=[4],
        blamed=[4],
        flight_s=100.0,
        fault_s=50.0,
        detection_delay_s=0.1,
        isolation_delay_s=0.2,
        false_alarms=0,
        suspects=0,
        sf_rms=None,
        sf_rms_optimum=None,
        valid_fraction=None,
        recal_ppm=None,
        recal_time_s=None,
    )
    base.update(score)
    return TrialResult(**base)  # type: ignore[arg-type]


def test_wrong_blame_costs_sum_per_layout_and_method() -> None:
    plan = _plan()
    trials = [
        _result(
            "glt",
            "seed-9",
            0,
            outcome="wrong",
            blamed=[2, 4],
            healthy_recalibrations=[[2, 10.0, -300.0]],
            healthy_blamed_s=36.0,
        ),
        _result(
            "glt",
            "seed-9",
            1,
            outcome="wrong",
            blamed=[4, 7],
            healthy_recalibrations=[[7, 20.0, 120.0], [7, 40.0, None]],
            healthy_out_at_end=[7],
            healthy_blamed_s=72.0,
        ),
        _result("glt", "seed-9", 2),
        _result("px4", "seed-6", 0),
    ]
    fa = [_result("px4", "seed-9", 0, fault="fa", faulty=[], blamed=[], outcome="clean")]
    rows = {
        (r["experiment"], r["layout"], r["method"]): r for r in wrong_blame_costs(fa, trials, plan)
    }
    assert set(rows) == {
        ("fa", "seed-9", "px4"),
        ("faults", "seed-9", "glt"),
        ("faults", "seed-6", "px4"),
    }
    ours = rows[("faults", "seed-9", "glt")]
    assert ours["flights"] == 3 and ours["flights_with_healthy_blamed"] == 2
    assert ours["healthy_recalibrations"] == 3  # the write of unknown error counts too
    assert ours["healthy_recal_abs_ppm_max"] == 300.0
    assert ours["healthy_recal_abs_ppm_median"] == 300.0  # of 120 and 300: the upper middle
    assert ours["healthy_out_at_end"] == 1
    assert ours["healthy_blamed_hours"] == 108.0 / 3600.0
    assert rows[("faults", "seed-6", "px4")]["flights_with_healthy_blamed"] == 0


def test_wrong_isolation_acceptance_counts_the_default_on_fault_cells() -> None:
    plan = _plan(methods=("combined", "px4"))
    cells = [
        {
            "layout": "seed-9",
            "fault": "bias",
            "size": 10.0,
            "method": "combined",
            "trials": 300,
            "counts": {"correct": 299, "wrong": 1},
        },
        {
            "layout": "seed-9",
            "fault": "bias",
            "size": 10.0,
            "method": "px4",
            "trials": 300,
            "counts": {"wrong": 50},
        },
        {
            "layout": "seed-9",
            "fault": "none",
            "size": 0.0,
            "method": "combined",
            "trials": 100,
            "counts": {"clean": 100},
        },
    ]
    point = acceptance([], [], cells, [], plan)["wrong_isolations_le_0p5pct"]
    assert (point["trials"], point["wrong"], point["holds"]) == (300, 1, True)  # 0.33 %
    cells[0].update(trials=400, counts={"correct": 397, "wrong": 3})  # 0.75 %
    assert acceptance([], [], cells, [], plan)["wrong_isolations_le_0p5pct"]["holds"] is False


def test_peers_are_compared_on_isolable_flights_and_guesses_may_not_be_wrong() -> None:
    # seed-4 cannot isolate an offset: px4's lucky culprit there is no better isolation, and
    # the default's wrong one there fails its own acceptance point
    plan = _plan(methods=("combined", "px4"))
    trials = [
        _result("combined", "seed-4", 0, outcome="unisolated", faulty=[1], blamed=[]),
        _result("px4", "seed-4", 0, outcome="correct", faulty=[1], blamed=[1]),
        _result("combined", "seed-9", 0, outcome="unisolated"),
        _result("px4", "seed-9", 0, outcome="correct"),
    ]
    comps = comparisons(trials, plan)
    assert [(c["layout"], c["peer_only_correct"]) for c in comps] == [("seed-9", 1)]
    point = acceptance([], [], [], comps, plan, trials)["no_wrong_isolation_where_not_isolable"]
    assert (point["trials"], point["wrong"], point["holds"]) == (1, 0, True)
    trials[0] = _result("combined", "seed-4", 0, outcome="wrong", faulty=[1], blamed=[3])
    point = acceptance([], [], [], comps, plan, trials)["no_wrong_isolation_where_not_isolable"]
    assert (point["wrong"], point["holds"]) == (1, False)
