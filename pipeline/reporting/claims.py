"""The paper's conclusions as checkable claims, and their verdicts on this data.

Each `Claim` names a contrast (or an interaction) of pipeline.kpi's summary, the KPIs it is
about and the direction the paper found; `check_claims` gives every claim per-KPI numbers, the
paper's own figure, a verdict from the paired bootstrap interval with its p-value, and the
verdicts on each retrained seed; `family_wise` adjusts the verdicts of one report's claims
together (Holm). Data only: the findings report (pipeline.reporting.findings) writes them as
markdown; docs/evaluation.md says how to read them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from pipeline.estimators import catalogue
from pipeline.kpi import KpiSummary, bootstrap_p_values
from pipeline.metrics import KPIS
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
# a smoothing control's claim (pipeline.evidence): its direction is the hybrid's side
CONTROL_LEANS = ("towards the hybrid", "towards the control")
DECIDED = (HOLDS, REVERSED, EQUIVALENT)


def _lean(
    direction: str, value: float, margin_pct: float, leans: tuple[str, str] = PAPER_LEANS
) -> str:
    """The "not decided" of a claim in `direction` whose point estimate is `value`: where it
    leans (a "close" claim: whether it lies within the margin)."""
    if direction == "close":
        lean = "within" if abs(value) <= margin_pct else "outside"
        return f"{NOT_DECIDED} (point estimate {lean} +-{margin_pct:g} %)"
    sign = -1.0 if direction == "worse" else 1.0
    return f"{NOT_DECIDED} (leans {leans[0] if sign * value > 0 else leans[1]})"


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
        return _lean(claim.direction, value, margin_pct, leans)
    if within:
        return EQUIVALENT
    # on improvement_pct (contrasts) or its difference (interactions): > 0 is "candidate better"
    sign = -1.0 if claim.direction == "worse" else 1.0
    lo, hi = sorted((sign * lo, sign * hi))
    if lo > 0:
        return HOLDS
    if hi < 0:
        return REVERSED
    return _lean(claim.direction, value, margin_pct, leans)


def decision_p(direction: str, word: str, p_values: Mapping[str, float]) -> float:
    """The p-value of the conclusion a verdict draws (kpi.bootstrap_p_values, the duals of its
    interval): no difference rejected for holds / reversed of a directional claim, the
    equivalence test for "equivalent" and a "close" claim's holds, the test of lying beyond
    the margin for a "close" claim reversed. A claim not decided takes the smaller p of the
    conclusions open to it: it stays undecided whatever the adjustment, but counts in the
    family and its place in Holm's order."""
    if direction == "close":
        by_word = {HOLDS: "within", REVERSED: "outside"}
    else:
        by_word = {HOLDS: "zero", REVERSED: "zero", EQUIVALENT: "within"}
    word = _word(word)
    if word in by_word:
        return float(p_values[by_word[word]])
    if word == NOT_DECIDED:
        return float(min(p_values[k] for k in set(by_word.values())))
    return float("nan")


def _word(v: str) -> str:
    return NOT_DECIDED if v.startswith(NOT_DECIDED) else v


MIXED = "mixed"


def verdict_word(v: str) -> str:
    """The word of a KPI's verdict or a claim's overall one: one of VERDICTS, or MIXED for a
    claim whose KPIs have different words ("holds on rmse; not decided on me")."""
    v = _word(v)
    return MIXED if v not in VERDICTS and " on " in v else v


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


def _groups(summary: KpiSummary, claim: Claim) -> tuple[str, ...]:
    """Every estimator the claim's contrast (both contrasts of an interaction) compares."""
    if claim.interaction:
        entry = summary.interactions[claim.source]
        sources = [summary.contrasts[entry["first"]], summary.contrasts[entry["second"]]]
    else:
        sources = [summary.contrasts[claim.source]]
    names = [n for c in sources for n in (*c["candidate_group"], *c["baseline_group"])]
    return tuple(dict.fromkeys(names))


def _replicates(summary: KpiSummary, source: str, aggregate: str, kpi: str) -> np.ndarray:
    return summary.replicates.get((source, aggregate, kpi), np.array([]))


def check_claims(
    summary: KpiSummary,
    aggregate: str = "mean",
    claims: Sequence[Claim] = CLAIMS,
    min_manoeuvres: int = 0,
    skipped: Mapping[str, str] | None = None,
    margin_pct: float = CLOSE_PCT,
    per_seed: Sequence[KpiSummary] = (),
    leans: tuple[str, str] = PAPER_LEANS,
) -> list[dict[str, object]]:
    """Each claim with per-KPI numbers, the paper's own figure, a verdict and its p-value
    (`decision_p`). Below `min_manoeuvres` test manoeuvres the bootstrap interval means
    little: the numbers stay, the verdict is TOO_FEW. `margin_pct` is the equivalence margin
    (evaluate.equivalence_pct).

    `per_seed`: the same test set with every retrained network at its s-th seed (manoeuvre-only
    bootstraps, pipeline.kpi.at_seed), s = 0, 1, ...; a claim that compares an estimator with
    seeds (summary.seeds) then has each KPI's verdict on every seed (`seed_verdicts`) and the
    claim's on every seed (`seed_overall`). These are unadjusted verdicts: how often the
    claim holds seed by seed, beside the headline of the two-level interval. `leans` words a
    "not decided"'s lean (claims.verdict)."""
    too_few = len(summary.manoeuvres) < min_manoeuvres
    seeded_results = (
        [
            check_claims(s, aggregate, claims, min_manoeuvres, skipped, margin_pct, leans=leans)
            for s in per_seed
        ]
        if summary.seeds
        else []
    )
    out = []
    for i, claim in enumerate(claims):
        table = summary.interactions if claim.interaction else summary.contrasts
        if claim.source not in table:
            out.append(_not_run(claim, skipped or {}))
            continue
        entry = table[claim.source]
        estimators = _groups(summary, claim)
        seeded = [n for n in estimators if n in summary.seeds]
        on_seeds = [r[i] for r in seeded_results] if seeded else []
        rows = []
        for j, kpi in enumerate(claim.kpis):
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
            word = TOO_FEW if too_few else verdict(claim, interval, margin_pct, leans)
            p_values = bootstrap_p_values(
                _replicates(summary, claim.source, aggregate, kpi), margin_pct
            )
            row = {
                "kpi": kpi,
                "pct": interval,
                "paper_pct": paper,
                "verdict": word,
                "p": float("nan") if too_few else decision_p(claim.direction, word, p_values),
                **detail,
            }
            if on_seeds:
                row["seed_verdicts"] = [r["kpis"][j]["verdict"] for r in on_seeds]
            rows.append(row)
        result: dict[str, object] = {
            "claim": claim.text,
            "source": claim.source,
            "direction": claim.direction,
            "estimators": list(estimators),
            "kpis": rows,
            "overall": _overall([r["verdict"] for r in rows], claim.kpis),
        }
        if seeded:
            result["seeds"] = {n: int(summary.seeds[n]) for n in seeded}
        if on_seeds:
            result["seed_overall"] = [r["overall"] for r in on_seeds]
        out.append(result)
    return out


def holm(p_values: Sequence[float]) -> list[float]:
    """Holm's (1979) step-down adjusted p-values, in the order given: the i-th smallest p
    times (m - i + 1), made non-decreasing along that order and capped at 1; a hypothesis is
    rejected at family-wise level alpha when its adjusted p is <= alpha. NaN (a decision that
    was not made) stays NaN and does not count in m."""
    p = np.asarray(p_values, dtype=float)
    out = np.full(p.shape, np.nan)
    tested = np.flatnonzero(np.isfinite(p))
    m = tested.size
    order = tested[np.argsort(p[tested], kind="stable")]
    running = 0.0
    for rank, index in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p[index]))
        out[index] = running
    return [float(v) for v in out]


def is_decided(word: str) -> bool:
    return _word(word) in DECIDED


def adjusted_verdict(
    direction: str,
    word: str,
    value: float,
    p_holm: float,
    alpha: float,
    margin_pct: float = CLOSE_PCT,
    leans: tuple[str, str] = PAPER_LEANS,
) -> str:
    """A KPI-level verdict after the family-wise adjustment: the unadjusted `word` where it
    decided and its Holm p is <= alpha (or where it decided nothing), else "not decided" with
    the point estimate's lean in the words of `leans`."""
    if is_decided(word) and not p_holm <= alpha:
        return _lean(direction, value, margin_pct, leans)
    return word


def family_wise(
    groups: Sequence[Sequence[Mapping[str, object]]],
    alpha: float,
    margin_pct: float = CLOSE_PCT,
    leans: Sequence[tuple[str, str]] | None = None,
) -> tuple[list[list[dict[str, object]]], int]:
    """The claims of one report (groups of check_claims results: the paper's, the hybrids',
    the smoothing controls') adjusted together: Holm over every KPI-level decision with a
    p-value (m of them), at family-wise level `alpha` (1 - evaluate.confidence).

    Each KPI row's `verdict` becomes the adjusted one (its unadjusted verdict when it was
    decided and its Holm p is <= alpha, else "not decided" with the point estimate's lean in
    the group's `leans` words) and keeps the unadjusted one as `unadjusted`, with `p_holm`;
    `overall` becomes the adjusted claim verdict, `unadjusted_overall` the other. Returns the
    groups and m."""
    leans = list(leans) if leans is not None else [PAPER_LEANS] * len(groups)
    flat = [row for group in groups for r in group for row in r.get("kpis", [])]
    adjusted_p = holm([row["p"] for row in flat])
    by_row = {id(row): p for row, p in zip(flat, adjusted_p, strict=True)}
    m = sum(1 for p in adjusted_p if math.isfinite(p))
    out = []
    for group, words in zip(groups, leans, strict=True):
        new_group = []
        for result in group:
            if "kpis" not in result:
                new_group.append(dict(result))
                continue
            rows = []
            for row in result["kpis"]:
                p_holm = by_row[id(row)]
                word = adjusted_verdict(
                    str(result["direction"]),
                    str(row["verdict"]),
                    row["pct"]["value"],
                    p_holm,
                    alpha,
                    margin_pct,
                    words,
                )
                rows.append(
                    {**row, "verdict": word, "unadjusted": row["verdict"], "p_holm": p_holm}
                )
            kpis = [r["kpi"] for r in rows]
            new_group.append(
                {
                    **result,
                    "kpis": rows,
                    "overall": _overall([r["verdict"] for r in rows], kpis),
                    "unadjusted_overall": result["overall"],
                }
            )
        out.append(new_group)
    return out, m


def involves_networks(result: Mapping[str, object]) -> bool:
    """Whether a claim compares an estimator other than a filter (a network, a hybrid or a
    control built on a network): only then does the protocol of the input low-pass matter,
    the filters read the cleaned log under both."""
    return not all(is_filter(n) for n in result.get("estimators", ()))


def is_filter(name: str) -> bool:
    """A model-based estimator of the catalogue (a control's name is not one)."""
    return name in catalogue.CATALOGUE and catalogue.entry(name).family == catalogue.MODEL_BASED


def _paper_interaction(summary: KpiSummary, first: str, second: str, kpi: str) -> float | None:
    a = summary.contrasts[first]
    b = summary.contrasts[second]
    pa = paper_pct(a["candidate_group"], a["baseline_group"], kpi)
    pb = paper_pct(b["candidate_group"], b["baseline_group"], kpi)
    return None if pa is None or pb is None else pa - pb
