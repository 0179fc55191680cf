"""Regression gate: refuse metrics that are worse than a baseline beyond a tolerance.

Every KPI here is an error in degrees, so lower is better. A KPI worsens when
new > old * (1 + relative) + absolute. An estimator or KPI present in the baseline and missing
now is a regression too: a pipeline that silently stopped producing an estimator must not ship.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from pipeline.settings import SettingsError

Metrics = Mapping[str, Mapping[str, float]]


@dataclass(frozen=True)
class Tolerance:
    """params.yaml `gate:` (read with pipeline.settings.from_params)."""

    relative: float
    absolute: float  # deg: below this, differences are noise of the bootstrap class

    def __post_init__(self) -> None:
        for key in ("relative", "absolute"):
            value = float(getattr(self, key))
            if not (math.isfinite(value) and value >= 0):
                raise SettingsError(f"params.yaml: gate.{key} must be finite and >= 0")
            object.__setattr__(self, key, value)


@dataclass(frozen=True)
class Comparison:
    estimator: str
    kpi: str
    baseline: float | None
    current: float | None
    limit: float | None
    regressed: bool

    @property
    def change(self) -> float | None:
        if self.baseline is None or self.current is None:
            return None
        return self.current - self.baseline


def compare(current: Metrics, baseline: Metrics, tolerance: Tolerance) -> list[Comparison]:
    rows = []
    for estimator in sorted(set(baseline) | set(current)):
        old_kpis = baseline.get(estimator, {})
        new_kpis = current.get(estimator, {})
        for kpi in sorted(set(old_kpis) | set(new_kpis)):
            old = old_kpis.get(kpi)
            new = new_kpis.get(kpi)
            old = None if old is None or not math.isfinite(old) else float(old)
            new = None if new is None or not math.isfinite(new) else float(new)
            if old is None:
                rows.append(Comparison(estimator, kpi, None, new, None, False))
                continue
            limit = old * (1 + tolerance.relative) + tolerance.absolute
            regressed = new is None or new > limit
            rows.append(Comparison(estimator, kpi, old, new, limit, regressed))
    return rows


def _fmt(value: float | None) -> str:
    return "—" if value is None else f"{value:.4f}"


def markdown_table(rows: list[Comparison]) -> str:
    lines = [
        "| estimator | KPI | baseline [deg] | current [deg] | change | limit | verdict |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        change = "—" if r.change is None else f"{r.change:+.4f}"
        verdict = "REGRESSED" if r.regressed else ("new" if r.baseline is None else "ok")
        lines.append(
            f"| {r.estimator} | {r.kpi} | {_fmt(r.baseline)} | {_fmt(r.current)} | {change} "
            f"| {_fmt(r.limit)} | {verdict} |"
        )
    return "\n".join(lines)
