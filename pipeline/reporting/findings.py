"""reports/findings.md: each conclusion of the paper, whether it holds on this data, with
numbers; the hybrids' goal and how honest every estimator's uncertainty is."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

from pipeline import evidence
from pipeline.kpi import KPIS, KpiSummary
from pipeline.reporting.claims import CLAIMS, CLOSE_PCT, HYBRID_CLAIMS, TOO_FEW, check_claims
from pipeline.reporting.paper import KPI_LABELS, label, uncertainty_source
from pipeline.reporting.tables import measured_response_text


def _fmt_pct(interval: Mapping[str, float]) -> str:
    if not math.isfinite(interval["lo"]):
        return f"{interval['value']:+.1f} %"
    text = f"{interval['value']:+.1f} % [{interval['lo']:+.1f}, {interval['hi']:+.1f}]"
    mde = interval.get("mde_pct")
    if mde is not None and math.isfinite(mde):
        text += f", detectable {mde:.1f} %"
    return text


def _claim_lines(n: int, result: Mapping[str, object]) -> list[str]:
    lines: list[str] = []
    lines.append(f"## {n}. {result['claim']}: **{result['overall']}**")
    lines.append("")
    if "kpis" not in result:
        why = "; ".join(result.get("reasons") or ()) or "they did not run"
        lines += [f"The estimators of '{result['source']}' did not all run: {why}.", ""]
        return lines
    for row in result["kpis"]:
        paper = row["paper_pct"]
        paper_txt = f"; paper's tables {paper:+.1f} %" if paper is not None else ""
        kpi_label = KPI_LABELS[row["kpi"]]
        if "candidate" in row:
            cand, base = label(row["candidate"]), label(row["baseline"])
            lines.append(
                f"- {kpi_label}: {cand} {row['candidate_value']:.3f} vs {base} "
                f"{row['baseline_value']:.3f} deg, improvement {_fmt_pct(row['pct'])}"
                f"{paper_txt}: {row['verdict']}"
            )
        else:
            lines.append(
                f"- {kpi_label}: {row['first_pct']:+.1f} % vs {row['second_pct']:+.1f} %, "
                f"difference {_fmt_pct(row['pct']).replace(' %', ' points')}"
                f"{paper_txt.replace('%', 'points')}: {row['verdict']}"
            )
    lines.append("")
    return lines


def _both_sets(
    test: KpiSummary,
    powered: KpiSummary,
    min_manoeuvres: int,
    skipped: Mapping[str, str] | None,
    margin_pct: float,
) -> list[str]:
    """Each claim's verdict on the split's test set and on the powered test campaign."""
    kwargs = {"min_manoeuvres": min_manoeuvres, "skipped": skipped, "margin_pct": margin_pct}
    rows = []
    for claims in (CLAIMS, HYBRID_CLAIMS):
        on_test = check_claims(test, claims=claims, **kwargs)
        on_powered = check_claims(powered, claims=claims, **kwargs)
        rows += [
            (a["claim"], a["overall"], b["overall"])
            for a, b in zip(on_test, on_powered, strict=True)
        ]
    n_t, n_p = len(test.manoeuvres), len(powered.manoeuvres)
    lines = [
        "# Both test sets",
        "",
        f"Each claim's verdict on the test set ({n_t} manoeuvres, the paper's composition) and on "
        f"the powered test campaign ({n_p}, simulated independently, used by nothing but "
        f"evaluate); kpi_tables.md has the KPIs side by side, reports/power.json what each set "
        f"can detect.",
        "",
        f"| claim | test set ({n_t}) | powered ({n_p}) |",
        "|---|---|---|",
    ]
    lines += [f"| {claim} | {a} | {b} |" for claim, a, b in rows]
    return [*lines, ""]


def uncertainty_findings(
    uncertainty: Mapping[str, Mapping[str, object]], interval_pct: int = 95
) -> list[str]:
    """One line per estimator: how honest its stated standard deviation is on the test set."""
    out = []
    for name, entry in uncertainty.items():
        if not entry.get("available"):
            out.append(f"- {label(name)}: no uncertainty")
            continue
        cov = entry["coverage"]
        lo, hi = entry["anees_bounds"]
        out.append(
            f"- {label(name)} ({uncertainty_source(name)}): its {interval_pct} % interval covers "
            f"{100 * cov['value']:.1f} % of the test samples "
            f"[{100 * cov['lo']:.1f}, {100 * cov['hi']:.1f}], mean width "
            f"{entry['mean_width']['value']:.3f} deg; ANEES {entry['anees']['value']:.3g} "
            f"(chi-square bounds [{lo:.2f}, {hi:.2f}] at {entry['anees_dof']:.0f} effective "
            f"degrees of freedom): {entry['consistency']}"
        )
    return out


def findings_markdown(
    summary: KpiSummary,
    skipped: Mapping[str, str] | None = None,
    extra: Sequence[str] = (),
    uncertainty: Mapping[str, Mapping[str, object]] | None = None,
    min_manoeuvres: int = 0,
    interval_confidence: float = 0.95,
    margin_pct: float = CLOSE_PCT,
    power: float = 0.8,
    budget: Sequence[str] = (),
    powered: KpiSummary | None = None,
    truth: evidence.TruthResult | None = None,
    controls: evidence.ControlResult | None = None,
    powered_controls: evidence.ControlResult | None = None,
) -> str:
    """reports/findings.md: each conclusion of the paper, whether it holds here, with numbers;
    the hybrids' goal, whether they add more than smoothing their network (`controls`, on the
    test set and the powered test campaign), how much of each KPI is the reference's noise
    (`truth`) and the honesty of every estimator's uncertainty when available."""
    conf = int(round(100 * summary.confidence))
    lines = [
        "# Findings: do the paper's conclusions hold on this data?",
        "",
        f"Test set of {len(summary.manoeuvres)} manoeuvres, KPIs as the mean over manoeuvres "
        f"(deg). Improvement = (baseline - candidate) / baseline, positive when the candidate "
        f"is better, the form of the paper's percentages; [{conf} % paired bootstrap interval "
        f"over manoeuvres]. Verdicts: 'holds' / 'reversed' when the interval excludes zero in "
        f"/ against the paper's direction; 'equivalent' when the whole interval lies within "
        f"+-{margin_pct:g} % (evaluate.equivalence_pct); 'not decided' otherwise, with the "
        f"direction the point estimate leans to; '{TOO_FEW}' below {min_manoeuvres} "
        f"(evaluate.min_test_manoeuvres). 'Detectable' is the smallest true improvement this "
        f"test set finds with {100 * power:.0f} % power (reports/power.json): a 'not decided' "
        f"with a large detectable difference says the test set is too small, not that the "
        f"estimators are alike. A group (data-driven, model-based) is represented by its best "
        f"estimator on each KPI, chosen anew in every resample. 'Close' claims hold when the "
        f"interval lies within +-{margin_pct:g} %. The paper's "
        f"figures are recomputed from its Tables 1 and 2; its text quotes a few that differ "
        f"(UKF vs EKF: 12.1 % on RMSE_nl and 21.8 % on ME_nl, where the tables give 13.0 % and "
        f"16.0 %).",
        "",
    ]
    if budget:
        lines += ["What these numbers rest on:", "", *[f"- {b}" for b in budget], ""]
    if len(summary.manoeuvres) < min_manoeuvres:
        lines += [
            f"**{TOO_FEW.capitalize()}**: {len(summary.manoeuvres)} test manoeuvres, fewer than "
            f"the {min_manoeuvres} (evaluate.min_test_manoeuvres) below which a bootstrap over "
            f"manoeuvres cannot bound a difference. The numbers are shown; no claim is decided.",
            "",
        ]
    for n, result in enumerate(
        check_claims(
            summary, min_manoeuvres=min_manoeuvres, skipped=skipped, margin_pct=margin_pct
        ),
        start=1,
    ):
        lines += _claim_lines(n, result)
    hybrid_results = [
        r
        for r in check_claims(
            summary,
            claims=HYBRID_CLAIMS,
            min_manoeuvres=min_manoeuvres,
            skipped=skipped,
            margin_pct=margin_pct,
        )
        if r["overall"] not in ("not evaluated", "not applicable")
    ]
    if hybrid_results:
        lines += [
            "# Beyond the paper: hybrid estimators",
            "",
            "The goal: a hybrid better than every other estimator on all four KPIs, the interval "
            "of the difference excluding zero.",
            "",
        ]
        for n, result in enumerate(hybrid_results, start=len(CLAIMS) + 1):
            lines += _claim_lines(n, result)
    if controls is not None and controls.summary is not None:
        lines += control_findings(controls, powered_controls, len(CLAIMS) + len(hybrid_results))
    if powered is not None:
        lines += _both_sets(summary, powered, min_manoeuvres, skipped, margin_pct)
    lines += truth_findings(truth)
    if uncertainty:
        interval_pct = int(round(100 * interval_confidence))
        lines += ["# Uncertainty", "", *uncertainty_findings(uncertainty, interval_pct), ""]
    if extra:
        lines += ["## Other observations", "", *[f"- {e}" for e in extra], ""]
    if skipped:
        lines += ["## Estimators not evaluated", ""]
        lines += [f"- {label(n)}: {why}" for n, why in skipped.items()]
        lines.append("")
    return "\n".join(lines)


def control_findings(
    controls: evidence.ControlResult,
    powered: evidence.ControlResult | None,
    numbered_from: int,
) -> list[str]:
    """Whether each hybrid, and its network-informed UKF, beats its network merely smoothed
    (pipeline.evidence): the claims with their verdicts, on the powered test campaign too."""
    lines = [
        "# Beyond the paper: does the hybrid add more than smoothing?",
        "",
        "A filter that follows a noisy network only partly is also a low-pass of it. The "
        "control: the hybrid's network through a causal first-order low-pass at the "
        "network-informed UKF's measured bandwidth (the -3 dB of its response to a step in its "
        "network input; Table 3 in kpi_tables.md gives the gain and cut-off). A claim that "
        "holds: the hybrid adds more than smoothing.",
        "",
    ]
    for hybrid, setting in controls.settings.items():
        measured = setting["measured"]
        lines += [
            f"{label(hybrid)}: a {measured['step_deg']:g} deg step in "
            f"{label(setting['network'])}'s beta moves the network-informed UKF with "
            f"{measured_response_text(measured)}; the control's low-pass has its -3 dB at "
            f"{setting['median_cutoff_hz']:.2f} Hz ({setting['bandwidth_from']}).",
            "",
        ]
    for n, result in enumerate(controls.verdicts, start=numbered_from + 1):
        lines += _claim_lines(n, result)
    if powered is not None and powered.summary is not None:
        lines += ["On the powered test campaign:", ""]
        for result in powered.verdicts:
            lines.append(f"- {result['claim']}: **{result['overall']}**")
        lines.append("")
    for hybrid, why in controls.skipped.items():
        lines += [f"No smoothing control for {label(hybrid)}: {why}.", ""]
    return lines


def truth_findings(truth: evidence.TruthResult | None) -> list[str]:
    """How much of each KPI is the reference's noise: the KPIs against the simulator's
    noise-free beta beside those against the reference (kpi_tables.md has the table)."""
    lines = ["# Against the simulator's noise-free beta", ""]
    if truth is None:
        return [
            *lines,
            "Not available: the data carries no noise-free beta (a user's own logs have "
            "none); every KPI is against the reference alone.",
            "",
        ]
    ref = truth.summary.aggregates[evidence.REFERENCE_ROW]["mean"]
    share = truth.noise_share()
    spans = []
    for k in KPIS:
        values = [v[k] for v in share.values() if math.isfinite(v[k])]
        if values:
            spans.append(f"{KPI_LABELS[k]} {min(values):.0f} to {max(values):.0f} %")
    lines.append(
        f"- The optical reference itself is off the noise-free beta by RMSE "
        f"{ref['rmse'].value:.3f} deg (ME {ref['me'].value:.3f} deg). The part of each "
        f"estimator's KPI against the reference that is the reference's noise, (against the "
        f"reference - against the truth) / against the reference, over the estimators: "
        + "; ".join(spans)
        + "."
    )
    for name, by_kpi in share.items():
        cells = ", ".join(
            f"{KPI_LABELS[k]} {truth.reference[name][k]:.3f} -> "
            f"{truth.summary.aggregates[name]['mean'][k].value:.3f} ({by_kpi[k]:.0f} %)"
            for k in KPIS
            if math.isfinite(by_kpi[k])
        )
        lines.append(f"- {label(name)}: {cells}")
    lines.append("")
    return lines
