"""The markdown tables of reports/kpi_tables.md, from a pipeline.kpi.KpiSummary.

Table 1 (model-based) and Table 2 (data-driven) in the paper's layout, Table 3 (each hybrid
against the best of the others, beyond the paper), the interval table of the estimators'
uncertainties, and the pooled tables. Given the deployable protocol's numbers
(pipeline.reporting.protocol.CausalNumbers), Tables 2 and 3 and the pooled tables carry each
network's and hybrid's causal value in a row under its zero-phase one, and the paired change
follows Table 3. Strings only: pipeline.reporting.write writes them.

This module lays out the document and its paper-layout tables; Table 3 is built in
hybrid_tables, the interval and seed tables in uncertainty_tables, the cells they share in
cells. The sections the evaluation adds after these are in powered_tables, truth_tables and
robust_tables, and the start-up section (pipeline.startup) is `startup_markdown` here.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

from pipeline import evidence
from pipeline.kpi import KpiSummary
from pipeline.metrics import KPIS
from pipeline.reporting.cells import _cell, _protocol_rows, _value
from pipeline.reporting.hybrid_tables import control_notes, hybrid_difference_table, hybrid_table
from pipeline.reporting.paper import DATA_DRIVEN, HYBRID, MODEL_BASED, label
from pipeline.reporting.protocol import CausalNumbers, change_markdown
from pipeline.reporting.uncertainty_tables import seed_table, uncertainty_table
from pipeline.startup import StartupErrors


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
    ay_nl: float,
    skipped: Mapping[str, str] | None = None,
    n_nl: int | None = None,
    uncertainty: Mapping[str, Mapping[str, object]] | None = None,
    interval_confidence: float = 0.95,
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


def _number(value: float, digits: int = 3) -> str:
    return f"{value:.{digits}f}" if math.isfinite(value) else "n/a"


def _startup_row(title: str, e: StartupErrors) -> str:
    cells = [
        _number(e.startup.rmse),
        _number(e.rest.rmse),
        _number(e.ratio, 2),
        _number(e.startup.me),
        _number(e.rest.me),
        f"{e.startup.n_series} ({e.rest.n_series})",
        f"{e.startup.seconds:.1f} / {e.rest.seconds:.1f}",
    ]
    return f"| {title} | " + " | ".join(cells) + " |"


def startup_markdown(
    startup: Mapping[str, StartupErrors],
    startup_s: float,
    causal: Mapping[str, StartupErrors] | None = None,
) -> str:
    """The section "Start-up: the first `startup_s` s of each series" of reports/kpi_tables.md:
    per estimator (pipeline.startup.startup_errors), the errors in the window and in the rest
    of the series, their RMSE ratio, and the series and seconds each part holds; with `causal`,
    a row "<label>, causal" under each rebuilt estimator's zero-phase one."""
    causal = causal or {}
    window = f"{startup_s:g} s"
    lines = [
        f"## Start-up: the first {window} of each series",
        "",
        "Every test series (a manoeuvre, or a segment `<id>~<k>` of one) begins where the run "
        "crossed clean.vx_min, where an invalid stretch ended, or at the log's start, and the "
        "filters and the LSTM start from their initial state at its first sample. Here each "
        f"estimator's error in the first {window} of every series (evaluate.startup_s) beside "
        "its error in the rest of it, pooled over the test set: RMSE over all the samples of "
        "that part together, ME the largest error among them (deg, against the reference); "
        "ratio: start-up RMSE / rest RMSE. A series shorter than the window counts wholly as "
        "start-up: n series gives all the series, in brackets those that last past the window."
        + (
            " Rows marked causal: the networks and hybrids retrained for the deployable "
            "protocol (the filters' rows hold under both)."
            if causal
            else ""
        ),
        "",
        "| Estimator | start-up RMSE [deg] | rest RMSE [deg] | ratio | start-up ME [deg] "
        "| rest ME [deg] | n series (past the window) | seconds, start-up / rest |",
        "|---" * 8 + "|",
    ]
    for name, errors in startup.items():
        lines.append(_startup_row(label(name), errors))
        if name in causal:
            lines.append(_startup_row(f"{label(name)}, causal", causal[name]))
    lines.append("")
    return "\n".join(lines)
