"""What a reader sees: the paper's Tables 1 and 2, the findings report, and the figures.

Tables and findings are built from a pipeline.kpi.KpiSummary; figures from the predictions of
pipeline.evaluate. Every figure's numbers are also written as CSV (the DVC plots), so that
`dvc plots diff` compares them between commits; the PNGs are for people.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: stages run headless

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from pipeline.kpi import KPIS, KpiSummary  # noqa: E402
from pipeline.schema import Manoeuvre, axle_lateral_forces, has_tyre_forces  # noqa: E402

log = logging.getLogger(__name__)

MODEL_BASED = ("ekf", "ekf_tyre", "ukf", "ukf_tyre")
DATA_DRIVEN = ("ffnn", "ffnn_tyre", "rnn", "rnn_tyre")
HYBRID = ("hybrid", "hybrid_tyre")
IMU_ONLY = ("ekf", "ukf", "ffnn", "rnn")
WITH_TYRE = ("ekf_tyre", "ukf_tyre", "ffnn_tyre", "rnn_tyre")

LABELS = {
    "ekf": "EKF",
    "ekf_tyre": "EKF Tyre",
    "ukf": "UKF",
    "ukf_tyre": "UKF Tyre",
    "ffnn": "FFNN",
    "ffnn_tyre": "FFNN Tyre",
    "rnn": "RNN",
    "rnn_tyre": "RNN Tyre",
    "hybrid": "Hybrid",
    "hybrid_tyre": "Hybrid Tyre",
}
KPI_LABELS = {"rmse": "RMSE", "rmse_nl": "RMSE_nl", "me": "ME", "me_nl": "ME_nl"}
COLOURS = {
    "ekf": "tab:blue",
    "ekf_tyre": "tab:cyan",
    "ukf": "tab:green",
    "ukf_tyre": "tab:olive",
    "ffnn": "tab:red",
    "ffnn_tyre": "tab:orange",
    "rnn": "tab:purple",
    "rnn_tyre": "tab:pink",
    "hybrid": "tab:brown",
    "hybrid_tyre": "tab:gray",
}

# Tables 1 and 2 of the paper (deg), to set this data's numbers against
PAPER = {
    "ekf": {"rmse": 0.421, "rmse_nl": 0.563, "me": 1.368, "me_nl": 1.271},
    "ekf_tyre": {"rmse": 0.391, "rmse_nl": 0.488, "me": 1.257, "me_nl": 1.169},
    "ukf": {"rmse": 0.394, "rmse_nl": 0.490, "me": 1.180, "me_nl": 1.068},
    "ukf_tyre": {"rmse": 0.370, "rmse_nl": 0.448, "me": 1.113, "me_nl": 0.994},
    "ffnn": {"rmse": 0.379, "rmse_nl": 0.645, "me": 1.635, "me_nl": 1.509},
    "ffnn_tyre": {"rmse": 0.209, "rmse_nl": 0.206, "me": 0.784, "me_nl": 0.592},
    "rnn": {"rmse": 0.392, "rmse_nl": 0.560, "me": 1.649, "me_nl": 1.495},
    "rnn_tyre": {"rmse": 0.225, "rmse_nl": 0.234, "me": 0.783, "me_nl": 0.643},
}


# --------------------------------------------------------------------------------------------
# tables


def _cell(interval: Mapping[str, float], bold: bool) -> str:
    value = f"{interval['value']:.3f}"
    if bold:
        value = f"**{value}**"
    if math.isfinite(interval["lo"]):
        return f"{value} [{interval['lo']:.3f}, {interval['hi']:.3f}]"
    return value


def kpi_table(
    summary: KpiSummary,
    columns: Sequence[str],
    aggregate: str = "mean",
    skipped: Mapping[str, str] | None = None,
) -> str:
    """One table in the paper's layout: KPIs as rows, estimators as columns, the best of each
    row in bold and the bootstrap interval beside each value."""
    skipped = skipped or {}
    header = "| KPIs [deg] | " + " | ".join(LABELS.get(c, c) for c in columns) + " |"
    lines = [header, "|---" * (len(columns) + 1) + "|"]
    for kpi in KPIS:
        values = {
            c: summary.aggregates[c][aggregate][kpi].as_dict()
            for c in columns
            if c in summary.aggregates
        }
        finite = [v["value"] for v in values.values() if math.isfinite(v["value"])]
        best = min(finite) if finite else None
        cells = []
        for c in columns:
            if c not in values:
                cells.append("n/a" + ("*" if c in skipped else ""))
            elif not math.isfinite(values[c]["value"]):
                cells.append("n/a")
            else:
                cells.append(_cell(values[c], values[c]["value"] == best))
        lines.append(f"| {KPI_LABELS[kpi]} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def kpi_tables_markdown(
    summary: KpiSummary,
    skipped: Mapping[str, str] | None = None,
    n_nl: int | None = None,
    uncertainty: Mapping[str, Mapping[str, object]] | None = None,
    interval_confidence: float = 0.95,
) -> str:
    """reports/kpi_tables.md: Table 1 (model-based) and Table 2 (data-driven), mean over
    manoeuvres as in the paper, Table 3 (hybrids) and the interval table when there are
    hybrids and uncertainties, then the KPIs pooled over all samples."""
    skipped = skipped or {}
    interval_pct = int(round(100 * interval_confidence))
    conf = int(round(100 * summary.confidence))
    m = len(summary.manoeuvres)
    parts = [
        "# Sideslip estimation KPIs on the test set",
        "",
        f"Test set: {m} manoeuvres"
        + (f", {n_nl} of them with samples at |ay| >= 4 m/s^2" if n_nl is not None else "")
        + ". Values in degrees; mean over manoeuvres (the paper's layout), the best of each "
        f"row in bold, [{conf} % bootstrap interval over manoeuvres, "
        f"{summary.n_resamples} resamples, seed {summary.seed}] beside each value. Manoeuvres "
        "without non-linear samples are left out of the _nl means.",
        "",
        "## Table 1: model-based approaches",
        "",
        kpi_table(summary, MODEL_BASED, "mean", skipped),
        "",
        "## Table 2: data-driven approaches",
        "",
        kpi_table(summary, DATA_DRIVEN, "mean", skipped),
        "",
    ]
    if any(h in summary.aggregates for h in HYBRID):
        parts += [
            "## Table 3 (beyond the paper): hybrid against the best of the others",
            "",
            "Each hybrid beside the best model-based and the best data-driven estimator of its "
            "measurement set (the best per KPI, named in the cell), then the difference hybrid "
            "minus the best of all eight others (negative: the hybrid is better) with its paired "
            f"{conf} % bootstrap interval; the best of the others is chosen anew in every resample.",
            "",
            hybrid_table(summary),
            "",
            hybrid_difference_table(summary),
            "",
        ]
    if uncertainty:
        parts += [
            f"## Uncertainty: the {interval_pct} % intervals on the test set",
            "",
            uncertainty_table(uncertainty, interval_pct),
            "",
        ]
    parts += [
        "## Pooled over all test samples",
        "",
        "Every sample weighs the same (long manoeuvres count more); ME is the largest error of "
        "the whole test set.",
        "",
        kpi_table(summary, MODEL_BASED, "pooled", skipped),
        "",
        kpi_table(summary, DATA_DRIVEN, "pooled", skipped),
        "",
    ]
    if skipped:
        parts += ["\\* not evaluated:", ""]
        parts += [f"- {LABELS.get(n, n)}: {why}" for n, why in skipped.items()]
        parts.append("")
    return "\n".join(parts)


# groups a hybrid is compared with: (label, IMU-only members, with-tyre members)
HYBRID_BASELINES = (
    ("best model-based", ("ekf", "ukf"), ("ekf_tyre", "ukf_tyre")),
    ("best data-driven", ("ffnn", "rnn"), ("ffnn_tyre", "rnn_tyre")),
)
OTHERS = (*MODEL_BASED, *DATA_DRIVEN)


def _best_of(summary: KpiSummary, group: Sequence[str], kpi: str) -> tuple[str, float] | None:
    values = [
        (name, summary.aggregates[name]["mean"][kpi].value)
        for name in group
        if name in summary.aggregates and math.isfinite(summary.aggregates[name]["mean"][kpi].value)
    ]
    return min(values, key=lambda item: item[1]) if values else None


def hybrid_table(summary: KpiSummary) -> str:
    """Table 3: each hybrid next to the best model-based and best data-driven estimator of its
    measurement set, mean over manoeuvres."""
    columns: list[tuple[str, Sequence[str]]] = []
    for hybrid, tyre in (("hybrid", False), ("hybrid_tyre", True)):
        if hybrid not in summary.aggregates:
            continue
        columns.append((LABELS[hybrid], (hybrid,)))
        for label, imu, with_tyre in HYBRID_BASELINES:
            columns.append((f"{label}{' (tyre)' if tyre else ''}", with_tyre if tyre else imu))
    lines = [
        "| KPIs [deg] | " + " | ".join(label for label, _ in columns) + " |",
        "|---" * (len(columns) + 1) + "|",
    ]
    for kpi in KPIS:
        cells = []
        for _, group in columns:
            best = _best_of(summary, group, kpi)
            if best is None:
                cells.append("n/a")
                continue
            name, _ = best
            cell = _cell(summary.aggregates[name]["mean"][kpi].as_dict(), False)
            cells.append(cell if len(group) == 1 else f"{cell} ({LABELS.get(name, name)})")
        lines.append(f"| {KPI_LABELS[kpi]} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def hybrid_difference_table(summary: KpiSummary) -> str:
    """Hybrid minus the best of the eight others per KPI (deg), with the paired interval."""
    lines = [
        "| Difference [deg] | " + " | ".join(KPI_LABELS[k] for k in KPIS) + " |",
        "|---" * (len(KPIS) + 1) + "|",
    ]
    for hybrid in HYBRID:
        contrast = summary.contrasts.get(f"{hybrid} vs all others")
        if contrast is None:
            continue
        cells = []
        for kpi in KPIS:
            entry = contrast["mean"][kpi]
            diff = entry["diff"]
            if not math.isfinite(diff["value"]):
                cells.append("n/a")
                continue
            mark = "**" if math.isfinite(diff["hi"]) and diff["hi"] < 0 else ""
            cells.append(
                f"{mark}{diff['value']:+.3f}{mark} [{diff['lo']:+.3f}, {diff['hi']:+.3f}] "
                f"vs {LABELS.get(entry['baseline'], entry['baseline'])}"
            )
        lines.append(f"| {LABELS[hybrid]} - best other | " + " | ".join(cells) + " |")
    return "\n".join(lines)


UNCERTAINTY_SOURCES = {
    **{name: "covariance" for name in MODEL_BASED},
    **{name: "MC dropout, calibrated on val" for name in DATA_DRIVEN},
    "hybrid": "construction",
    "hybrid_tyre": "construction",
}


def _interval_cell(entry: Mapping[str, float], fmt: str, scale: float = 1.0) -> str:
    value = format(scale * entry["value"], fmt)
    if not math.isfinite(entry["lo"]):
        return value
    return f"{value} [{format(scale * entry['lo'], fmt)}, {format(scale * entry['hi'], fmt)}]"


def uncertainty_table(uncertainty: Mapping[str, Mapping[str, object]], interval_pct: int) -> str:
    """Coverage of the intervals, their mean width and the filters' NEES consistency test."""
    lines = [
        f"Coverage: share of test samples whose reference beta lies inside beta_hat +- "
        f"z std ({interval_pct} % Gaussian interval; a calibrated estimator covers "
        f"{interval_pct} %). Width: the mean full width 2 z std. ANEES: the mean over "
        "manoeuvres of the time-averaged e^2 / std^2 (1 for a consistent estimator), against "
        "the two-sided chi-square bounds with one run per manoeuvre (pipeline.kpi.nees_bounds)"
        "; ANEES above the bounds: the stated std is too small (overconfident). "
        "[bootstrap interval over manoeuvres].",
        "",
        "| Estimator | std from | Coverage [%] | Width [deg] | ANEES | chi-square bounds | |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, entry in uncertainty.items():
        label = LABELS.get(name, name)
        source = UNCERTAINTY_SOURCES.get(name, "")
        if not entry.get("available"):
            lines.append(f"| {label} | none | n/a | n/a | n/a | n/a | |")
            continue
        lo, hi = entry["anees_bounds"]
        lines.append(
            f"| {label} | {source} | {_interval_cell(entry['coverage'], '.1f', 100.0)} | "
            f"{_interval_cell(entry['mean_width'], '.3f')} | "
            f"{_interval_cell(entry['anees'], '.3g')} | [{lo:.2f}, {hi:.2f}] | "
            f"{entry['consistency']} |"
        )
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------
# findings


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


def _paper_best(group: Sequence[str], kpi: str) -> float:
    return min(PAPER[g][kpi] for g in group)


def verdict(claim: Claim, interval: Mapping[str, float]) -> str:
    """holds / holds, not significant / reversed / reversed, not significant (for "close":
    holds / consistent / does not hold)."""
    value, lo, hi = interval["value"], interval["lo"], interval["hi"]
    if not math.isfinite(value):
        return "not measurable"
    if claim.direction == "close":
        if -CLOSE_PCT <= lo and hi <= CLOSE_PCT:
            return "holds"
        return "consistent, not significant" if abs(value) <= CLOSE_PCT else "does not hold"
    # on improvement_pct (contrasts) or its difference (interactions): > 0 is "candidate better"
    sign = -1.0 if claim.direction == "worse" else 1.0
    value, lo, hi = sign * value, *sorted((sign * lo, sign * hi))
    if value > 0:
        return "holds" if lo > 0 else "holds, not significant"
    return "reversed" if hi < 0 else "reversed, not significant"


def _overall(verdicts: Sequence[str]) -> str:
    if not verdicts:
        return "not evaluated"
    if all(v == TOO_FEW for v in verdicts):
        return TOO_FEW
    if all(v == "holds" for v in verdicts):
        return "holds"
    if all(v.startswith(("holds", "consistent")) for v in verdicts):
        return "same direction, not significant on every KPI"
    if any(v.startswith(("holds", "consistent")) for v in verdicts):
        return "partly holds"
    return "does not hold"


TOO_FEW = "too few test manoeuvres to decide"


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
) -> list[dict[str, object]]:
    """Each claim with per-KPI numbers, the paper's own figure, and a verdict. Below
    `min_manoeuvres` test manoeuvres the bootstrap interval means little: the numbers stay,
    the verdict is TOO_FEW."""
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
                paper = _paper_pct(entry["candidate_group"], entry["baseline_group"], kpi)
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
                    "verdict": TOO_FEW if too_few else verdict(claim, interval),
                    **detail,
                }
            )
        out.append(
            {
                "claim": claim.text,
                "source": claim.source,
                "direction": claim.direction,
                "kpis": rows,
                "overall": _overall([r["verdict"] for r in rows]),
            }
        )
    return out


def _paper_pct(candidate: Sequence[str], baseline: Sequence[str], kpi: str) -> float | None:
    if not all(n in PAPER for n in (*candidate, *baseline)):
        return None
    base = _paper_best(baseline, kpi)
    return 100.0 * (base - _paper_best(candidate, kpi)) / base


def _paper_interaction(summary: KpiSummary, first: str, second: str, kpi: str) -> float | None:
    a = summary.contrasts[first]
    b = summary.contrasts[second]
    pa = _paper_pct(a["candidate_group"], a["baseline_group"], kpi)
    pb = _paper_pct(b["candidate_group"], b["baseline_group"], kpi)
    return None if pa is None or pb is None else pa - pb


def _fmt_pct(interval: Mapping[str, float]) -> str:
    if not math.isfinite(interval["lo"]):
        return f"{interval['value']:+.1f} %"
    return f"{interval['value']:+.1f} % [{interval['lo']:+.1f}, {interval['hi']:+.1f}]"


def _claim_lines(n: int, result: Mapping[str, object]) -> list[str]:
    lines: list[str] = []
    lines.append(f"## {n}. {result['claim']}: **{result['overall']}**")
    lines.append("")
    if "kpis" not in result:
        why = "; ".join(result.get("reasons") or ()) or "they did not run"
        lines += [f"The estimators of '{result['source']}' did not all run: {why}.", ""]
        return lines
    for row in result["kpis"]:
        paper = row["paper_pct"]
        paper_txt = f"; paper's tables {paper:+.1f} %" if paper is not None else ""
        label = KPI_LABELS[row["kpi"]]
        if "candidate" in row:
            cand, base = LABELS.get(row["candidate"]), LABELS.get(row["baseline"])
            lines.append(
                f"- {label}: {cand} {row['candidate_value']:.3f} vs {base} "
                f"{row['baseline_value']:.3f} deg, improvement {_fmt_pct(row['pct'])}"
                f"{paper_txt}: {row['verdict']}"
            )
        else:
            lines.append(
                f"- {label}: {row['first_pct']:+.1f} % vs {row['second_pct']:+.1f} %, "
                f"difference {_fmt_pct(row['pct']).replace('%', 'points', 1)}"
                f"{paper_txt.replace('%', 'points')}: {row['verdict']}"
            )
    lines.append("")
    return lines


def uncertainty_findings(uncertainty: Mapping[str, Mapping[str, object]]) -> list[str]:
    """One line per estimator: how honest its stated standard deviation is on the test set."""
    out = []
    for name, entry in uncertainty.items():
        label = LABELS.get(name, name)
        if not entry.get("available"):
            out.append(f"- {label}: no uncertainty")
            continue
        cov = entry["coverage"]
        lo, hi = entry["anees_bounds"]
        out.append(
            f"- {label} ({UNCERTAINTY_SOURCES.get(name, '')}): its 95 % interval covers "
            f"{100 * cov['value']:.1f} % of the test samples "
            f"[{100 * cov['lo']:.1f}, {100 * cov['hi']:.1f}], mean width "
            f"{entry['mean_width']['value']:.3f} deg; ANEES {entry['anees']['value']:.3g} "
            f"(bounds [{lo:.2f}, {hi:.2f}]): {entry['consistency']}"
        )
    return out


def findings_markdown(
    summary: KpiSummary,
    skipped: Mapping[str, str] | None = None,
    extra: Sequence[str] = (),
    uncertainty: Mapping[str, Mapping[str, object]] | None = None,
    min_manoeuvres: int = 0,
) -> str:
    """reports/findings.md: each conclusion of the paper, whether it holds here, with numbers;
    the hybrids' goal and the honesty of every estimator's uncertainty when available."""
    conf = int(round(100 * summary.confidence))
    lines = [
        "# Findings: do the paper's conclusions hold on this data?",
        "",
        f"Test set of {len(summary.manoeuvres)} manoeuvres, KPIs as the mean over manoeuvres "
        f"(deg). Improvement = (baseline - candidate) / baseline, positive when the candidate "
        f"is better, the form of the paper's percentages; [{conf} % paired bootstrap interval "
        f"over manoeuvres]. 'holds' means the interval excludes zero in the paper's direction; "
        f"'not significant' means the point estimate agrees but the interval includes zero. A "
        f"group (data-driven, model-based) is represented by its best estimator on each KPI, "
        f"chosen anew in every resample. 'Close' means within +-{CLOSE_PCT:.0f} %. The paper's "
        f"figures are recomputed from its Tables 1 and 2; its text quotes a few that differ "
        f"(UKF vs EKF: 12.1 % on RMSE_nl and 21.8 % on ME_nl, where the tables give 13.0 % and "
        f"16.0 %).",
        "",
    ]
    if len(summary.manoeuvres) < min_manoeuvres:
        lines += [
            f"**{TOO_FEW.capitalize()}**: {len(summary.manoeuvres)} test manoeuvres, fewer than "
            f"the {min_manoeuvres} (evaluate.min_test_manoeuvres) below which a bootstrap over "
            f"manoeuvres cannot bound a difference. The numbers are shown; no claim is decided.",
            "",
        ]
    for n, result in enumerate(
        check_claims(summary, min_manoeuvres=min_manoeuvres, skipped=skipped), start=1
    ):
        lines += _claim_lines(n, result)
    hybrid_results = [
        r
        for r in check_claims(
            summary, claims=HYBRID_CLAIMS, min_manoeuvres=min_manoeuvres, skipped=skipped
        )
        if r["overall"] not in ("not evaluated", "not applicable")
    ]
    if hybrid_results:
        lines += [
            "# Beyond the paper: hybrid estimators",
            "",
            "The goal: a hybrid better than every other estimator on all four KPIs, the interval "
            "of the difference excluding zero.",
            "",
        ]
        for n, result in enumerate(hybrid_results, start=len(CLAIMS) + 1):
            lines += _claim_lines(n, result)
    if uncertainty:
        lines += ["# Uncertainty", "", *uncertainty_findings(uncertainty), ""]
    if extra:
        lines += ["## Other observations", "", *[f"- {e}" for e in extra], ""]
    if skipped:
        lines += ["## Estimators not evaluated", ""]
        lines += [f"- {LABELS.get(n, n)}: {why}" for n, why in skipped.items()]
        lines.append("")
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------
# figure data


def pick_manoeuvre(
    manoeuvres: Sequence[Manoeuvre], type_: str, by: str = "beta", need_tyre: bool = False
) -> Manoeuvre | None:
    """The manoeuvre of a type with the largest peak |by| (the limit j_turn: largest |beta|)."""
    candidates = [
        m
        for m in manoeuvres
        if m.type == type_ and by in m.data and (not need_tyre or has_tyre_forces(m.data))
    ]
    if not candidates:
        return None
    return max(candidates, key=lambda m: float(np.nanmax(np.abs(m.data[by].to_numpy()))))


def error_histogram(
    predictions: Mapping[str, Mapping[str, pd.DataFrame]], bin_width: float = 0.25
) -> pd.DataFrame:
    """Counts of the signed error beta_hat - beta (deg) over all test samples in bins of
    ``bin_width`` with one edge at zero; one count column per estimator (Fig. 6 and 8)."""
    errors = {
        name: np.degrees(
            np.concatenate(
                [(p["beta_hat"] - p["beta"]).to_numpy(dtype=float) for p in by_id.values()]
            )
        )
        for name, by_id in predictions.items()
    }
    errors = {n: e[np.isfinite(e)] for n, e in errors.items()}
    finite = [e for e in errors.values() if e.size]
    if not finite:
        return pd.DataFrame(columns=["error_deg", "bin_lo", "bin_hi"])
    lo = math.floor(min(e.min() for e in finite) / bin_width) * bin_width
    hi = math.ceil(max(e.max() for e in finite) / bin_width + 1e-9) * bin_width
    hi = max(hi, lo + bin_width)
    edges = lo + bin_width * np.arange(int(round((hi - lo) / bin_width)) + 1)
    out = pd.DataFrame({"error_deg": (edges[:-1] + edges[1:]) / 2})
    out["bin_lo"], out["bin_hi"] = edges[:-1], edges[1:]
    for name, e in errors.items():
        out[name] = np.histogram(e, bins=edges)[0]
    return out


def time_series(
    predictions: Mapping[str, Mapping[str, pd.DataFrame]], manoeuvre_id: str
) -> pd.DataFrame:
    """beta and every estimator's beta_hat over time (deg) on one manoeuvre."""
    names = [n for n, by_id in predictions.items() if manoeuvre_id in by_id]
    if not names:
        raise KeyError(f"no predictions for manoeuvre '{manoeuvre_id}'")
    first = predictions[names[0]][manoeuvre_id]
    out = pd.DataFrame({"t": first["t"].to_numpy(), "beta": np.degrees(first["beta"].to_numpy())})
    for name in names:
        out[name] = np.degrees(predictions[name][manoeuvre_id]["beta_hat"].to_numpy())
    return out


def axle_force_series(
    manoeuvre: Manoeuvre, predictions: Mapping[str, Mapping[str, pd.DataFrame]]
) -> pd.DataFrame:
    """Fig. 4: measured front axle lateral force, each filter's estimate of it, ay, and each
    filter's adaptation flag, on one manoeuvre."""
    frame = manoeuvre.data
    fy_front, _ = axle_lateral_forces(frame)
    out = pd.DataFrame({"t": frame["t"].to_numpy(), "fy_front": fy_front, "ay": frame["ay"]})
    for name, by_id in predictions.items():
        p = by_id.get(manoeuvre.manoeuvre_id)
        if p is None:
            continue
        if "fy_front_hat" in p:
            out[f"fy_front_{name}"] = p["fy_front_hat"].to_numpy()
        # only the *_tyre filters adapt their force noise (Eq. 6); the others' flag is always 0
        if "adapt_front" in p and name.endswith("_tyre"):
            out[f"adapt_front_{name}"] = p["adapt_front"].to_numpy(dtype=float)
    return out


def force_mismatch(series: pd.DataFrame) -> dict[str, float]:
    """RMS of estimated minus measured front axle force (N) per filter in an axle series."""
    out = {}
    for column in series.columns:
        if column.startswith("fy_front_"):
            err = series[column].to_numpy() - series["fy_front"].to_numpy()
            out[column.removeprefix("fy_front_")] = float(np.sqrt(np.nanmean(err**2)))
    return out


# --------------------------------------------------------------------------------------------
# figures


def _present(names: Sequence[str], available: Sequence[str]) -> list[str]:
    return [n for n in names if n in available]


def plot_error_histograms(
    hist: pd.DataFrame, panels: Mapping[str, Sequence[str]], path: str | Path
) -> Path:
    """Side-by-side step histograms on a log count axis (Fig. 6 one panel, Fig. 8 two); a
    panel none of whose estimators ran is left out."""
    panels = {k: v for k, v in panels.items() if _present(v, list(hist.columns))}
    if not panels:
        raise ValueError("no estimator of any panel is in the histogram")
    fig, axes = plt.subplots(1, len(panels), figsize=(6 * len(panels), 4), squeeze=False)
    for ax, (title, names) in zip(axes[0], panels.items(), strict=True):
        for name in _present(names, list(hist.columns)):
            counts = hist[name].to_numpy(dtype=float)
            ax.stairs(
                np.where(counts > 0, counts, np.nan),
                np.append(hist["bin_lo"].to_numpy(), hist["bin_hi"].to_numpy()[-1]),
                label=LABELS.get(name, name),
                color=COLOURS.get(name),
            )
        ax.set_yscale("log")
        ax.set_xlabel("sideslip error [deg] (0.25 deg bins)")
        ax.set_ylabel("samples")
        ax.set_title(title)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    fig.tight_layout()
    return _save(fig, path)


def plot_time_series(
    series: Mapping[str, tuple[pd.DataFrame, Sequence[str]]], path: str | Path
) -> Path:
    """beta against estimates over time, one panel per (title -> (series, estimators))."""
    fig, axes = plt.subplots(1, len(series), figsize=(7 * len(series), 4), squeeze=False)
    for ax, (title, (frame, names)) in zip(axes[0], series.items(), strict=True):
        ax.plot(frame["t"], frame["beta"], color="black", lw=2.0, label="reference")
        for name in _present(names, list(frame.columns)):
            ax.plot(frame["t"], frame[name], lw=1.2, color=COLOURS.get(name), label=LABELS[name])
        ax.set_xlabel("t [s]")
        ax.set_ylabel("beta [deg]")
        ax.set_title(title)
        ax.grid(True, alpha=0.3)
        ax.legend()
    fig.tight_layout()
    return _save(fig, path)


def plot_axle_force(series: pd.DataFrame, title: str, path: str | Path) -> Path:
    """Fig. 4: top, measured vs estimated front axle force; bottom, ay and adaptation flags."""
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    top.plot(series["t"], series["fy_front"] / 1e3, color="black", lw=2.0, label="measured")
    for column in series.columns:
        if column.startswith("fy_front_"):
            name = column.removeprefix("fy_front_")
            top.plot(series["t"], series[column] / 1e3, color=COLOURS.get(name), label=LABELS[name])
    top.set_ylabel("Fy front [kN]")
    top.set_title(title)
    top.legend()
    top.grid(True, alpha=0.3)
    bottom.plot(series["t"], series["ay"], color="black", label="ay")
    bottom.axhline(5.0, ls="--", color="gray", lw=1.0)
    bottom.axhline(-5.0, ls="--", color="gray", lw=1.0)
    bottom.set_ylabel("ay [m/s^2]")
    bottom.set_xlabel("t [s]")
    flags = bottom.twinx()
    for column in series.columns:
        if column.startswith("adapt_front_"):
            name = column.removeprefix("adapt_front_")
            flags.step(
                series["t"],
                series[column],
                where="post",
                color=COLOURS.get(name),
                label=f"adaptation {LABELS[name]}",
            )
    flags.set_ylabel("adaptation flag")
    flags.set_ylim(-0.1, 1.1)
    flags.legend(loc="lower right")
    bottom.grid(True, alpha=0.3)
    fig.tight_layout()
    return _save(fig, path)


def _save(fig: plt.Figure, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # no metadata: the same numbers give the same bytes, so DVC sees no spurious change
    fig.savefig(path, dpi=110, metadata={"Software": None})
    plt.close(fig)
    return path


# file names under reports/plots/, shared with the dvc.yaml plots section
def calibration_curve(
    predictions: Mapping[str, Mapping[str, pd.DataFrame]],
    levels: Sequence[float] = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 0.99),
) -> pd.DataFrame:
    """Observed coverage of the Gaussian interval beta_hat +- z(c) std against the nominal
    confidence c, pooled over the test samples, per estimator with a standard deviation (the
    diagonal is a calibrated estimator; below it, overconfident)."""
    from pipeline.kpi import z_value

    table = {"nominal": list(levels)}
    for name, by_manoeuvre in predictions.items():
        frames = list(by_manoeuvre.values())
        error = np.concatenate([np.abs(f["beta_hat"] - f["beta"]).to_numpy() for f in frames])
        std = np.concatenate([f["beta_std"].to_numpy(dtype=float) for f in frames])
        with np.errstate(invalid="ignore"):
            ok = np.isfinite(error) & np.isfinite(std) & (std > 0)
        if not ok.any():
            continue
        table[name] = [float(np.mean(error[ok] <= z_value(c) * std[ok])) for c in levels]
    return pd.DataFrame(table)


def plot_calibration(curve: pd.DataFrame, path: str | Path) -> Path:
    fig, ax = plt.subplots(figsize=(5.5, 5))
    ax.plot([0, 1], [0, 1], color="black", lw=1, ls="--", label="calibrated")
    for name in curve.columns[1:]:
        ax.plot(
            curve["nominal"],
            curve[name],
            marker="o",
            ms=3,
            color=COLOURS.get(name),
            label=LABELS.get(name, name),
        )
    ax.set_xlabel("nominal confidence of the Gaussian interval")
    ax.set_ylabel("observed coverage on the test set")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def plot_intervals(
    predictions: Mapping[str, Mapping[str, pd.DataFrame]],
    manoeuvre_id: str,
    names: Sequence[str],
    title: str,
    path: str | Path,
    z: float = 1.96,
) -> Path:
    """beta against each estimator's estimate and its 95 % band, one panel per estimator."""
    names = [n for n in names if n in predictions and manoeuvre_id in predictions[n]]
    fig, axes = plt.subplots(1, len(names), figsize=(5.5 * len(names), 4), squeeze=False)
    for ax, name in zip(axes[0], names, strict=True):
        frame = predictions[name][manoeuvre_id]
        t, hat = frame["t"], np.degrees(frame["beta_hat"])
        band = np.degrees(z * frame["beta_std"].to_numpy(dtype=float))
        ax.plot(t, np.degrees(frame["beta"]), color="black", lw=2.0, label="reference")
        ax.plot(t, hat, color=COLOURS.get(name), lw=1.2, label=LABELS.get(name, name))
        if np.isfinite(band).any():
            ax.fill_between(
                t,
                hat - band,
                hat + band,
                color=COLOURS.get(name),
                alpha=0.25,
                label="95 % interval",
            )
        ax.set_xlabel("t [s]")
        ax.set_ylabel("beta [deg]")
        ax.set_title(f"{title}: {LABELS.get(name, name)}")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


PLOT_FILES = {
    "calibration": "calibration.csv",
    "error_hist": "error_hist.csv",
    "jturn": "jturn_limit.csv",
    "slalom": "slalom.csv",
    "track_lap": "track_lap.csv",
    "skidpad": "skidpad_front_force.csv",
}


def write_plots(
    predictions: Mapping[str, Mapping[str, pd.DataFrame]],
    manoeuvres: Sequence[Manoeuvre],
    out_dir: str | Path,
    bin_width: float = 0.25,
) -> dict[str, object]:
    """All figure data (CSV) and PNGs under out_dir; returns what was written and which
    manoeuvre each figure shows (and why a figure is missing, where one is)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written: dict[str, object] = {"files": [], "manoeuvres": {}, "missing": {}}
    have = list(predictions)

    def keep(path: Path) -> None:
        written["files"].append(str(path))

    hist = error_histogram(predictions, bin_width)
    hist.to_csv(out_dir / PLOT_FILES["error_hist"], index=False)
    keep(out_dir / PLOT_FILES["error_hist"])
    if set(DATA_DRIVEN) & set(have):
        keep(plot_error_histograms(hist, {"data-driven": DATA_DRIVEN}, out_dir / "fig6.png"))
    keep(
        plot_error_histograms(
            hist, {"IMU only": IMU_ONLY, "with tyre forces": WITH_TYRE}, out_dir / "fig8.png"
        )
    )

    chosen = {
        "jturn": pick_manoeuvre(manoeuvres, "j_turn", "beta"),
        "slalom": pick_manoeuvre(manoeuvres, "slalom", "beta"),
        "track_lap": pick_manoeuvre(manoeuvres, "track_lap", "beta"),
        "skidpad": pick_manoeuvre(manoeuvres, "skidpad", "ay", need_tyre=True),
    }
    series: dict[str, pd.DataFrame] = {}
    for key, m in chosen.items():
        if m is None:
            written["missing"][key] = "no such manoeuvre in the test set"
            log.info("figure for %s skipped: no such manoeuvre in the test set", key)
            continue
        written["manoeuvres"][key] = m.manoeuvre_id
        if key == "skidpad":
            series[key] = axle_force_series(m, predictions)
        else:
            series[key] = time_series(predictions, m.manoeuvre_id)
        series[key].to_csv(out_dir / PLOT_FILES[key], index=False)
        keep(out_dir / PLOT_FILES[key])

    if "jturn" in series:
        jt = series["jturn"]
        title = f"limit J-turn {chosen['jturn'].manoeuvre_id}"
        for fig, names, label in (
            ("fig5", MODEL_BASED, "model-based"),
            ("fig7", DATA_DRIVEN, "data-driven"),
            ("fig9", WITH_TYRE, "with tyre forces"),
        ):
            if _present(names, have):
                keep(plot_time_series({f"{title}: {label}": (jt, names)}, out_dir / f"{fig}.png"))
    # Fig. 10 shows the tyre-force estimators; without them, the IMU ones are shown instead
    fig10_names = WITH_TYRE if _present(WITH_TYRE, have) else IMU_ONLY
    panels = {
        f"{key.replace('_', ' ')} {chosen[key].manoeuvre_id}": (series[key], fig10_names)
        for key in ("track_lap", "slalom")
        if key in series
    }
    if panels and _present(fig10_names, have):
        keep(plot_time_series(panels, out_dir / "fig10.png"))
    if "skidpad" in series and any(c.startswith("fy_front_") for c in series["skidpad"]):
        sp = chosen["skidpad"].manoeuvre_id
        keep(plot_axle_force(series["skidpad"], f"skidpad {sp}", out_dir / "fig4.png"))
        written["front_force_rms_n"] = force_mismatch(series["skidpad"])
    elif "skidpad" in series:
        written["missing"]["fig4"] = "no filter reported fy_front_hat"

    curve = calibration_curve(predictions)
    curve.to_csv(out_dir / PLOT_FILES["calibration"], index=False)
    keep(out_dir / PLOT_FILES["calibration"])
    if len(curve.columns) > 1:
        keep(plot_calibration(curve, out_dir / "calibration.png"))
    # the hybrids and the best of the others with their 95 % bands, on the limit J-turn
    if "jturn" in series and _present(HYBRID, have):
        shown = [*_present(HYBRID, have), *_present(("ukf_tyre", "ffnn_tyre"), have)]
        keep(
            plot_intervals(
                predictions,
                chosen["jturn"].manoeuvre_id,
                shown,
                f"limit J-turn {chosen['jturn'].manoeuvre_id}",
                out_dir / "fig11_intervals.png",
            )
        )
    return written
