"""The markdown tables of reports/kpi_tables.md, from a pipeline.kpi.KpiSummary.

Table 1 (model-based) and Table 2 (data-driven) in the paper's layout, Table 3 (each hybrid
against the best of the others, beyond the paper), the interval table of the estimators'
uncertainties, and the pooled tables. Given the deployable protocol's numbers
(pipeline.reporting.protocol.CausalNumbers), Tables 2 and 3 and the pooled tables carry each
network's and hybrid's causal value in a row under its zero-phase one, and the paired change
follows Table 3. Strings only: pipeline.reporting.write writes them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import pandas as pd

from pipeline import evidence
from pipeline.estimators import catalogue
from pipeline.kpi import KpiSummary
from pipeline.metrics import KPIS, NL_AY_THRESHOLD
from pipeline.reporting.paper import (
    DATA_DRIVEN,
    HYBRID,
    KPI_LABELS,
    MODEL_BASED,
    label,
    uncertainty_source,
)
from pipeline.reporting.protocol import CausalNumbers, change_markdown
from pipeline.robust import medians, paired_wins, per_type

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


def kpi_table(
    summary: KpiSummary,
    columns: Sequence[str],
    aggregate: str = "mean",
    skipped: Mapping[str, str] | None = None,
    causal: CausalNumbers | None = None,
) -> str:
    """One table in the paper's layout: KPIs as rows, estimators as columns, the best of each
    row in bold and the bootstrap interval beside each value. With `causal` numbers for any
    of the columns, each KPI takes a zero-phase row (the summary's) and a causal row under it,
    each with its own best in bold."""
    skipped = skipped or {}
    if causal is not None and not causal.has(columns, aggregate):
        causal = None  # e.g. Table 1: the filters' one row holds under both protocols
    header = "| KPIs [deg] | " + " | ".join(label(c) for c in columns) + " |"
    lines = [header, "|---" * (len(columns) + 1) + "|"]
    for kpi in KPIS:
        for title, under in _protocol_rows(kpi, causal):
            values = {
                c: v
                for c in columns
                if (v := _value(summary, under, c, aggregate, kpi)) is not None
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
            lines.append(f"| {title} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _protocol_intro(causal: CausalNumbers | None, causal_run: bool) -> list[str]:
    """The paragraph under the title that says which protocol the numbers are under."""
    delay = f" (group delay {causal.group_delay_s * 1000:.0f} ms)" if causal is not None else ""
    if causal_run:
        return [
            "Every number here is under the deployable (causal) protocol, as the estimators "
            "would run in a car (pipeline/tuning/causal.py): each network, the hybrids' "
            "included, retrained with its search's champion configuration on inputs low-passed "
            f"causally, the FIR run forward only{delay}. The filters read the cleaned log and "
            "are causal under both protocols. reports/kpi_tables.md sets the paper's "
            "zero-phase numbers beside these.",
            "",
        ]
    if causal is None:
        return []
    return [
        "Two protocols. Zero-phase, the paper's: the networks' inputs low-passed forward and "
        "backward, so that each sample reads future ones. Causal, the deployable one "
        "(pipeline/tuning/causal.py, reports/causal_eval/): each network, the hybrids' "
        "included, retrained with its search's champion configuration on inputs low-passed by "
        f"the same FIR run forward only{delay}, as it would run in a car. The filters read the "
        "cleaned log and are causal under both.",
        "",
    ]


def _caption(zero_phase_and_causal: str, causal_run: str, rows: bool, run: bool) -> list[str]:
    """A table's protocol sentence: `zero_phase_and_causal` above a table with causal rows,
    `causal_run` in the causal run's own tables, nothing otherwise (the tables as before)."""
    text = causal_run if run else zero_phase_and_causal if rows else ""
    return [text, ""] if text else []


def kpi_tables_markdown(
    summary: KpiSummary,
    skipped: Mapping[str, str] | None = None,
    n_nl: int | None = None,
    uncertainty: Mapping[str, Mapping[str, object]] | None = None,
    interval_confidence: float = 0.95,
    ay_nl: float = NL_AY_THRESHOLD,
    seeds: Mapping[str, Mapping[str, object]] | None = None,
    controls: evidence.ControlResult | None = None,
    causal: CausalNumbers | None = None,
    causal_run: bool = False,
) -> str:
    """reports/kpi_tables.md: Table 1 (model-based) and Table 2 (data-driven), mean over
    manoeuvres as in the paper, Table 3 (hybrids, with their smoothing controls when given)
    and the interval table when there are hybrids and uncertainties, the networks' seed spread
    when there are seeds, then the KPIs pooled over all samples.

    With `causal` (protocol.json read back), Tables 2 and 3 and the pooled tables give each
    network and hybrid a causal row under its zero-phase one and the paired change follows
    Table 3. `causal_run`: these are the causal protocol's own tables
    (reports/causal_eval/kpi_tables.md), `summary` is causal, and `causal` gives only the
    change table."""
    skipped = skipped or {}
    if causal is not None and not (causal.kpis or causal.changes):
        causal = None  # nothing rebuilt: nothing to set beside the zero-phase numbers
    rows = None if causal_run else causal  # the numbers of the causal rows
    with_rows = rows is not None
    interval_pct = int(round(100 * interval_confidence))
    conf = int(round(100 * summary.confidence))
    m = len(summary.manoeuvres)
    title = "# Sideslip estimation KPIs on the test set"
    if causal_run:
        title += " under the deployable (causal) protocol"
    both = (
        "The filters read the cleaned log and are causal: these numbers hold under both "
        "protocols, the paper's zero-phase one and the deployable causal one."
    )
    parts = [
        title,
        "",
        f"Test set: {m} manoeuvres"
        + (f", {n_nl} of them with samples at |ay| >= {ay_nl:g} m/s^2" if n_nl is not None else "")
        + ". Values in degrees; mean over manoeuvres (the paper's layout), the best of each "
        f"row in bold, [{conf} % bootstrap interval over manoeuvres, "
        f"{summary.n_resamples} resamples, seed {summary.seed}] beside each value. Manoeuvres "
        "without non-linear samples are left out of the _nl means.",
        "",
        *_protocol_intro(causal, causal_run),
        "## Table 1: model-based approaches",
        "",
        *_caption(both, both, causal is not None, causal_run),
        kpi_table(summary, MODEL_BASED, "mean", skipped),
        "",
        "## Table 2: data-driven approaches",
        "",
        *_caption(
            "Each KPI under both protocols: the zero-phase row is the paper's (the networks "
            "read the future of their inputs), the causal row the deployable one (the networks "
            "retrained on causally low-passed inputs).",
            "Under the deployable (causal) protocol: each network retrained on causally "
            "low-passed inputs.",
            with_rows and rows.has(DATA_DRIVEN),
            causal_run,
        ),
        kpi_table(summary, DATA_DRIVEN, "mean", skipped, rows),
        "",
    ]
    if any(h in summary.aggregates for h in HYBRID):
        has_controls = controls is not None and controls.summary is not None
        parts += [
            "## Table 3 (beyond the paper): hybrid against the best of the others",
            "",
            "Each hybrid beside the best model-based and the best data-driven estimator of its "
            "measurement set (the best per KPI, named in the cell), then the difference hybrid "
            "minus the best of all eight others (negative: the hybrid is better) with its paired "
            f"{conf} % bootstrap interval; the best of the others is chosen anew in every resample.",
            "",
            *_caption(
                "Each KPI under both protocols, as in Table 2"
                + (", and each difference too" if with_rows and rows.contrasts else "")
                + ": in the causal rows the hybrids and the data-driven estimators are the ones "
                "retrained on causally low-passed inputs, the model-based ones the same filters."
                + (
                    " The network-informed UKF and smoothing-control columns are the zero-phase "
                    "hybrid's (- in the causal rows); the causal protocol's own, from its own "
                    "fused filter, are in reports/causal_eval/kpi_tables.md."
                    if has_controls
                    else ""
                ),
                "Under the deployable (causal) protocol: the hybrids and the data-driven "
                "estimators retrained on causally low-passed inputs, the model-based ones the "
                "same filters as in reports/kpi_tables.md"
                + (
                    "; the smoothing controls from the causal fused filters."
                    if has_controls
                    else "."
                ),
                with_rows and rows.has(HYBRID),
                causal_run,
            ),
            hybrid_table(summary, controls, rows),
            "",
            hybrid_difference_table(summary, controls, rows),
            "",
            *control_notes(controls),
        ]
    if causal is not None and causal.changes:
        # right after the tables whose two rows it compares
        parts += [change_markdown(causal, causal_run)]
    if uncertainty:
        parts += [
            f"## Uncertainty: the {interval_pct} % intervals on the test set",
            "",
            uncertainty_table(uncertainty, interval_pct),
            "",
        ]
    if seeds:
        parts += [
            "## Seeds: the networks' champion configuration trained with each seed",
            "",
            "The shipped network (the best seed on the validation loss) beside the median "
            "[min, max] over its seeds, mean over test manoeuvres: a difference between two "
            "networks smaller than their range may be seed noise.",
            "",
            seed_table(seeds),
            "",
        ]
    parts += [
        "## Pooled over all test samples",
        "",
        "Every sample weighs the same (long manoeuvres count more); ME is the largest error of "
        "the whole test set.",
        "",
        *_caption(
            "The filters' numbers hold under both protocols; the networks' zero-phase and "
            "causal rows as in Table 2.",
            "Under the deployable (causal) protocol, as above.",
            with_rows and rows.has(DATA_DRIVEN, "pooled"),
            causal_run,
        ),
        kpi_table(summary, MODEL_BASED, "pooled", skipped),
        "",
        kpi_table(summary, DATA_DRIVEN, "pooled", skipped, rows),
        "",
    ]
    if skipped:
        parts += ["\\* not evaluated:", ""]
        parts += [f"- {label(n)}: {why}" for n, why in skipped.items()]
        parts.append("")
    return "\n".join(parts)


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
        "(pipeline.kpi.nees_effective_samples, anees_dof). ANEES above the bounds: the stated "
        "std is too small (overconfident); below: too large (underconfident). "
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
