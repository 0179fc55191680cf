"""Two tables of reports/kpi_tables.md on how far a number can be trusted: the estimators'
stated uncertainty on the test set (coverage, width, the NEES consistency test) and the
networks' test KPIs over their training seeds.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from pipeline.metrics import KPIS
from pipeline.reporting.paper import KPI_LABELS, label, uncertainty_source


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
        "manoeuvres of the time-averaged NEES e^2 / std^2 (1 for a consistent estimator). "
        "NEES test: ANEES against the two-sided chi-square bounds chi2(d) / d, d the "
        "effective degrees of freedom: the errors are autocorrelated, so each manoeuvre counts "
        "its effective number of independent samples (n / tau, tau the integrated "
        "autocorrelation time of the NEES), combined over manoeuvres by Satterthwaite "
        "(pipeline.metrics.nees_effective_samples, pipeline.consistency.anees_dof). ANEES "
        "above the bounds: the stated std is too small (overconfident); below: too large "
        "(underconfident). "
        "[bootstrap interval over manoeuvres].",
        "",
        "| Estimator | std from | Coverage [%] | Width [deg] | ANEES | d | chi-square bounds | |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, entry in uncertainty.items():
        source = uncertainty_source(name)
        if not entry.get("available"):
            lines.append(f"| {label(name)} | none | n/a | n/a | n/a | n/a | n/a | |")
            continue
        lo, hi = entry["anees_bounds"]
        lines.append(
            f"| {label(name)} | {source} | {_interval_cell(entry['coverage'], '.1f', 100.0)} | "
            f"{_interval_cell(entry['mean_width'], '.3f')} | "
            f"{_interval_cell(entry['anees'], '.3g')} | {entry['anees_dof']:.0f} | "
            f"[{lo:.2f}, {hi:.2f}] | {entry['consistency']} |"
        )
    return "\n".join(lines)


def seed_table(seeds: Mapping[str, Mapping[str, object]]) -> str:
    """Network | seeds | per KPI: shipped, median [min, max] over the seeds (evaluate's
    seed_test_kpis entries, their "shipped" the shipped network's test KPIs)."""
    lines = [
        "| Network | Seeds | "
        + " | ".join(f"{KPI_LABELS[k]} shipped | median [range]" for k in KPIS)
        + " |",
        "|---|---|" + "---|---|" * len(KPIS),
    ]
    for name, entry in seeds.items():
        shipped: Mapping[str, float] = entry["shipped"]
        spread: Mapping[str, Mapping[str, float]] = entry["spread"]
        cells = [label(name), str(len(entry["seeds"]))]
        for k in KPIS:
            s = spread[k]
            cells.append(f"{shipped[k]:.3f}" if math.isfinite(shipped[k]) else "-")
            cells.append(
                f"{s['median']:.3f} [{s['min']:.3f}, {s['max']:.3f}]"
                if math.isfinite(s["median"])
                else "-"
            )
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)
