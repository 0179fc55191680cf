"""What the deployable (causal) protocol changes: each network and hybrid retrained on causally
low-passed inputs against the same estimator under the paper's zero-phase protocol, paired
over the same test manoeuvres, with the verdict words of the paper's claims. The filters
read the cleaned log and are causal under both protocols: they are the same estimator."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd

from pipeline import kpi
from pipeline.kpi import KPIS, Contrast, KpiSummary
from pipeline.reporting.claims import TOO_FEW, Claim, adjusted_verdict, decision_p, holm, verdict

CAUSAL = "@causal"
# the claim here is "the causal protocol costs accuracy": its direction is causal worse
LEANS = ("causal worse", "causal better")


def protocol_contrasts(names: Sequence[str]) -> list[Contrast]:
    """`<name>@causal vs <name>` for every name: negative diff is the causal one better."""
    return [Contrast(f"{n}{CAUSAL} vs {n}", (f"{n}{CAUSAL}",), (n,)) for n in names]


def protocol_summary(
    zero_phase: pd.DataFrame,
    causal: pd.DataFrame,
    names: Sequence[str],
    n_resamples: int,
    confidence: float,
    seed: int,
    power: float,
) -> KpiSummary:
    """The paired bootstrap of causal against zero-phase for `names`, from both protocols'
    per-manoeuvre tables on the same manoeuvres (evaluate's per_manoeuvre.csv schema)."""
    rows_zp = zero_phase[zero_phase["estimator"].isin(names)]
    rows_c = causal[causal["estimator"].isin(names)].assign(
        estimator=lambda t: t["estimator"] + CAUSAL
    )
    common = sorted(set(rows_zp["manoeuvre_id"]) & set(rows_c["manoeuvre_id"]))
    table = pd.concat([rows_zp, rows_c], ignore_index=True)
    table = table[table["manoeuvre_id"].isin(common)]
    return kpi.summarise(
        table,
        protocol_contrasts(names),
        [],
        n_resamples=n_resamples,
        confidence=confidence,
        seed=seed,
        power=power,
    )


def protocol_rows(
    summary: KpiSummary, names: Sequence[str], margin_pct: float, min_manoeuvres: int = 0
) -> list[dict]:
    """Per estimator and KPI: zero-phase and causal means (deg), the change in % of the
    zero-phase value with its interval, and the verdict on "the causal protocol costs
    accuracy" (holds: causal worse; reversed: causal better; equivalent within the margin;
    below `min_manoeuvres` test manoeuvres, as for the paper's claims, none).

    The rows are one family: `verdict` is Holm-adjusted over them at 1 - the summary's
    confidence (`p`, `p_holm`), `unadjusted` the verdict of the interval alone."""
    too_few = len(summary.manoeuvres) < min_manoeuvres
    out = []
    for name in names:
        source = f"{name}{CAUSAL} vs {name}"
        entry = summary.contrasts.get(source)
        if entry is None:
            continue
        for k in KPIS:
            pct = entry["mean"][k]["improvement_pct"]
            # improvement_pct > 0: causal better; the claim "causal is worse" wants < 0
            claim = Claim(f"{name}: causal costs accuracy", "", (k,), "worse")
            word = TOO_FEW if too_few else verdict(claim, pct, margin_pct, LEANS)
            reps = summary.replicates.get((source, "mean", k), np.array([]))
            p_values = kpi.bootstrap_p_values(reps, margin_pct)
            out.append(
                {
                    "estimator": name,
                    "kpi": k,
                    "zero_phase_deg": summary.aggregates[name]["mean"][k].value,
                    "causal_deg": summary.aggregates[f"{name}{CAUSAL}"]["mean"][k].value,
                    "change_pct": -pct["value"],
                    "change_pct_lo": -pct["hi"],
                    "change_pct_hi": -pct["lo"],
                    "unadjusted": word,
                    "p": float("nan") if too_few else decision_p("worse", word, p_values),
                }
            )
    alpha = 1.0 - summary.confidence
    for row, p_holm in zip(out, holm([r["p"] for r in out]), strict=True):
        row["p_holm"] = p_holm
        # the improvement's sign, as verdict() reads it: causal better is positive
        row["verdict"] = adjusted_verdict(
            "worse", row["unadjusted"], -row["change_pct"], p_holm, alpha, margin_pct, LEANS
        )
    return out


def _verdict_cell(row: Mapping[str, Any]) -> str:
    """The adjusted verdict, the unadjusted one beside it where it differs (protocol.json
    written before the adjustment has only the one)."""
    unadjusted = row.get("unadjusted", row["verdict"])
    if unadjusted == row["verdict"]:
        return str(row["verdict"])
    return f"{row['verdict']} (unadjusted: {unadjusted})"


def protocol_markdown(
    rows: Sequence[Mapping[str, Any]],
    group_delay_s: float,
    n_manoeuvres: int,
    filters: Sequence[str],
) -> str:
    """The table "zero-phase vs causal" and what it says, for kpi_tables.md of the causal run."""
    lines = [
        "## The deployable protocol: causal against zero-phase input filtering",
        "",
        f"The same {n_manoeuvres} test manoeuvres. The networks (and the hybrids' networks) "
        f"retrained with their search's champion configuration on inputs low-passed causally "
        f"(the same FIR forward only, group delay {group_delay_s * 1000:.0f} ms); "
        f"{', '.join(filters) or 'the filters'} read the cleaned log under both protocols "
        "and are the same estimators. Change = (causal - zero-phase) / zero-phase, mean over "
        "manoeuvres, 95 % paired bootstrap interval; verdict on 'the causal protocol costs "
        "accuracy' (holds: worse; reversed: better; equivalent: within the margin), "
        "family-wise adjusted over the rows of this table (Holm), the unadjusted verdict in "
        "brackets where it differs.",
        "",
        "| Estimator | KPI | zero-phase [deg] | causal [deg] | change [%] | verdict |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['estimator']} | {r['kpi']} | {r['zero_phase_deg']:.3f} | {r['causal_deg']:.3f} "
            f"| {r['change_pct']:+.1f} [{r['change_pct_lo']:+.1f}, {r['change_pct_hi']:+.1f}] "
            f"| {_verdict_cell(r)} |"
        )
    return "\n".join(lines) + "\n"


def protocol_payload(
    rows: Sequence[Mapping[str, Any]],
    group_delay_s: float,
    n_manoeuvres: int,
    filters: Sequence[str],
) -> dict[str, Any]:
    """reports/causal_eval/protocol.json: what evaluate reads back for its tables and findings."""
    return {
        "group_delay_s": group_delay_s,
        "n_manoeuvres": n_manoeuvres,
        "filters_unchanged": list(filters),
        "changes": [dict(r) for r in rows],
    }


def markdown_args(payload: Mapping[str, Any]) -> dict[str, Any]:
    """protocol_markdown's arguments from a protocol.json payload."""
    return {
        "rows": payload["changes"],
        "group_delay_s": payload["group_delay_s"],
        "n_manoeuvres": payload["n_manoeuvres"],
        "filters": payload["filters_unchanged"],
    }


def protocol_findings(payload: Mapping[str, Any]) -> str:
    """findings.md's section on what the causal protocol changes: per rebuilt estimator the
    RMSE and non-linear RMSE change with its verdict, and which way the paper's comparison of
    model-based and data-driven estimators moves."""
    rows = payload["changes"]
    lines = [
        "## What the deployable (causal) protocol changes",
        "",
        f"Networks and hybrids retrained on causally low-passed inputs (group delay "
        f"{payload['group_delay_s'] * 1000:.0f} ms), scored on the same "
        f"{payload['n_manoeuvres']} test manoeuvres; the filters are the same under both "
        "protocols. Verdicts on 'the causal protocol costs accuracy' (holds: worse; reversed: "
        "better; equivalent: within the margin), family-wise adjusted over the changes of all "
        "rebuilt estimators and KPIs (Holm), the unadjusted verdict in brackets where it "
        "differs; over manoeuvres, not the networks' seeds. The paper's claims decided under "
        "the causal protocol: reports/causal_eval/findings.md.",
        "",
    ]
    for name in dict.fromkeys(r["estimator"] for r in rows):
        own = {r["kpi"]: r for r in rows if r["estimator"] == name}
        parts = []
        for k in ("rmse", "rmse_nl"):
            if k in own:
                r = own[k]
                parts.append(
                    f"{k} {r['zero_phase_deg']:.3f} -> {r['causal_deg']:.3f} deg "
                    f"({r['change_pct']:+.1f} % [{r['change_pct_lo']:+.1f}, "
                    f"{r['change_pct_hi']:+.1f}]: {_verdict_cell(r)})"
                )
        lines.append(f"- **{name}**: " + "; ".join(parts))
    worse = sorted({r["estimator"] for r in rows if r["kpi"] == "rmse" and r["verdict"] == "holds"})
    lines += [
        "",
        f"RMSE worse under the causal protocol, decided: {', '.join(worse) or 'none'}. "
        "The filters, causal by construction, keep their numbers, so these changes are also "
        "how the data-driven and hybrid estimators' standing against the filters moves "
        "when all ten run as they would in a car.",
    ]
    return "\n".join(lines) + "\n"
