"""reports/findings.md: each conclusion of the paper, whether it holds on this data, with
numbers; the hybrids' goal and how honest every estimator's uncertainty is."""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from pipeline import evidence
from pipeline.kpi import KpiSummary
from pipeline.metrics import KPIS
from pipeline.reporting.claims import (
    CLAIMS,
    CLOSE_PCT,
    CONTROL_LEANS,
    HYBRID_CLAIMS,
    MIXED,
    PAPER_LEANS,
    TOO_FEW,
    VERDICTS,
    check_claims,
    family_wise,
    involves_networks,
    is_filter,
    verdict_word,
)
from pipeline.reporting.hybrid_tables import measured_response_text
from pipeline.reporting.paper import KPI_LABELS, label, uncertainty_source

# the protocols a findings report decides its claims under (stages/evaluate.py: the paper's;
# pipeline/evaluate/causal.py: the deployable one)
ZERO_PHASE = "zero_phase"
CAUSAL = "causal"
PROTOCOLS = {
    ZERO_PHASE: "the paper's protocol (networks' inputs low-passed zero-phase: future samples)",
    CAUSAL: "the deployable protocol (networks' inputs low-passed causally)",
}


@dataclass(frozen=True)
class ReportClaims:
    """The claims of one test set's findings, adjusted together (claims.family_wise): the
    paper's, the hybrids' (those that ran) and the smoothing controls'; m decisions at
    family-wise level alpha."""

    paper: list[dict[str, Any]]
    hybrid: list[dict[str, Any]]
    controls: list[dict[str, Any]]
    m: int
    alpha: float

    def as_dict(self) -> dict[str, Any]:
        """kpi_details.json's `family_wise`: the method, m, alpha and every decision."""
        decisions = [
            {
                "claim": r["claim"],
                "source": r["source"],
                "kpi": row["kpi"],
                "p": row["p"],
                "p_holm": row["p_holm"],
                "verdict": row["verdict"],
                "unadjusted": row["unadjusted"],
            }
            for r in (*self.paper, *self.hybrid, *self.controls)
            for row in r.get("kpis", [])
            if math.isfinite(row["p_holm"])
        ]
        return {"method": "holm", "alpha": self.alpha, "m": self.m, "decisions": decisions}


def report_claims(
    summary: KpiSummary,
    per_seed: Sequence[KpiSummary] = (),
    controls: evidence.ControlResult | None = None,
    min_manoeuvres: int = 0,
    skipped: Mapping[str, str] | None = None,
    margin_pct: float = CLOSE_PCT,
) -> ReportClaims:
    """Every claim of a findings report on one test set, decided (two-level interval where
    `summary` resampled seeds, verdicts seed by seed from `per_seed`) and family-wise adjusted
    at alpha = 1 - the summary's confidence."""
    kwargs = {
        "min_manoeuvres": min_manoeuvres,
        "skipped": skipped,
        "margin_pct": margin_pct,
        "per_seed": per_seed,
    }
    paper = check_claims(summary, **kwargs)
    hybrid = [
        r
        for r in check_claims(summary, claims=HYBRID_CLAIMS, **kwargs)
        if r["overall"] not in ("not evaluated", "not applicable")
    ]
    has_controls = controls is not None and controls.summary is not None
    control = list(controls.verdicts) if has_controls else []
    alpha = 1.0 - summary.confidence
    (paper, hybrid, control), m = family_wise(
        [paper, hybrid, control], alpha, margin_pct, [PAPER_LEANS, PAPER_LEANS, CONTROL_LEANS]
    )
    return ReportClaims(paper, hybrid, control, m, alpha)


def _fmt_pct(interval: Mapping[str, float]) -> str:
    if not math.isfinite(interval["lo"]):
        return f"{interval['value']:+.1f} %"
    text = f"{interval['value']:+.1f} % [{interval['lo']:+.1f}, {interval['hi']:+.1f}]"
    mde = interval.get("mde_pct")
    if mde is not None and math.isfinite(mde):
        text += f", detectable {mde:.1f} %"
    return text


def _fmt_p(row: Mapping[str, object]) -> str:
    p, p_holm = row.get("p", math.nan), row.get("p_holm", math.nan)
    if not math.isfinite(p):
        return ""
    return f"; p {p:.2g}, Holm p {p_holm:.2g}" if math.isfinite(p_holm) else f"; p {p:.2g}"


def seed_count_text(words: Sequence[str], n_seeds: int) -> str:
    """How many of the seeds gave each verdict word, e.g. "holds on 4 of 5 seeds, not decided
    on 1" (a claim whose KPIs differ on one seed is "mixed" there)."""
    counts = Counter(verdict_word(w) for w in words)
    order = [w for w in (*VERDICTS, MIXED) if w in counts] + sorted(
        w for w in counts if w not in (*VERDICTS, MIXED)
    )
    parts = [f"{w} on {counts[w]}" for w in order]
    return f"{parts[0]} of {n_seeds} seeds" + "".join(f", {p}" for p in parts[1:])


def _rests_on(result: Mapping[str, object], protocol: str) -> str:
    """What a claim's verdict rests on beyond the manoeuvres: the seeds it resampled (and how
    it fared on each), and the protocol of the networks' inputs."""
    if not involves_networks(result):
        return "Filters only: nothing retrained, the same under either protocol."
    seeds = result.get("seeds") or {}
    # the networks and hybrids compared without seeds of their own (a hybrid keeps only its
    # shipped network: docs/evaluation.md)
    fixed = [label(n) for n in result.get("estimators", ()) if n not in seeds and not is_filter(n)]
    if seeds:
        counts = ", ".join(f"{label(n)} {k}" for n, k in seeds.items())
        without = f"; {', '.join(fixed)} without seeds, not resampled" if fixed else ""
        text = f"Seeds ({counts}; resampled in the intervals{without})"
        if result.get("seed_overall"):
            words = result["seed_overall"]
            text += ": " + seed_count_text(words, len(words))
    else:
        text = f"Seeds: none on disk for {', '.join(fixed)}, not resampled"
    return f"{text}. Decided under {PROTOCOLS[protocol]}."


def _claim_lines(
    n: int, result: Mapping[str, object], m: int | None = None, protocol: str = ZERO_PHASE
) -> list[str]:
    """One claim: the headline (the family-wise adjusted verdict where `m` is given), what it
    rests on, then one line per KPI."""
    lines: list[str] = []
    lines.append(f"## {n}. {result['claim']}: **{result['overall']}**")
    lines.append("")
    if "kpis" not in result:
        why = "; ".join(result.get("reasons") or ()) or "they did not run"
        lines += [f"The estimators of '{result['source']}' did not all run: {why}.", ""]
        return lines
    if m is not None:
        lines += [
            f"Family-wise adjusted (Holm, m = {m}): {result['overall']}; unadjusted: "
            f"{result['unadjusted_overall']}. {_rests_on(result, protocol)}",
            "",
        ]
    for row in result["kpis"]:
        paper = row["paper_pct"]
        paper_txt = f"; paper's tables {paper:+.1f} %" if paper is not None else ""
        kpi_label = KPI_LABELS[row["kpi"]]
        tail = _fmt_p(row) + f": {row['verdict']}"
        extra = []
        if "unadjusted" in row and row["unadjusted"] != row["verdict"]:
            extra.append(f"unadjusted: {row['unadjusted']}")
        if "seed_verdicts" in row:
            extra.append(seed_count_text(row["seed_verdicts"], len(row["seed_verdicts"])))
        if extra:
            tail += f" ({'; '.join(extra)})"
        if "candidate" in row:
            cand, base = label(row["candidate"]), label(row["baseline"])
            lines.append(
                f"- {kpi_label}: {cand} {row['candidate_value']:.3f} vs {base} "
                f"{row['baseline_value']:.3f} deg, improvement {_fmt_pct(row['pct'])}"
                f"{paper_txt}{tail}"
            )
        else:
            lines.append(
                f"- {kpi_label}: {row['first_pct']:+.1f} % vs {row['second_pct']:+.1f} %, "
                f"difference {_fmt_pct(row['pct']).replace(' %', ' points')}"
                f"{paper_txt.replace('%', 'points')}{tail}"
            )
    lines.append("")
    return lines


def _resolution(summary: KpiSummary, decided: ReportClaims) -> list[str]:
    """A warning where the bootstrap is too coarse for Holm's first step: no p-value of B
    resamples is below 2 / (B + 1), and the smallest must be <= alpha / m."""
    smallest = 2.0 / (summary.n_resamples + 1.0)
    if not decided.m or smallest <= decided.alpha / decided.m:
        return []
    return [
        f"**Too few resamples for the adjustment**: with {summary.n_resamples} "
        f"(evaluate.bootstrap_resamples) the smallest p-value is {smallest:.2g}, and Holm's "
        f"first step needs p <= {decided.alpha:g} / {decided.m} = "
        f"{decided.alpha / decided.m:.2g}: no claim can be decided after the adjustment; the "
        f"unadjusted verdicts are beside them.",
        "",
    ]


def _cell(result: Mapping[str, object]) -> str:
    adjusted = str(result["overall"])
    unadjusted = result.get("unadjusted_overall")
    if unadjusted is None or unadjusted == adjusted:
        return adjusted
    return f"{adjusted} (unadjusted: {unadjusted})"


def _both_sets(test: ReportClaims, powered: ReportClaims, n_t: int, n_p: int) -> list[str]:
    """Each claim's adjusted verdict on the split's test set and on the powered test campaign,
    each set its own family."""
    by_claim = {(r["claim"], r["source"]): r for r in (*powered.paper, *powered.hybrid)}
    rows = [
        (r["claim"], _cell(r), _cell(by_claim[(r["claim"], r["source"])]))
        for r in (*test.paper, *test.hybrid)
        if (r["claim"], r["source"]) in by_claim
    ]
    lines = [
        "# Both test sets",
        "",
        f"Each claim's verdict on the test set ({n_t} manoeuvres, the paper's composition) and on "
        f"the powered test campaign ({n_p}, simulated independently, used by nothing but "
        f"evaluate), family-wise adjusted within each set (Holm, m = {test.m} and {powered.m}), "
        f"the unadjusted verdict in brackets where it differs; kpi_tables.md has the KPIs side "
        f"by side, reports/power.json what each set can detect.",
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
    per_seed: Sequence[KpiSummary] = (),
    powered_per_seed: Sequence[KpiSummary] = (),
    protocol: str = ZERO_PHASE,
) -> str:
    """reports/findings.md: each conclusion of the paper, whether it holds here, with numbers;
    the hybrids' goal, whether they add more than smoothing their network (`controls`, on the
    test set and the powered test campaign), how much of each KPI is the reference's noise
    (`truth`) and the honesty of every estimator's uncertainty when available.

    Every verdict is family-wise adjusted (report_claims: Holm over the test set's decisions,
    the powered campaign's its own family); `per_seed` gives each claim's verdicts seed by
    seed; `protocol` (PROTOCOLS) is the protocol the claims are decided under."""
    conf = int(round(100 * summary.confidence))
    kwargs = {"min_manoeuvres": min_manoeuvres, "skipped": skipped, "margin_pct": margin_pct}
    decided = report_claims(summary, per_seed, controls, **kwargs)
    seeded = ", ".join(f"{label(n)} {k}" for n, k in summary.seeds.items())
    lines = [
        "# Findings: do the paper's conclusions hold on this data?",
        "",
        f"Test set of {len(summary.manoeuvres)} manoeuvres, KPIs as the mean over manoeuvres "
        f"(deg). Improvement = (baseline - candidate) / baseline, positive when the candidate "
        f"is better, the form of the paper's percentages; [{conf} % paired bootstrap interval "
        f"over manoeuvres"
        + (
            f" and, for every network trained with several seeds, over its seeds ({seeded}): "
            f"the two-level interval, the point estimate the shipped network's"
            if seeded
            else ""
        )
        + f"]. Verdicts: 'holds' / 'reversed' when the interval excludes zero in "
        f"/ against the paper's direction; 'equivalent' when the whole interval lies within "
        f"+-{margin_pct:g} % (evaluate.equivalence_pct); 'not decided' otherwise, with the "
        f"direction the point estimate leans to; '{TOO_FEW}' below {min_manoeuvres} "
        f"(evaluate.min_test_manoeuvres). The headline verdict (bold) is family-wise adjusted: "
        f"Holm over all m = {decided.m} KPI-level decisions of this report (the numbered "
        f"claims), at {100 - conf} % family-wise error, each decision with the bootstrap "
        f"p-value of its conclusion; the unadjusted verdict is beside it, named so (on a KPI's "
        f"line where it differs). 'Seeds' "
        f"counts the verdicts (unadjusted, over manoeuvres) with every network at its first, "
        f"second, ... seed. docs/evaluation.md says how to read all this. "
        f"'Detectable' is the smallest true improvement this "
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
    lines += _resolution(summary, decided)
    for n, result in enumerate(decided.paper, start=1):
        lines += _claim_lines(n, result, decided.m, protocol)
    if decided.hybrid:
        lines += [
            "# Beyond the paper: hybrid estimators",
            "",
            "The goal: a hybrid better than every other estimator on all four KPIs, the interval "
            "of the difference excluding zero.",
            "",
        ]
        for n, result in enumerate(decided.hybrid, start=len(CLAIMS) + 1):
            lines += _claim_lines(n, result, decided.m, protocol)
    powered_decided = (
        report_claims(powered, powered_per_seed, powered_controls, **kwargs)
        if powered is not None
        else None
    )
    if controls is not None and controls.summary is not None:
        lines += control_findings(
            controls,
            powered_controls,
            len(CLAIMS) + len(decided.hybrid),
            decided,
            powered_decided,
            protocol,
        )
    if powered_decided is not None:
        lines += _both_sets(
            decided, powered_decided, len(summary.manoeuvres), len(powered.manoeuvres)
        )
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
    decided: ReportClaims | None = None,
    powered_decided: ReportClaims | None = None,
    protocol: str = ZERO_PHASE,
) -> list[str]:
    """Whether each hybrid, and its network-informed UKF, beats its network merely smoothed
    (pipeline.evidence): the claims with their verdicts, on the powered test campaign too,
    family-wise adjusted with the rest of their set's claims (`decided`, `powered_decided`;
    None: the controls of that set are their own family)."""
    if decided is None:
        decided = report_claims(controls.summary, controls=controls)
    if powered is not None and powered.summary is not None and powered_decided is None:
        powered_decided = report_claims(powered.summary, controls=powered)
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
    for n, result in enumerate(decided.controls, start=numbered_from + 1):
        lines += _claim_lines(n, result, decided.m, protocol)
    if powered_decided is not None:
        lines += ["On the powered test campaign (family-wise adjusted within it):", ""]
        for result in powered_decided.controls:
            lines.append(f"- {result['claim']}: **{_cell(result)}**")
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
