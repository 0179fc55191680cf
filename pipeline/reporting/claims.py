"""The paper's conclusions as checkable claims, and their verdicts on this data.

Each `Claim` names a contrast (or an interaction) of pipeline.kpi's summary, the KPIs it is
about and the direction the paper found; `check_claims` gives every claim per-KPI numbers, the
paper's own figure and a verdict from the paired bootstrap interval. Data only: the findings
report (pipeline.reporting.findings) writes them as markdown.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from pipeline.kpi import KPIS, KpiSummary
from pipeline.reporting.paper import paper_pct


@dataclass(frozen=True)
class Claim:
    """A conclusion of the paper, checked on a contrast (or interaction) of pipeline.kpi.

    direction: "better" (candidate lower), "worse" (candidate higher), "close" (|relative
    difference| within CLOSE_PCT) for contrasts; "positive" (the first contrast improves more)
    for interactions.
    """

    text: str
    source: str  # contrast or interaction name
    kpis: tuple[str, ...]
    direction: str
    interaction: bool = False


CLOSE_PCT = 5.0

CLAIMS = (
    Claim("UKF outperforms EKF on all four KPIs", "ukf vs ekf", KPIS, "better"),
    Claim(
        "EKF with tyre forces comes very close to the UKF", "ekf_tyre vs ukf", ("rmse",), "close"
    ),
    Claim(
        "UKF Tyre outperforms every other model-based estimator on all four KPIs",
        "ukf_tyre vs other model-based",
        KPIS,
        "better",
    ),
    Claim("Tyre forces improve the EKF", "ekf_tyre vs ekf", KPIS, "better"),
    Claim("Tyre forces improve the UKF", "ukf_tyre vs ukf", KPIS, "better"),
    Claim(
        "Tyre forces help the UKF less than the EKF (relative improvement, EKF minus UKF)",
        "tyre benefit: ekf minus ukf",
        KPIS,
        "positive",
        interaction=True,
    ),
    Claim(
        "IMU only: the FFNN has the lower overall error than the RNN",
        "rnn vs ffnn",
        ("rmse", "me"),
        "worse",
    ),
    Claim(
        "IMU only: the RNN is better than the FFNN in the non-linear range",
        "rnn vs ffnn",
        ("rmse_nl", "me_nl"),
        "better",
    ),
    Claim("Tyre forces improve the FFNN", "ffnn_tyre vs ffnn", KPIS, "better"),
    Claim("Tyre forces improve the RNN", "rnn_tyre vs rnn", KPIS, "better"),
    Claim(
        "With tyre forces the FFNN beats the RNN",
        "rnn_tyre vs ffnn_tyre",
        ("rmse", "rmse_nl", "me_nl"),
        "worse",
    ),
    Claim(
        "IMU only: data-driven has the lower RMSE than model-based",
        "data-driven vs model-based (IMU)",
        ("rmse",),
        "better",
    ),
    Claim(
        "IMU only: model-based is better in the non-linear range and on maximum errors",
        "data-driven vs model-based (IMU)",
        ("rmse_nl", "me", "me_nl"),
        "worse",
    ),
    Claim(
        "With tyre forces, data-driven outperforms model-based on all four KPIs",
        "data-driven vs model-based (tyre)",
        KPIS,
        "better",
    ),
    Claim(
        "Tyre forces help data-driven more than model-based (relative improvement of the best "
        "of each, data-driven minus model-based)",
        "tyre benefit: data-driven minus model-based",
        KPIS,
        "positive",
        interaction=True,
    ),
)


# beyond the paper: the goal of the hybrid estimators (pipeline/estimators/hybrids.py)
HYBRID_CLAIMS = (
    Claim(
        "Hybrid beats every other estimator on all four KPIs",
        "hybrid vs all others",
        KPIS,
        "better",
    ),
    Claim(
        "Hybrid Tyre beats every other estimator on all four KPIs",
        "hybrid_tyre vs all others",
        KPIS,
        "better",
    ),
    Claim("Hybrid beats the model-based estimators (IMU)", "hybrid vs model-based", KPIS, "better"),
    Claim("Hybrid beats the data-driven estimators (IMU)", "hybrid vs data-driven", KPIS, "better"),
    Claim(
        "Hybrid Tyre beats the model-based estimators with tyre forces",
        "hybrid_tyre vs model-based",
        KPIS,
        "better",
    ),
    Claim(
        "Hybrid Tyre beats the data-driven estimators with tyre forces",
        "hybrid_tyre vs data-driven",
        KPIS,
        "better",
    ),
)


# the verdict words: an interval over manoeuvres decides, the point estimate alone never does
HOLDS = "holds"
REVERSED = "reversed"
EQUIVALENT = "equivalent"
NOT_DECIDED = "not decided"
TOO_FEW = "too few test manoeuvres"
VERDICTS = (HOLDS, REVERSED, EQUIVALENT, NOT_DECIDED, TOO_FEW)


PAPER_LEANS = ("the paper's direction", "against the paper")


def verdict(
    claim: Claim,
    interval: Mapping[str, float],
    margin_pct: float = CLOSE_PCT,
    leans: tuple[str, str] = PAPER_LEANS,
) -> str:
    """One of VERDICTS for one KPI, from the paired bootstrap interval of the improvement.

    Contrasts and interactions: "equivalent" when the whole interval lies within +-margin_pct
    (a difference too small to matter, significant or not); else "holds" / "reversed" when it
    excludes zero in / against the paper's direction; else "not decided", with the direction
    the point estimate leans to, in the words of `leans` (toward the claim, against it). A
    "close" claim holds when the interval lies within the margin and is reversed when it lies
    wholly outside it."""
    value, lo, hi = interval["value"], interval["lo"], interval["hi"]
    if not (math.isfinite(value) and math.isfinite(lo) and math.isfinite(hi)):
        return f"{NOT_DECIDED} (not measurable)"
    within = -margin_pct <= lo and hi <= margin_pct
    if claim.direction == "close":
        if within:
            return HOLDS
        if lo > margin_pct or hi < -margin_pct:
            return REVERSED
        lean = "within" if abs(value) <= margin_pct else "outside"
        return f"{NOT_DECIDED} (point estimate {lean} +-{margin_pct:g} %)"
    if within:
        return EQUIVALENT
    # on improvement_pct (contrasts) or its difference (interactions): > 0 is "candidate better"
    sign = -1.0 if claim.direction == "worse" else 1.0
    value, lo, hi = sign * value, *sorted((sign * lo, sign * hi))
    if lo > 0:
        return HOLDS
    if hi < 0:
        return REVERSED
    return f"{NOT_DECIDED} (leans {leans[0] if value > 0 else leans[1]})"


def _word(v: str) -> str:
    return NOT_DECIDED if v.startswith(NOT_DECIDED) else v


def _overall(verdicts: Sequence[str], kpis: Sequence[str] = ()) -> str:
    """One verdict word when every KPI has it; else each word with the KPIs it holds for."""
    if not verdicts:
        return "not evaluated"
    words = [_word(v) for v in verdicts]
    if len(set(words)) == 1:
        return words[0]
    by_word: dict[str, list[str]] = {}
    for i, w in enumerate(words):
        by_word.setdefault(w, []).append(kpis[i] if i < len(kpis) else str(i))
    return "; ".join(f"{w} on {', '.join(by_word[w])}" for w in VERDICTS if w in by_word)


def _not_run(claim: Claim, skipped: Mapping[str, str]) -> dict[str, object]:
    """A claim whose estimators did not all run: "not applicable" when every reason given is
    that (a tyre variant on data without wheel forces), else "not evaluated"."""
    reasons = sorted(set(skipped.values()))
    applicable = not reasons or not all(r.startswith("not applicable") for r in reasons)
    return {
        "claim": claim.text,
        "source": claim.source,
        "overall": "not evaluated" if applicable else "not applicable",
        "reasons": reasons,
    }


def check_claims(
    summary: KpiSummary,
    aggregate: str = "mean",
    claims: Sequence[Claim] = CLAIMS,
    min_manoeuvres: int = 0,
    skipped: Mapping[str, str] | None = None,
    margin_pct: float = CLOSE_PCT,
) -> list[dict[str, object]]:
    """Each claim with per-KPI numbers, the paper's own figure, and a verdict. Below
    `min_manoeuvres` test manoeuvres the bootstrap interval means little: the numbers stay,
    the verdict is TOO_FEW. `margin_pct` is the equivalence margin (evaluate.equivalence_pct)."""
    too_few = len(summary.manoeuvres) < min_manoeuvres
    out = []
    for claim in claims:
        table = summary.interactions if claim.interaction else summary.contrasts
        if claim.source not in table:
            out.append(_not_run(claim, skipped or {}))
            continue
        entry = table[claim.source]
        rows = []
        for kpi in claim.kpis:
            if claim.interaction:
                interval = entry[aggregate][kpi]
                first = summary.contrasts[entry["first"]][aggregate][kpi]
                second = summary.contrasts[entry["second"]][aggregate][kpi]
                paper = _paper_interaction(summary, entry["first"], entry["second"], kpi)
                detail = {
                    "first_pct": first["improvement_pct"]["value"],
                    "second_pct": second["improvement_pct"]["value"],
                }
            else:
                numbers = entry[aggregate][kpi]
                interval = numbers["improvement_pct"]
                paper = paper_pct(entry["candidate_group"], entry["baseline_group"], kpi)
                detail = {
                    "candidate": numbers["candidate"],
                    "baseline": numbers["baseline"],
                    "candidate_value": numbers["candidate_value"],
                    "baseline_value": numbers["baseline_value"],
                    "diff": numbers["diff"],
                }
            rows.append(
                {
                    "kpi": kpi,
                    "pct": interval,
                    "paper_pct": paper,
                    "verdict": TOO_FEW if too_few else verdict(claim, interval, margin_pct),
                    **detail,
                }
            )
        out.append(
            {
                "claim": claim.text,
                "source": claim.source,
                "direction": claim.direction,
                "kpis": rows,
                "overall": _overall([r["verdict"] for r in rows], claim.kpis),
            }
        )
    return out


def _paper_interaction(summary: KpiSummary, first: str, second: str, kpi: str) -> float | None:
    a = summary.contrasts[first]
    b = summary.contrasts[second]
    pa = paper_pct(a["candidate_group"], a["baseline_group"], kpi)
    pb = paper_pct(b["candidate_group"], b["baseline_group"], kpi)
    return None if pa is None or pb is None else pa - pb
