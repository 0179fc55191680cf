"""The powered test campaign's section of reports/kpi_tables.md: every estimator's KPIs on
it beside those on the split's test set.
"""

from __future__ import annotations

from pipeline.kpi import KpiSummary
from pipeline.metrics import KPIS
from pipeline.reporting.cells import _cell
from pipeline.reporting.paper import KPI_LABELS, label


def side_by_side_markdown(test: KpiSummary, powered: KpiSummary) -> str:
    """Every estimator's four KPIs (mean over manoeuvres, with intervals) on the split's test
    set and on the powered test campaign, side by side."""
    n_t, n_p = len(test.manoeuvres), len(powered.manoeuvres)
    header = " | ".join(f"{KPI_LABELS[k]} ({n_t}) | {KPI_LABELS[k]} ({n_p})" for k in KPIS)
    lines = [
        f"## The powered test campaign: {n_p} manoeuvres beside the test set's {n_t}",
        "",
        "An independent campaign (the same vehicle, sensors and type mix, its own seed) that "
        "nothing was trained, tuned, calibrated or selected on. Mean over manoeuvres (deg) "
        f"[{int(round(100 * powered.confidence))} % bootstrap interval over manoeuvres].",
        "",
        f"| estimator | {header} |",
        "|---|" + "---:|" * (2 * len(KPIS)),
    ]
    for name in test.estimators:
        if name not in powered.aggregates:
            continue
        cells = []
        for k in KPIS:
            for summary in (test, powered):
                cells.append(_cell(summary.aggregates[name]["mean"][k].as_dict(), False))
        lines.append(f"| {label(name)} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
