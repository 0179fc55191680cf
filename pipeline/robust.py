"""Robust summaries beside the bootstrap means: medians over manoeuvres, paired win counts with
a sign test, and the mean KPI per manoeuvre type.

A mean over 23 manoeuvres can be carried by one or two limit J-turns; the median and the win
count say whether a difference holds on most manoeuvres or on a few, and the per-type table
which manoeuvre types drive it. All from evaluate's per-manoeuvre table (pipeline.scoring).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import pandas as pd

from pipeline.kpi import KpiSummary
from pipeline.metrics import KPIS

WIN_KPIS = ("rmse", "rmse_nl")


def _wide(per_manoeuvre: pd.DataFrame, kpi: str) -> pd.DataFrame:
    """manoeuvre_id x estimator of one KPI (NaN where a manoeuvre has no such samples)."""
    return per_manoeuvre.pivot(index="manoeuvre_id", columns="estimator", values=kpi)


def medians(per_manoeuvre: pd.DataFrame) -> dict[str, dict[str, float]]:
    """{estimator: {kpi: median over the manoeuvres that have the KPI}} (deg)."""
    out: dict[str, dict[str, float]] = {}
    for kpi in KPIS:
        for name, value in _wide(per_manoeuvre, kpi).median(skipna=True).items():
            out.setdefault(str(name), {})[kpi] = float(value)
    return out


@dataclass(frozen=True)
class PairedWins:
    """One contrast on one KPI, manoeuvre by manoeuvre."""

    contrast: str
    kpi: str
    candidate: str
    baseline: str
    n: int  # manoeuvres where both have the KPI
    wins: int  # the candidate's error is lower
    losses: int
    p_value: float  # two-sided exact sign test over wins + losses (ties left out)

    def as_dict(self) -> dict[str, object]:
        return dict(self.__dict__)


def sign_test(wins: int, losses: int) -> float:
    """Two-sided exact binomial test of wins against losses at p = 1/2 (ties dropped)."""
    from scipy.stats import binomtest

    n = wins + losses
    return float(binomtest(wins, n, 0.5).pvalue) if n else float("nan")


def paired_wins(
    per_manoeuvre: pd.DataFrame, summary: KpiSummary, kpis: Sequence[str] = WIN_KPIS
) -> list[PairedWins]:
    """Each contrast of the summary, per KPI, between the estimators its mean chose (the best
    of a group on that KPI)."""
    out = []
    for kpi in kpis:
        wide = _wide(per_manoeuvre, kpi)
        for name, entry in summary.contrasts.items():
            chosen = entry["mean"][kpi]
            cand, base = chosen["candidate"], chosen["baseline"]
            both = wide[[cand, base]].dropna()
            wins = int((both[cand] < both[base]).sum())
            losses = int((both[cand] > both[base]).sum())
            out.append(
                PairedWins(name, kpi, cand, base, len(both), wins, losses, sign_test(wins, losses))
            )
    return out


def per_type(per_manoeuvre: pd.DataFrame, kpi: str = "rmse") -> pd.DataFrame:
    """Manoeuvre type x estimator: the mean of `kpi` over that type's manoeuvres, with the
    number of manoeuvres of each type in column `n`."""
    table = per_manoeuvre.pivot_table(index="type", columns="estimator", values=kpi, aggfunc="mean")
    counts = per_manoeuvre.groupby("type")["manoeuvre_id"].nunique()
    table.insert(0, "n", counts.reindex(table.index).astype(int))
    return table


def robust_summary(per_manoeuvre: pd.DataFrame, summary: KpiSummary) -> dict[str, object]:
    """The medians, the paired wins and the per-type means as one JSON-able dict."""
    types = {
        kpi: {
            str(t): {str(k): (None if pd.isna(v) else float(v)) for k, v in row.items()}
            for t, row in per_type(per_manoeuvre, kpi).iterrows()
        }
        for kpi in ("rmse", "rmse_nl")
    }
    return {
        "medians": medians(per_manoeuvre),
        "paired_wins": [w.as_dict() for w in paired_wins(per_manoeuvre, summary)],
        "per_type": types,
    }
