"""Table 3 of reports/kpi_tables.md (beyond the paper): each hybrid beside the best
model-based and the best data-driven estimator of its measurement set, the differences hybrid
minus the best of the others, and the smoothing controls (pipeline.evidence) with the note
that says what they are.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

from pipeline import evidence
from pipeline.estimators import catalogue
from pipeline.kpi import KpiSummary
from pipeline.metrics import KPIS
from pipeline.reporting.cells import CAUSAL, ZERO_PHASE, _cell, _protocol_rows, _value
from pipeline.reporting.paper import HYBRID, KPI_LABELS, label
from pipeline.reporting.protocol import CausalNumbers

# the groups a hybrid is set against, each on the hybrid's own measurement set
HYBRID_BASELINES = (
    ("best model-based", catalogue.MODEL_BASED),
    ("best data-driven", catalogue.DATA_DRIVEN),
)


def _best_of(
    summary: KpiSummary, group: Sequence[str], kpi: str, causal: CausalNumbers | None = None
) -> tuple[str, Mapping[str, float]] | None:
    """The group's lowest mean of `kpi` under the zero-phase (causal None) or causal protocol,
    as (name, {value, lo, hi})."""
    values = [
        (name, v)
        for name in group
        if (v := _value(summary, causal, name, "mean", kpi)) is not None
        and math.isfinite(v["value"])
    ]
    return min(values, key=lambda item: item[1]["value"]) if values else None


def _control_columns(
    hybrid: str, controls: evidence.ControlResult | None
) -> list[tuple[str, Mapping[str, Mapping[str, object]]]]:
    """Table 3's columns after a hybrid's: its network-informed UKF candidate and the smoothing
    control of that candidate's network (title, {kpi: interval}), where they were run."""
    if controls is None or controls.summary is None or hybrid not in controls.settings:
        return []
    setting = controls.settings[hybrid]
    out = []
    for key in ("fused", "control"):
        if setting[key] is None:  # the hybrid ships its network-informed UKF itself
            continue
        name = str(setting[key])
        by_kpi = controls.summary.aggregates[name]["mean"]
        out.append((name, {k: iv.as_dict() for k, iv in by_kpi.items()}))
    return out


def hybrid_table(
    summary: KpiSummary,
    controls: evidence.ControlResult | None = None,
    causal: CausalNumbers | None = None,
) -> str:
    """Table 3: each hybrid next to the best model-based and best data-driven estimator of its
    measurement set, mean over manoeuvres; with `controls`, also beside its network-informed
    UKF and the smoothing control (pipeline.evidence). With `causal` numbers for a hybrid,
    each KPI takes a zero-phase and a causal row; the controls' cells of the causal row are
    "-" (the controls are the zero-phase hybrid's)."""
    # (title, group of estimators whose best is shown) or (title, {kpi: interval})
    columns: list[tuple[str, Sequence[str] | Mapping[str, Mapping[str, object]]]] = []
    for hybrid in HYBRID:
        if hybrid not in summary.aggregates:
            continue
        measurements = catalogue.entry(hybrid).measurements
        tyre = measurements == catalogue.IMU_TYRE
        columns.append((label(hybrid), (hybrid,)))
        for title, family in HYBRID_BASELINES:
            group = catalogue.names(family, measurements)
            columns.append((f"{title}{' (tyre)' if tyre else ''}", group))
        columns += _control_columns(hybrid, controls)
    lines = [
        "| KPIs [deg] | " + " | ".join(title for title, _ in columns) + " |",
        "|---" * (len(columns) + 1) + "|",
    ]
    if causal is not None and not causal.has([h for h in HYBRID if h in summary.aggregates]):
        causal = None
    for kpi in KPIS:
        for title, under in _protocol_rows(kpi, causal):
            cells = []
            for _, group in columns:
                if isinstance(group, Mapping):
                    if under is not None:
                        cells.append("-")  # the zero-phase hybrid's candidate or control
                        continue
                    entry = group[kpi]
                    finite = math.isfinite(float(entry["value"]))
                    cells.append(_cell(entry, False) if finite else "n/a")
                    continue
                best = _best_of(summary, group, kpi, under)
                if best is None:
                    cells.append("n/a")
                    continue
                name, value = best
                cell = _cell(value, False)
                cells.append(cell if len(group) == 1 else f"{cell} ({label(name)})")
            lines.append(f"| {title} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _diff_cells(entry_by_kpi: Mapping[str, Mapping[str, object]], named: bool) -> list[str]:
    cells = []
    for kpi in KPIS:
        entry = entry_by_kpi[kpi]
        diff = entry["diff"]
        if not math.isfinite(diff["value"]):
            cells.append("n/a")
            continue
        mark = "**" if math.isfinite(diff["hi"]) and diff["hi"] < 0 else ""
        cell = f"{mark}{diff['value']:+.3f}{mark} [{diff['lo']:+.3f}, {diff['hi']:+.3f}]"
        cells.append(f"{cell} vs {label(str(entry['baseline']))}" if named else cell)
    return cells


def hybrid_difference_table(
    summary: KpiSummary,
    controls: evidence.ControlResult | None = None,
    causal: CausalNumbers | None = None,
) -> str:
    """Hybrid minus the best of the eight others per KPI (deg), with the paired interval; with
    `controls`, also the hybrid and its network-informed UKF minus the smoothing control. With
    `causal` contrasts, each hybrid's causal difference under its zero-phase one (the rows
    named by protocol)."""
    causal_contrasts = causal.contrasts if causal is not None else {}
    # the protocol in the row names only where a causal row is there to tell apart
    zero_phase = f", {ZERO_PHASE}" if causal_contrasts else ""
    lines = [
        "| Difference [deg] | " + " | ".join(KPI_LABELS[k] for k in KPIS) + " |",
        "|---" * (len(KPIS) + 1) + "|",
    ]
    for hybrid in HYBRID:
        contrast = summary.contrasts.get(f"{hybrid} vs all others")
        if contrast is not None:
            cells = _diff_cells(contrast["mean"], named=True)
            lines.append(
                f"| {label(hybrid)} - best other{zero_phase} | " + " | ".join(cells) + " |"
            )
        contrast = causal_contrasts.get(f"{hybrid} vs all others")
        if contrast is not None:
            cells = _diff_cells(contrast["mean"], named=True)
            lines.append(f"| {label(hybrid)} - best other, {CAUSAL} | " + " | ".join(cells) + " |")
        if controls is None or controls.summary is None or hybrid not in controls.settings:
            continue
        setting = controls.settings[hybrid]
        for source, who in (
            (evidence.control_contrast(hybrid), label(hybrid)),
            (evidence.fused_contrast(hybrid), str(setting["fused"])),
        ):
            if source not in controls.summary.contrasts:
                continue  # no separate network-informed UKF: the hybrid's own row says it
            entry = controls.summary.contrasts[source]["mean"]
            cells = _diff_cells(entry, named=False)
            lines.append(
                f"| {who} - {setting['control']}{zero_phase} | " + " | ".join(cells) + " |"
            )
    return "\n".join(lines)


# below this DC gain the fused filter does not follow its network: the control then tests
# the vehicle model against a smoothed network, not the use of the network
FOLLOWS_NETWORK = 0.05


def measured_response_text(measured: Mapping[str, object]) -> str:
    """The fused filter's measured response to its network input, in words."""
    gain, cutoff = float(measured["dc_gain"]), float(measured["cutoff_hz"])
    text = f"DC gain {gain:.2f}"
    if math.isfinite(cutoff):
        text += f", -3 dB at {cutoff:.2f} Hz (median over {measured['n_manoeuvres']} manoeuvres)"
    if not (math.isfinite(gain) and gain >= FOLLOWS_NETWORK):
        text += (
            "; it barely follows its network, so it is close to the plain UKF and beating the "
            "control says the vehicle model beats a smoothed network, not that the network "
            "helps"
        )
    return text


def control_notes(controls: evidence.ControlResult | None) -> list[str]:
    """The paragraph under Table 3 that says what the smoothing control is and why a hybrid
    was given none."""
    if controls is None:
        return []
    out = []
    for hybrid, setting in controls.settings.items():
        scalar = setting["scalar_random_walk"]
        lo, hi = scalar["gain_p10_p90"]
        measured = setting["measured"]
        out.append(
            f"Smoothing control of {label(hybrid)} (shipped candidate: "
            f"{setting['shipped_candidate']}): {setting['control']} is "
            f"{label(str(setting['network']))}'s beta through the causal first-order low-pass "
            f"with gain {setting['median_gain']:.3f}, -3 dB at "
            f"{setting['median_cutoff_hz']:.2f} Hz, from {setting['bandwidth_from']}: the "
            f"fused filter's response to a {measured['step_deg']:g} deg step in its network "
            f"input has {measured_response_text(measured)}. For comparison, the scalar "
            f"Kalman filter of a random walk with that filter's tuned noises (sigma_vy "
            f"{setting['sigma_vy']:.3g} m/s per step, pseudo-measurement noise "
            f"{setting['pseudo_beta_scale']:.3g} x the network's std) has gain "
            f"{scalar['median_gain']:.3f} median [{lo:.3f}, {hi:.3f} 10-90 %], -3 dB at "
            f"{scalar['median_cutoff_hz']:.2f} Hz: it leaves out the vehicle model's "
            f"measurements. A hybrid that does not beat the control adds no more than smoothing."
        )
    for hybrid, why in controls.skipped.items():
        out.append(f"No smoothing control for {label(hybrid)}: {why}.")
    return [*[f"{line}\n" for line in out]] if out else []
