"""The robust summaries' section of reports/kpi_tables.md (pipeline.robust): medians over
manoeuvres, paired wins with their sign tests, and the mean RMSE per manoeuvre type.
"""

from __future__ import annotations

import math

import pandas as pd

from pipeline.kpi import KpiSummary
from pipeline.metrics import KPIS
from pipeline.reporting.paper import KPI_LABELS, label
from pipeline.robust import medians, paired_wins, per_type


def robust_tables_markdown(per_manoeuvre: pd.DataFrame, summary: KpiSummary) -> str:
    """The medians over manoeuvres, the paired win counts with their sign tests, and the mean
    RMSE per manoeuvre type: whether a difference of means holds on most manoeuvres or is
    carried by a few."""
    names = list(summary.estimators)
    med = medians(per_manoeuvre)
    lines = [
        "## Robust summaries: median over manoeuvres",
        "",
        "| estimator | " + " | ".join(KPI_LABELS[k] for k in KPIS) + " |",
        "|---|" + "---:|" * len(KPIS),
    ]
    for name in names:
        cells = [f"{med[name][k]:.3f}" if math.isfinite(med[name][k]) else "-" for k in KPIS]
        lines.append(f"| {label(name)} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "## Paired wins per manoeuvre (sign test)",
        "",
        "For each contrast of the findings, on how many test manoeuvres the candidate's error is "
        "the lower one (a group by the estimator its mean chose), and the two-sided exact sign "
        "test's p-value (ties left out).",
        "",
        "| contrast | KPI | candidate vs baseline | wins | losses | n | p |",
        "|---|---|---|---:|---:|---:|---:|",
    ]
    for w in paired_wins(per_manoeuvre, summary):
        p = f"{w.p_value:.3g}" if math.isfinite(w.p_value) else "-"
        lines.append(
            f"| {w.contrast} | {KPI_LABELS[w.kpi]} | {label(w.candidate)} vs "
            f"{label(w.baseline)} | {w.wins} | {w.losses} | {w.n} | {p} |"
        )
    for kpi in ("rmse", "rmse_nl"):
        table = per_type(per_manoeuvre, kpi)
        lines += [
            "",
            f"## Mean {KPI_LABELS[kpi]} per manoeuvre type (deg)",
            "",
            "| type | n | " + " | ".join(label(n) for n in names) + " |",
            "|---|---:|" + "---:|" * len(names),
        ]
        for kind, row in table.iterrows():
            cells = [f"{row[n]:.3f}" if n in row and math.isfinite(row[n]) else "-" for n in names]
            lines.append(f"| {kind} | {int(row['n'])} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
