"""``accelgw analyze [LAYOUT ...] [--json]``: the structural analysis of sensor layouts.

A LAYOUT is a preset name (``accelgw analyze seed-9``) or a JSON layout file::

    {"name": "my-rig", "labels": ["a", "b", "c", "d"],
     "vectors": [[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1]]}

with ``angles`` (azimuth, elevation in degrees) instead of ``vectors`` if preferred, and an
optional ``scale_factors`` list (read and checked by `gateway.layout_file`). Without LAYOUT
every preset is analysed; presets whose axes are not recorded yet are skipped with a note on
stderr.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import textwrap
from collections.abc import Sequence
from typing import Any

from fdir import analysis
from fdir.analysis import LayoutAnalysis, analyze
from fdir.claims import (
    AGREE,
    DISAGREE,
    MODEL_ADDITIVE,
    MODEL_GEOMETRY,
    MODEL_SCALE,
    MODEL_TABLE,
    MODELS,
    Claim,
    evaluate_claims,
    k_range_claims,
)
from fdir.errors import UnknownPresetError
from fdir.geometry import SensorArray
from fdir.presets import PRESET_NAMES
from gateway.layout_file import load_layout
from gateway.terminal import printable

logger = logging.getLogger(__name__)

#: Keys of one layout in ``--json``: the analysis (fdir.analysis.to_json), then the claims.
JSON_KEYS: tuple[str, ...] = (*analysis.JSON_KEYS, "claims")


def register(sub: Any) -> None:
    parser: argparse.ArgumentParser = sub.add_parser(
        "analyze",
        help="structural analysis of sensor layouts (presets or JSON layout files)",
        description=(
            "Structural analysis of sensor layouts: the document's Table 3 columns, then the "
            "fault counts under the additive and scale-factor models, precision, isolation "
            "angle, minimum detectable bias, and the document's claims beside them."
        ),
    )
    parser.add_argument(
        "layouts",
        nargs="*",
        metavar="LAYOUT",
        help=f"a preset ({', '.join(PRESET_NAMES)}) or a JSON layout file; default: every preset",
    )
    parser.add_argument("--json", action="store_true", help="print a JSON list of objects")
    parser.add_argument(
        "--relations",
        action="store_true",
        help="also list the relations chosen for each layout's diagnosis table",
    )
    parser.set_defaults(func=run)


# -- loading layouts ---------------------------------------------------------------------------


def _default_layouts(command: str) -> list[SensorArray]:
    out = []
    for name in PRESET_NAMES:
        try:
            out.append(SensorArray.preset(name))
        except UnknownPresetError as error:
            print(f"accelgw {command}: note: skipping {name}: {error}", file=sys.stderr)
    return out


# -- the readable report -----------------------------------------------------------------------


def _num(value: float | None, fmt: str) -> str:
    return "-" if value is None else format(value, fmt)


TABLE_HEADER = (
    f"{'layout':<14}{'n':>3}  {'redundancy':<11}{'spare':>5}{'dirs':>5}  |"
    f"{'bases':>6}{'det':>5}{'iso':>5}{'table':>6}{'sf-det':>7}{'sf-iso':>7}"
    f"{'k-add':>7}{'k-sf':>6}{'PI':>7}{'angle':>7}   {'MDB 1e-3':>8}{'1e-5':>6}{'1e-7':>6}"
)


def table_row(a: LayoutAnalysis) -> str:
    """One line of the readable table (columns of TABLE_HEADER)."""
    mdb = a.mdb_sigma
    sf_det = f"{a.scale_factor_detectable_faults}{'*' if a.common_mode_only else ' '}"
    sf_iso = f"{a.scale_factor_isolable_faults}{'*' if a.common_mode_only else ' '}"
    return (
        f"{printable(a.name):<14}{a.n:>3}  {a.redundancy:<11}{a.spare:>5}{a.directions:>5}  |"
        f"{a.bases:>6}{a.detectable_faults:>5}{a.isolable_faults:>5}{a.table_isolable_faults:>6}"
        f"{sf_det:>7}{sf_iso:>7}"
        f"{a.fault_tolerance['additive']:>7.2f}{a.fault_tolerance['scale_factor']:>6.2f}"
        f"{a.precision_index:>7.3f}{a.min_isolation_angle_deg:>7.1f}   "
        f"{_num(mdb['1e-3'], '.1f'):>8}{_num(mdb['1e-5'], '.1f'):>6}{_num(mdb['1e-7'], '.1f'):>6}"
    )


LEGEND = """\
Columns: n, redundancy, spare (m = n - 3) and dirs (measuring directions) are the document's
Table 3. bases: independent sensor triples. det / iso: additive faults (any magnitude) that are
detectable / isolable (every n - f, resp. n - 2f, sensors span 3-D). table: faults the binary
diagnosis table of all minimal relations isolates (generic magnitudes: no two faults cancel in
one relation). sf-det / sf-iso: scale-factor faults under 3-D
excitation (no D H = H M ambiguity on f, resp. 2f, sensors); * = limited only by the common
drift of all n sensors, which no relation can observe. k-add / k-sf: fault-tolerance
coefficient k = iso / n and sf-iso / n. PI: precision index trace((H^T H)^-1), optimum 9/n.
angle: smallest isolation angle between fault directions (deg). MDB: minimum detectable bias
in noise sigmas at P_FA 1e-3 / 1e-5 / 1e-7 per sample, P_MD 1e-3."""


def _claim_value(v: int | float | str) -> str:
    return f"{v:.2f}" if isinstance(v, float) else str(v)


CLAIM_MODELS: tuple[str, ...] = (MODEL_ADDITIVE, MODEL_TABLE, MODEL_SCALE)


def render_claims(title: str, claims: Sequence[Claim]) -> list[str]:
    """Claims as a matrix: one row per statement, one column per fault model."""
    if not claims:
        return [f"{title}: the document makes no claim for this size"]
    lw, dw, cw = 58, 14, 22
    lines = [f"{title:<{lw}}{'document':>{dw}}  " + "".join(f"{m:<{cw}}" for m in CLAIM_MODELS)]
    table3 = [c for c in claims if c.model == MODEL_GEOMETRY]
    if table3:
        doc = " / ".join(_claim_value(c.document) for c in table3)
        got = " / ".join(_claim_value(c.computed) for c in table3)
        verdict = AGREE if all(c.verdict == AGREE for c in table3) else DISAGREE
        lines.append(
            f"  table 3 (redundancy / m / directions): document {doc}, computed {got}: "
            f"{verdict} ({MODEL_GEOMETRY})"
        )
    rows: dict[tuple[str, str], dict[str, Claim]] = {}
    for c in claims:
        if c.model != MODEL_GEOMETRY:
            rows.setdefault((c.topic, c.statement), {})[c.model] = c
    for (topic, statement), by_model in rows.items():
        first = next(iter(by_model.values()))
        cells = "".join(
            f"{_claim_value(by_model[m].computed) + ' ' + by_model[m].verdict:<{cw}}"
            if m in by_model
            else f"{'-':<{cw}}"
            for m in CLAIM_MODELS
        )
        label = f"{topic}: {statement}"
        lines.append(f"  {label:<{lw - 2}}{_claim_value(first.document):>{dw}}  {cells}")
    return [line.rstrip() for line in lines]


def render(analyses: Sequence[LayoutAnalysis], show_relations: bool = False) -> str:
    """The readable report: the table, ambiguity sets, optional relations, the claims."""
    lines = [
        "Structural analysis (docs/analysis.md); left of | the document's Table 3 columns, "
        "right ours",
        "",
        TABLE_HEADER,
        "-" * len(TABLE_HEADER),
        *(table_row(a) for a in analyses),
        "",
        LEGEND,
        "",
        "Smallest scale-factor ambiguity (a sensor set U with D H = H M, D on U):",
    ]
    for a in analyses:
        if a.common_mode_only:
            text = f"whole array only: the drift common to all {a.n} sensors (unobservable)"
        else:
            text = " ".join(printable(a.array.labels[i]) for i in a.scale_factor_ambiguity)
        lines.append(f"  {printable(a.name):<14}{text}")
    if show_relations:
        lines += ["", "Relations chosen for the diagnosis table (r = c . m, noise gain |c|):"]
        for a in analyses:
            lines.append(f"  {printable(a.name)}")
            if a.relations is None:
                lines.append("    (no parity space)")
                continue
            labels = [printable(label) for label in a.array.labels]
            for rel in a.relations.relations:
                text = rel.describe(labels)
                lines.append(f"    {rel.kind:<10}{text:<46}|c| = {rel.noise_gain:.3f}")
    lines += ["", "The document's claims beside the computed values (verdict per fault model):"]
    for a in analyses:
        title = f"{printable(a.name)} (n = {a.n})"
        lines += ["", *render_claims(title, evaluate_claims(a))]
    ranges = k_range_claims(analyses)
    if ranges:
        lines += ["", *render_claims("k ranges over the document's layouts", ranges)]
    lines += ["", "Fault models:"]
    for name, text in MODELS.items():
        lines += textwrap.wrap(
            f"{name}: {text}", width=100, initial_indent="  ", subsequent_indent="    "
        )
    return "\n".join(lines)


def layout_json(a: LayoutAnalysis) -> dict[str, Any]:
    """One layout of ``--json``: the analysis with the document's claims joined (JSON_KEYS)."""
    claims = [c.to_json() for c in evaluate_claims(a)]
    return {**analysis.to_json(a), "claims": claims}


def run(args: argparse.Namespace) -> int:
    command = getattr(args, "command", None) or "analyze"
    specs: list[str] = list(getattr(args, "layouts", []) or [])
    arrays = [load_layout(s) for s in specs] if specs else _default_layouts(command)
    analyses = [analyze(a) for a in arrays]
    if getattr(args, "json", False):
        print(json.dumps([layout_json(a) for a in analyses], indent=2))
    else:
        print(render(analyses, show_relations=bool(getattr(args, "relations", False))))
    return 0
