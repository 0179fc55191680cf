"""The section of reports/kpi_tables.md against the simulator's noise-free beta
(pipeline.evidence.TruthResult): each estimator's KPIs against the truth beside those against
the reference, on the test set and the powered test campaign.
"""

from __future__ import annotations

import math

from pipeline import evidence
from pipeline.metrics import KPIS
from pipeline.reporting.cells import _cell
from pipeline.reporting.paper import KPI_LABELS, label


def truth_table(truth: evidence.TruthResult) -> str:
    """One test set's KPIs against the truth (mean over manoeuvres, bootstrap interval), each
    beside the part of the KPI against the reference that is the reference's error."""
    summary = truth.summary
    share = truth.noise_share()
    lines = [
        "| Estimator | " + " | ".join(f"{KPI_LABELS[k]} [deg]" for k in KPIS) + " |",
        "|---" * (len(KPIS) + 1) + "|",
    ]
    for name in summary.estimators:
        cells = []
        for k in KPIS:
            iv = summary.aggregates[name]["mean"][k].as_dict()
            if not math.isfinite(iv["value"]):
                cells.append("n/a")
                continue
            cell = _cell(iv, False)
            pct = share.get(name, {}).get(k, math.nan)
            if math.isfinite(pct):
                ref = truth.reference[name][k]
                cell += f"; vs reference {ref:.3f} ({pct:+.0f} %)"
            cells.append(cell)
        lines.append(f"| {label(name)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def truth_markdown(
    test: evidence.TruthResult | None,
    powered: evidence.TruthResult | None = None,
    has_powered: bool = False,
) -> str:
    """The section "against the simulator's noise-free beta": the test set's table (and the
    powered test campaign's), or one line saying the data has no truth."""
    parts = ["## Against the simulator's noise-free beta", ""]
    if test is None:
        parts += [
            "Not available: the data carries no noise-free beta (only the built-in simulator "
            "writes one; a user's own logs have none), so every KPI above is against the "
            "reference alone.",
            "",
        ]
        return "\n".join(parts)
    conf = int(round(100 * test.summary.confidence))
    parts += [
        "The optical reference beta carries white noise and a per-run bias (pipeline/sim/"
        "sensors.py), a floor under every KPI against it. Here each estimator's KPIs against "
        "the simulator's noise-free beta, mean over manoeuvres "
        f"[{conf} % bootstrap interval over manoeuvres], beside its KPI against the reference "
        "and, in brackets, the part of that KPI that is the reference's error, (against the "
        "reference - against the truth) / against the reference. The row "
        f"'{evidence.REFERENCE_ROW}' is the reference itself scored against the truth: its "
        "noise floor. No estimator, tuning, training, calibration or cleaning reads the truth.",
        "",
        f"Test set ({len(test.summary.manoeuvres)} manoeuvres):",
        "",
        truth_table(test),
        "",
    ]
    if powered is not None:
        parts += [
            f"Powered test campaign ({len(powered.summary.manoeuvres)} manoeuvres):",
            "",
            truth_table(powered),
            "",
        ]
    elif has_powered:
        parts += ["Powered test campaign: no noise-free beta in its data.", ""]
    return "\n".join(parts)
