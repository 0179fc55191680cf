"""The filters' ablation of the sensor compensations (issue 24): each tuned filter scored on the
test set with one compensation taken back out, the others kept, beside its score with all of
them, so the report says what each compensation is worth to the estimator that uses it.

No retuning: the filter keeps the noise it was tuned with on compensated inputs, which is what
switching a compensation off in a deployed car does. The compensations' corrections are the
columns pipeline.compensation wrote into the cleaned data; `uncompensated` takes one back out.
The networks' ablation needs them retrained on the other inputs (docs/realism.md, once).
KPIs as metrics.json's: RMSE and non-linear RMSE the mean over manoeuvres, ME the largest.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from pipeline import compensation
from pipeline.estimators import catalogue
from pipeline.estimators.registry import Estimator
from pipeline.metrics import manoeuvre_kpis
from pipeline.schema import REFERENCE, Manoeuvre

ALL_ON = "all applied"


@dataclass(frozen=True)
class AblationRow:
    """One filter on the test set with the compensation `without` taken out (or ALL_ON)."""

    estimator: str
    without: str
    rmse: float
    rmse_nl: float
    me: float

    def as_dict(self) -> dict[str, object]:
        return {
            "estimator": self.estimator,
            "without": self.without,
            "rmse": self.rmse,
            "rmse_nl": self.rmse_nl,
            "me": self.me,
        }


def applied(manoeuvres: Sequence[Manoeuvre]) -> tuple[str, ...]:
    """The compensations the test set's cleaned data carry (in application order)."""
    found = {name for m in manoeuvres for name in compensation.applied(m.data)}
    return tuple(name for name in compensation.COMPENSATIONS if name in found)


def _scores(
    estimator: Estimator, manoeuvres: Sequence[Manoeuvre], ay_threshold: float
) -> tuple[float, float, float]:
    rows = []
    for m in manoeuvres:
        out = estimator.predict(m.data)
        rows.append(
            manoeuvre_kpis(
                m.data[REFERENCE].to_numpy(),
                out["beta_hat"].to_numpy(),
                m.data["ay"].to_numpy(),
                ay_threshold,
            )
        )

    def mean(key: str) -> float:
        values = [r[key] for r in rows if math.isfinite(r[key])]
        return float(np.mean(values)) if values else math.nan

    me = [r["me"] for r in rows if math.isfinite(r["me"])]
    return mean("rmse"), mean("rmse_nl"), float(max(me)) if me else math.nan


def compensation_ablation(
    filters: Mapping[str, Estimator], manoeuvres: Sequence[Manoeuvre], ay_threshold: float
) -> list[AblationRow]:
    """Each filter with all compensations, then with each applied one taken out; empty when
    the data carry none (params.yaml compensate: all off)."""
    names = applied(manoeuvres)
    if not names:
        return []
    variants = {ALL_ON: list(manoeuvres)}
    for name in names:
        variants[name] = [
            Manoeuvre(m.manoeuvre_id, m.type, m.esc, compensation.uncompensated(m.data, name))
            for m in manoeuvres
        ]
    return [
        AblationRow(estimator_name, without, *_scores(estimator, data, ay_threshold))
        for estimator_name, estimator in filters.items()
        for without, data in variants.items()
    ]


def ablation_markdown(rows: Sequence[AblationRow]) -> str:
    """kpi_tables.md's section: each filter's KPIs with all compensations and with each taken
    out, and the change of its RMSE."""
    head = "## The sensor compensations, one taken out (the tuned filters, no retuning)\n\n"
    if not rows:
        return head + (
            "No compensation is applied (params.yaml `compensate:` all off): the filters see the "
            "inputs as logged.\n"
        )
    base = {r.estimator: r for r in rows if r.without == ALL_ON}
    lines = [
        head,
        "Each filter as tuned, on the test set with one compensation of params.yaml "
        "`compensate:` taken back out of its inputs (pipeline/ablation.py). RMSE and "
        "non-linear RMSE: means over manoeuvres, as metrics.json; ME: the largest.\n\n",
        "| Estimator | without | RMSE [deg] | RMSE nl [deg] | ME [deg] | RMSE change |\n",
        "|---|---|---|---|---|---|\n",
    ]
    for r in rows:
        ref = base[r.estimator].rmse
        change = "" if r.without == ALL_ON else f"{100.0 * (r.rmse / ref - 1.0):+.1f} %"
        lines.append(
            f"| {catalogue.label(r.estimator)} | {r.without} | {r.rmse:.3f} | "
            f"{r.rmse_nl:.3f} | {r.me:.3f} | {change} |\n"
        )
    return "".join(lines)
