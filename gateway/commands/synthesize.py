"""``accelgw synthesize N [--require-isolable F] [--json]``: structure synthesis for N sensors.

First the document's morphological analysis over the catalogue (fdir.synthesis
``enumerate_variants``): how many allocations were enumerated, how many met each requirement,
the admissible variants ranked by the comparison criteria, and where the document's own
layout for N (its Table 3, our ``seed-N``) stands. Then the continuous optimisation past the
catalogue (``optimise_layout``) in the axis mode of the recorded ``opt-N`` (all N axes free) or
the one asked for (``--mode primaries``: x, y, z kept), the axes with their figures, compared
with the recorded preset (``opt-N``; ``seed-5`` for five sensors in primaries mode).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
from typing import Any

import numpy as np

from fdir.errors import UnknownPresetError
from fdir.geometry import SensorArray
from fdir.morphology import (
    MAX_ENUMERATED_SENSORS,
    REQUIRED_SOURCES,
    MorphologicalAnalysis,
    RankedVariant,
    Variant,
    VariantFigures,
    assess_allocation,
    check_require_isolable,
    enumerate_variants,
    variant_figures,
)
from fdir.presets import SEED_LAYOUTS
from fdir.synthesis import (
    AXIS_MODES,
    MIN_SENSORS,
    MODE_FREE,
    MODE_PRIMARIES,
    LayoutFigures,
    OptimisationSettings,
    OptimisedLayout,
    default_isolation,
    default_mode,
    isolation_target,
    layout_figures,
    optimise_layout,
    precision_bound,
)
from gateway.cli import UsageError

logger = logging.getLogger(__name__)

#: Rows of the ranking printed by default.
DEFAULT_TOP = 15
#: The optimiser reproduces a recorded preset when its figures agree within these.
REPRODUCTION_ANGLE_DEG = 0.05
REPRODUCTION_PRECISION = 1e-3
REPRODUCTION_MARGIN = 1e-3


def register(sub: Any) -> None:
    parser: argparse.ArgumentParser = sub.add_parser(
        "synthesize",
        help="structure synthesis: catalogue enumeration and the optimised layout for N",
        description=(
            "The document's morphological analysis for N sensors (enumeration over the "
            "catalogue, requirements, ranking of the admissible variants), then the "
            "continuous optimisation of free axes that gives the opt-N preset."
        ),
    )
    parser.add_argument(
        "n", metavar="N", help=f"number of sensors, {MIN_SENSORS} to {MAX_ENUMERATED_SENSORS}"
    )
    parser.add_argument(
        "--require-isolable",
        metavar="F",
        default=None,
        help="keep only variants that isolate at least F additive faults (0 <= F, N - 2F >= 3)",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument(
        "--top",
        metavar="K",
        default=None,
        help=f"rows of the ranking to print (default {DEFAULT_TOP}, with --json all; 0 = all)",
    )
    parser.add_argument(
        "--free-axes",
        action="store_true",
        help="add the document's S4, S5 (seed-5's two skew axes) to the catalogue",
    )
    parser.add_argument(
        "--no-optimise", action="store_true", help="skip the continuous optimisation"
    )
    parser.add_argument(
        "--starts",
        metavar="K",
        default=None,
        help=f"optimiser multi-start count (default {OptimisationSettings().starts})",
    )
    parser.add_argument(
        "--seed",
        metavar="S",
        default=None,
        help=f"optimiser seed (default {OptimisationSettings().seed})",
    )
    parser.add_argument(
        "--mode",
        metavar="MODE",
        default=None,
        help=(
            f"optimiser axis mode: {MODE_FREE} (all N axes free) or {MODE_PRIMARIES} (x, y, z "
            "kept, N - 3 free axes); default the mode of the recorded opt-N"
        ),
    )
    parser.set_defaults(func=run)


# -- argument checks ----------------------------------------------------------------------------


def _integer(field: str, text: Any, low: int, high: int | None = None) -> int:
    """``text`` as an int within [low, high]; UsageError naming field, value and limit."""
    limit = f">= {low}" if high is None else f"{low} <= {field.split()[0]} <= {high}"
    try:
        value = int(str(text), 10)
    except ValueError:
        raise UsageError(f"{field}: {text!r} is not an integer (expected {limit})") from None
    if value < low or (high is not None and value > high):
        raise UsageError(f"{field}: {value} is out of range (expected {limit})")
    return value


def _parse(args: argparse.Namespace) -> tuple[int, int | None, int, OptimisationSettings | None]:
    n = _integer("N", args.n, MIN_SENSORS, MAX_ENUMERATED_SENSORS)
    f: int | None = None
    if args.require_isolable is not None:
        try:
            f = int(str(args.require_isolable), 10)
        except ValueError:
            raise UsageError(
                f"--require-isolable: {args.require_isolable!r} is not an integer "
                f"(expected 0 <= F <= {isolation_target(n)} for N = {n})"
            ) from None
        try:
            check_require_isolable(n, f)
        except ValueError as error:
            raise UsageError(str(error).replace("require_isolable", "--require-isolable")) from None
    top = DEFAULT_TOP if args.top is None else _integer("--top", args.top, 0)
    if args.no_optimise:
        for name in ("starts", "seed", "mode"):
            if getattr(args, name) is not None:
                raise UsageError(
                    f"--{name}: {getattr(args, name)!r} has no effect with --no-optimise"
                )
        return n, f, top, None
    defaults = OptimisationSettings()
    starts = defaults.starts if args.starts is None else _integer("--starts", args.starts, 1, 1000)
    seed = defaults.seed if args.seed is None else _integer("--seed", args.seed, 0)
    mode = None
    if args.mode is not None:
        if args.mode not in AXIS_MODES:
            raise UsageError(f"--mode: {args.mode!r} is not one of {', '.join(AXIS_MODES)}")
        # the recorded opt-N's own mode is the default: spelling it out changes nothing
        mode = None if args.mode == default_mode(n) else str(args.mode)
    # requirement (c) applies to the optimised layout too when it asks for more than the default
    isolate = f if f is not None and f > default_isolation(n) else None
    return n, f, top, OptimisationSettings(starts=starts, seed=seed, isolate=isolate, mode=mode)


# -- the report -------------------------------------------------------------------------------


def _fmt_sizes(sizes: tuple[int, ...]) -> str:
    """Relation supports as counts: ``3x2 6x3`` (three of two sensors, six of three)."""
    out = []
    for size in sorted(set(sizes)):
        out.append(f"{sizes.count(size)}x{size}")
    return " ".join(out)


def _redundancy(variant: Variant) -> str:
    used = len(variant.used)
    if used == variant.n:
        return "functional"
    return "mixed"


def _figures_json(f: VariantFigures) -> dict[str, Any]:
    return {
        "bases": f.bases,
        "detectable_faults": f.detectable_faults,
        "isolable_faults": f.isolable_faults,
        "scale_factor_isolable_faults": f.scale_factor_isolable_faults,
        "table_isolable_faults": f.table_isolable_faults,
        "fault_tolerance": {
            "additive": f.fault_tolerance,
            "scale_factor": f.scale_factor_tolerance,
        },
        "precision_index": f.precision_index,
        "min_isolation_angle_deg": f.min_isolation_angle_deg,
        "relation_sizes": list(f.relation_sizes),
    }


def _variant_json(r: RankedVariant) -> dict[str, Any]:
    v = r.variant
    return {
        "rank": r.rank,
        "allocation": v.allocation,
        "labels": v.labels,
        "counts": {d: c for d, c in zip(v.directions, v.counts, strict=True) if c},
        "class_size": r.class_size,
        "preset": r.preset,
        "directions": len(v.used),
        "redundancy": _redundancy(v),
        "sources": v.sources,
        **_figures_json(r.figures),
    }


def _document_choice(report: MorphologicalAnalysis) -> dict[str, Any] | None:
    """Where the document's layout for N (seed-N) stands in the enumeration."""
    name = f"seed-{report.n}"
    if name not in SEED_LAYOUTS:
        return None
    labels = SEED_LAYOUTS[name]
    out: dict[str, Any] = {"preset": name, "labels": labels}
    bases = {lb.rstrip("'") for lb in labels}
    missing = sorted(bases - set(report.directions))
    if missing:
        out.update(
            enumerated=False,
            admissible=False,
            reason=f"uses {', '.join(missing)}, outside this catalogue (add --free-axes)",
        )
        return out
    variant = assess_allocation(labels, free_axes=True)
    ranked = report.find(labels)
    out.update(enumerated=True, admissible=ranked is not None)
    out["sources"] = variant.sources
    out["uncovered"] = list(variant.uncovered)
    if ranked is not None:
        out["rank"] = ranked.rank
        return out
    reasons = []
    short = [d for d, s in variant.sources.items() if s < REQUIRED_SOURCES]
    if short:
        reasons.append(f"(a) fails: fewer than {REQUIRED_SOURCES} sources for {', '.join(short)}")
    if variant.uncovered:
        reasons.append(f"(b) fails: no relation of <= 3 sensors for {', '.join(variant.uncovered)}")
    if not reasons and report.require_isolable is not None:
        reasons.append(f"(c) fails: isolates fewer than {report.require_isolable} additive faults")
    out["reason"] = "; ".join(reasons)
    return out


def _angles_deg(axis: np.ndarray) -> tuple[float, float]:
    """(azimuth, elevation) in degrees of a unit vector (fdir.geometry's convention)."""
    az = math.degrees(math.atan2(float(axis[1]), float(axis[0])))
    el = math.degrees(math.asin(max(-1.0, min(1.0, float(axis[2])))))
    return az, el


def _layout_json(figures: LayoutFigures, bound: float) -> dict[str, Any]:
    return {
        "isolation_target": figures.isolation_target,
        "min_isolation_angle_deg": figures.min_isolation_angle_deg,
        "min_subset_singular_value": figures.min_subset_singular_value,
        "min_parity_weight": figures.min_parity_weight,
        "precision_index": figures.precision_index,
        "precision_bound": bound,
        "precision_optimum_9_over_n": 9.0 / figures.n,
    }


def _reference(n: int, mode: str) -> tuple[str, OptimisationSettings]:
    """The recorded preset an optimiser run in ``mode`` is compared with, and the settings
    that made it: ``opt-N`` (its own mode, default settings); for five sensors in primaries
    mode ``seed-5`` (x y z S4 S5, recorded as fdir.presets.SEED5_SKEW_AXES); otherwise
    ``opt-N`` again, as a comparison only (made in the other mode)."""
    if mode == default_mode(n):
        return f"opt-{n}", OptimisationSettings()
    if n == 5 and mode == MODE_PRIMARIES:
        return "seed-5", OptimisationSettings(mode=MODE_PRIMARIES)
    return f"opt-{n}", OptimisationSettings()


def _optimised(n: int, settings: OptimisationSettings) -> dict[str, Any]:
    result: OptimisedLayout = optimise_layout(n, settings)
    name, made_with = _reference(n, result.mode)
    unit = result.H if result.mode == MODE_FREE else result.H[3:]
    out: dict[str, Any] = {
        "preset": name if settings == made_with else None,
        "mode": result.mode,
        "default_mode": default_mode(n),
        "settings": {
            "starts": settings.starts,
            "seed": settings.seed,
            "margin": settings.margin,
            "precision_tolerance": settings.precision_tolerance,
            "isolate": result.figures.isolation_target,
        },
        "feasible_polished": result.feasible_starts,
        "free_axes": [[float(v) for v in row] for row in result.free_axes],
        "free_axes_angles_deg": [list(_angles_deg(row)) for row in unit],
        "figures": _layout_json(result.figures, result.precision_bound),
        "analysis": _figures_json(variant_figures(result.H)),
    }
    try:
        recorded = SensorArray.preset(name).H
    except UnknownPresetError:
        out["recorded"] = None
        return out
    rec = layout_figures(recorded, result.figures.isolation_target)
    ref_mode = made_with.mode or default_mode(n)
    ref_bound = precision_bound(n, ref_mode)
    got = result.figures
    reproduced = (
        abs(rec.min_isolation_angle_deg - got.min_isolation_angle_deg) <= REPRODUCTION_ANGLE_DEG
        and abs(rec.precision_index - got.precision_index) <= REPRODUCTION_PRECISION
        and abs(rec.min_subset_singular_value - got.min_subset_singular_value)
        <= REPRODUCTION_MARGIN
    )
    out["recorded"] = {
        "preset": name,
        "mode": ref_mode,
        "figures": _layout_json(rec, ref_bound),
        # the recorded preset comes from these settings; other settings are no check
        "default_settings": settings == made_with,
        "reproduced": reproduced,
        "tolerance": {
            "min_isolation_angle_deg": REPRODUCTION_ANGLE_DEG,
            "precision_index": REPRODUCTION_PRECISION,
            "min_subset_singular_value": REPRODUCTION_MARGIN,
        },
    }
    return out


def build_report(
    n: int, f: int | None, free_axes: bool, settings: OptimisationSettings | None
) -> tuple[MorphologicalAnalysis, dict[str, Any]]:
    """The synthesis for N as (the enumeration, a JSON-ready object)."""
    report = enumerate_variants(n, require_isolable=f, free_axes=free_axes)
    obj: dict[str, Any] = {
        "n": n,
        "catalogue": list(report.directions),
        "requirements": {
            "a": (
                f"every measuring direction has >= {REQUIRED_SOURCES} independent sources "
                "(pairwise disjoint sensor sets whose axes span a space containing it)"
            ),
            "b": "every sensor is in a minimal relation of <= 3 sensors (eq. 1 or eq. 2 form)",
            "c": None if f is None else f"additive isolable faults >= {f}",
        },
        "counts": {
            "allocations": report.allocations,
            "classes": report.classes,
            "passed_a": report.passed_sources,
            "passed_b": report.passed_relations,
            "passed_a_and_b": report.passed_both,
            "admissible": report.passed_all,
        },
        "admissible": [_variant_json(r) for r in report.admissible],
        "document_choice": _document_choice(report),
        "optimised": None if settings is None else _optimised(n, settings),
    }
    return report, obj


def _print_text(report: MorphologicalAnalysis, obj: dict[str, Any], top: int) -> None:
    n = report.n
    c = obj["counts"]
    print(f"Morphological analysis, N = {n}, catalogue {', '.join(report.directions)}")
    print(
        f"  enumerated: {c['allocations']} allocations (x, y, z each used, >= 1 skew axis), "
        f"{c['classes']} classes up to relabelling x, y, z"
    )
    lines = [
        (f"(a) >= {REQUIRED_SOURCES} independent sources per direction", c["passed_a"]),
        ("(b) every sensor in a relation of <= 3 sensors", c["passed_b"]),
        ("(a) and (b)", c["passed_a_and_b"]),
    ]
    if report.require_isolable is not None:
        lines.append(
            (f"(c) additive isolable faults >= {report.require_isolable}", c["admissible"])
        )
    for text, count in lines:
        print(f"  {text + ':':<52} {count:>4} classes")
    print(f"  admissible: {c['admissible']} of {c['classes']} classes")
    rows = report.admissible if top == 0 else report.admissible[:top]
    if rows:
        shown = "all" if len(rows) == len(report.admissible) else f"top {len(rows)}"
        print(f"\nAdmissible variants, best first ({shown} of {len(report.admissible)}):")
        header = (
            f"{'rank':>4}  {'allocation':<24} {'dir':>3} {'bases':>5} {'iso':>3} {'sf':>3} "
            f"{'tab':>3} {'k':>5} {'k_sf':>5} {'prec':>7} {'angle':>6}  "
            f"{'relations':<16} preset"
        )
        print(header)
        for r in rows:
            f = r.figures
            print(
                f"{r.rank:>4}  {r.variant.allocation:<24} {len(r.variant.used):>3} "
                f"{f.bases:>5} {f.isolable_faults:>3} {f.scale_factor_isolable_faults:>3} "
                f"{f.table_isolable_faults:>3} {f.fault_tolerance:>5.3f} "
                f"{f.scale_factor_tolerance:>5.3f} {f.precision_index:>7.4f} "
                f"{f.min_isolation_angle_deg:>6.2f}  {_fmt_sizes(f.relation_sizes):<16} "
                f"{r.preset or ''}"
            )
        print(
            "  dir: measuring directions; iso / sf / tab: isolable faults, additive / "
            "scale-factor / diagnosis table;\n"
            "  k = iso/n, k_sf = sf/n; prec = trace((H^T H)^-1); angle = min isolation angle "
            "(deg);\n  relations: count x support of the relations chosen for the table"
        )
    doc = obj["document_choice"]
    if doc is not None:
        layout = " ".join(doc["labels"])
        if doc.get("rank") is not None:
            verdict = f"admissible, rank {doc['rank']} of {len(report.admissible)}"
        else:
            verdict = f"not admissible: {doc['reason']}"
        print(f"\nThe document's layout for N = {n} ({doc['preset']}: {layout}): {verdict}")
    opt = obj["optimised"]
    if opt is None:
        return
    s = opt["settings"]
    g = opt["figures"]
    a = opt["analysis"]
    if opt["mode"] == MODE_FREE:
        axes = f"all {n} axes free, A1 on +x and A2 in the xy plane"
    else:
        axes = f"x, y, z kept + {n - 3} free axis(es)"
    mode_note = (
        f"the mode of the recorded opt-{n}"
        if opt["mode"] == opt["default_mode"]
        else f"the recorded opt-{n} uses mode {opt['default_mode']}"
    )
    title = "Optimised layout" + (f" {opt['preset']}" if opt["preset"] else "")
    if opt["preset"] == "seed-5":
        title += " (its S4, S5 are A1, A2)"
    print(
        f"\n{title}, mode {opt['mode']} ({mode_note}): {axes}\n"
        f"  (SLSQP, {s['starts']} starts, seed {s['seed']}; isolate {s['isolate']} additive "
        f"fault(s) with subset margin {s['margin']}, precision within "
        f"{s['precision_tolerance']:.0%} of its bound)"
    )
    for i, (axis, (az, el)) in enumerate(
        zip(opt["free_axes"], opt["free_axes_angles_deg"], strict=True)
    ):
        print(
            f"  A{i + 1}  ({axis[0]: .6f}, {axis[1]: .6f}, {axis[2]: .6f})  "
            f"azimuth {az:8.3f} deg  elevation {el:8.3f} deg"
        )
    print(
        f"  isolable faults: additive {a['isolable_faults']}, scale-factor "
        f"{a['scale_factor_isolable_faults']}, table {a['table_isolable_faults']}; "
        f"detectable (additive) {a['detectable_faults']}; bases {a['bases']}"
    )
    if g["isolation_target"] > 0:
        margin = (
            f"smallest singular value of the {n - 2 * g['isolation_target']}-sensor subsets "
            f"{g['min_subset_singular_value']:.4f}"
        )
    else:
        margin = (
            f"no isolation possible; smallest parity weight min w_jj {g['min_parity_weight']:.4f}"
        )
    print(
        f"  min isolation angle {g['min_isolation_angle_deg']:.3f} deg; precision index "
        f"{g['precision_index']:.4f} (bound {g['precision_bound']:.4f}, 9/n "
        f"{g['precision_optimum_9_over_n']:.4f}); {margin}"
    )
    rec = opt["recorded"]
    if rec is None:
        print(f"  preset opt-{n}: not recorded")
        return
    rf = rec["figures"]
    if rec["default_settings"]:
        verdict = "reproduced" if rec["reproduced"] else "NOT reproduced"
    elif rec["mode"] != opt["mode"]:  # a layout of the other mode: a comparison, no check
        verdict = f"for comparison (recorded in mode {rec['mode']})"
    else:  # the preset was made with the default settings: nothing to reproduce
        verdict = "agrees" if rec["reproduced"] else "differs (non-default settings)"
    print(
        f"  recorded preset {rec['preset']}: angle {rf['min_isolation_angle_deg']:.3f} deg, "
        f"precision {rf['precision_index']:.4f}, subset margin "
        f"{rf['min_subset_singular_value']:.4f}: {verdict} (tolerance "
        f"{REPRODUCTION_ANGLE_DEG} deg, {REPRODUCTION_PRECISION:g}, {REPRODUCTION_MARGIN:g})"
    )


def run(args: argparse.Namespace) -> int:
    n, f, top, settings = _parse(args)
    report, obj = build_report(n, f, bool(args.free_axes), settings)
    if args.json:
        if args.top is not None and top:  # JSON lists every admissible variant by default
            obj["admissible"] = obj["admissible"][:top]
        print(json.dumps(obj, indent=2))
    else:
        _print_text(report, obj, top)
    return 0
