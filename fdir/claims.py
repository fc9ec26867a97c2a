"""The document's claims, set beside the computed values of a structural analysis.

The dissertation summary (see MISSION.md) states, for its own layouts:

- Table 3: n, the kind of redundancy, the spare sensors m = n - 3 and the measuring directions;
- diagnosis (4): any two failures identified in modules of 9, 8, 7 sensors, one in 6, 5, 4
  (and, for the classical structural nine, one failure);
- self-calibration (6): any single or double failures restored for 9, 8, 7 sensors,
  successive single failures for 6, 5, 4;
- the fault-tolerance coefficient k = tolerated failures / sensors, from 0.11 to 0.25 for one
  failure and from 0.22 to 0.29 for two.

Each claim is checked under each fault model it can be read in (MODELS); the verdict is
"agree" when the computed value reaches the document's. The claims sit above the analysis:
this module reads a `fdir.analysis.LayoutAnalysis`, and the analysis knows nothing of them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from fdir.analysis import LayoutAnalysis
from fdir.presets import SEED_LAYOUTS

MODEL_GEOMETRY = "geometry"
MODEL_ADDITIVE = "additive"
MODEL_TABLE = "table"
MODEL_SCALE = "scale-factor"

#: What each fault model assumes (printed under the claims and in docs/analysis.md).
MODELS: dict[str, str] = {
    MODEL_GEOMETRY: "counting axes and directions",
    MODEL_ADDITIVE: (
        "bias faults of any size and sign (parity space); f faults isolable iff every "
        "n - 2f sensors span 3-D"
    ),
    MODEL_TABLE: (
        "bias faults of generic size that violate every relation they enter (no cancellation "
        "of two faults inside one relation): the document's binary diagnosis table"
    ),
    MODEL_SCALE: (
        "scale-factor faults under specific force that spans 3-D over the window; f isolable "
        "iff no D H = H M ambiguity on any 2f sensors"
    ),
}

#: The document's Table 3: n -> (redundancy, spare sensors m, measuring directions).
DOCUMENT_TABLE3: dict[int, tuple[str, int, int]] = {
    9: ("mixed", 6, 6),
    8: ("mixed", 5, 4),
    7: ("functional", 4, 7),
    6: ("functional", 3, 6),
    5: ("functional", 2, 5),
    4: ("functional", 1, 4),
}

#: The document's k ranges: tolerated failures -> (smallest k, largest k, as printed).
DOCUMENT_K_RANGES: dict[int, tuple[float, float, str]] = {
    1: (1 / 9, 1 / 4, "0.11 to 0.25"),
    2: (2 / 9, 2 / 7, "0.22 to 0.29"),
}

#: The layouts the document itself rates (its Table 3 and the structural baseline).
DOCUMENT_LAYOUTS: tuple[str, ...] = (*SEED_LAYOUTS,)

AGREE = "agree"
DISAGREE = "disagree"


@dataclass(frozen=True)
class Claim:
    """One claim of the document with the computed value under one fault model.

    Attributes
    ----------
    topic : str
        "table 3", "diagnosis", "self-calibration", "fault tolerance" or "k range".
    statement : str
        The document's statement, in short.
    model : str
        The fault model the computed value holds under (a key of MODELS).
    document, computed : int, float or str
    verdict : str
        "agree" or "disagree".
    """

    topic: str
    statement: str
    model: str
    document: int | float | str
    computed: int | float | str
    verdict: str

    def to_json(self) -> dict[str, Any]:
        return {
            "topic": self.topic,
            "statement": self.statement,
            "model": self.model,
            "document": self.document,
            "computed": self.computed,
            "verdict": self.verdict,
        }


def claimed_failures(name: str, n: int) -> int | None:
    """Failures the document says an n-sensor module identifies (None: no claim)."""
    if name == "structural-9":
        return 1
    if 7 <= n <= 9:
        return 2
    if 4 <= n <= 6:
        return 1
    return None


def _verdict(ok: bool) -> str:
    return AGREE if ok else DISAGREE


def _isolable_by_model(a: LayoutAnalysis) -> dict[str, int]:
    return {
        MODEL_ADDITIVE: a.isolable_faults,
        MODEL_TABLE: a.table_isolable_faults,
        MODEL_SCALE: a.scale_factor_isolable_faults,
    }


def evaluate_claims(a: LayoutAnalysis) -> list[Claim]:
    """The document's claims for a layout of a's size, each beside the computed value."""
    out: list[Claim] = []
    n = a.n
    if a.name in SEED_LAYOUTS and a.name != "structural-9" and n in DOCUMENT_TABLE3:
        red, spare, dirs = DOCUMENT_TABLE3[n]
        for what, doc, got in (
            ("redundancy", red, a.redundancy),
            ("spare sensors m", spare, a.spare),
            ("measuring directions", dirs, a.directions),
        ):
            out.append(Claim("table 3", what, MODEL_GEOMETRY, doc, got, _verdict(doc == got)))
    c = claimed_failures(a.name, n)
    if c is None:
        return out
    by_model = _isolable_by_model(a)
    for model, got in by_model.items():
        out.append(
            Claim(
                "diagnosis",
                f"identifies any {c} failure{'s' if c > 1 else ''}",
                model,
                c,
                got,
                _verdict(got >= c),
            )
        )
    if a.name != "structural-9":
        statement = (
            "restores any single or double failure"
            if c == 2
            else "restores successive single failures"
        )
        for model, got in by_model.items():
            # isolate the failures, and the healthy rest must still span 3-D to give u = h.a_G
            restorable = min(got, a.detectable_faults)
            out.append(
                Claim(
                    "self-calibration", statement, model, c, restorable, _verdict(restorable >= c)
                )
            )
    for model, got in by_model.items():
        doc_k = round(c / n, 2)
        got_k = round(got / n, 2)
        out.append(
            Claim(
                "fault tolerance",
                f"k = {c}/{n}",
                model,
                doc_k,
                got_k,
                _verdict(got_k >= doc_k),
            )
        )
    return out


def k_range_claims(analyses: Sequence[LayoutAnalysis]) -> list[Claim]:
    """The document's k ranges against the document's own layouts among ``analyses``.

    For f failures and a model, the computed range is that of f / n over the document's
    layouts that isolate at least f faults under the model; it agrees when it covers the
    document's range.
    """
    own = [a for a in analyses if a.name in DOCUMENT_LAYOUTS]
    out: list[Claim] = []
    if not own:
        return out
    for f, (lo, hi, text) in DOCUMENT_K_RANGES.items():
        for model in (MODEL_ADDITIVE, MODEL_TABLE, MODEL_SCALE):
            ks = [f / a.n for a in own if _isolable_by_model(a)[model] >= f]
            if ks:
                got_lo, got_hi = min(ks), max(ks)
                computed = f"{got_lo:.2f} to {got_hi:.2f}"
                ok = round(got_lo, 2) <= round(lo, 2) and round(got_hi, 2) >= round(hi, 2)
            else:
                computed, ok = "none", False
            statement = f"{f} failure{'s' if f > 1 else ''}"
            out.append(Claim("k range", statement, model, text, computed, _verdict(ok)))
    return out
