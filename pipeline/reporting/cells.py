"""What every table of reports/kpi_tables.md shares: a value's cell with its bootstrap
interval, an estimator's interval under either protocol, and a KPI's row titles per protocol.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from pipeline.kpi import KpiSummary
from pipeline.reporting.paper import KPI_LABELS
from pipeline.reporting.protocol import CausalNumbers

# the row labels' protocol names, after the KPI's: "RMSE, zero-phase" and "RMSE, causal"
ZERO_PHASE = "zero-phase"
CAUSAL = "causal"


def _cell(interval: Mapping[str, float], bold: bool) -> str:
    value = f"{interval['value']:.3f}"
    if bold:
        value = f"**{value}**"
    if math.isfinite(interval["lo"]):
        return f"{value} [{interval['lo']:.3f}, {interval['hi']:.3f}]"
    return value


def _value(
    summary: KpiSummary, causal: CausalNumbers | None, name: str, aggregate: str, kpi: str
) -> Mapping[str, float] | None:
    """An estimator's {value, lo, hi} under the zero-phase protocol (causal None) or the causal
    one; None where it has none. A filter is the same estimator under both protocols."""
    if causal is None or name in causal.filters:
        if name not in summary.aggregates:
            return None
        return summary.aggregates[name][aggregate][kpi].as_dict()
    return causal.interval(name, aggregate, kpi)


def _protocol_rows(
    kpi: str, causal: CausalNumbers | None
) -> list[tuple[str, CausalNumbers | None]]:
    """A KPI's row titles with the protocol each row is under: one plain row without causal
    numbers, a zero-phase and a causal row with them."""
    if causal is None:
        return [(KPI_LABELS[kpi], None)]
    return [(f"{KPI_LABELS[kpi]}, {ZERO_PHASE}", None), (f"{KPI_LABELS[kpi]}, {CAUSAL}", causal)]
