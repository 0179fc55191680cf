"""What the deployable (causal) protocol changes: each network and hybrid retrained on causally
low-passed inputs against the same estimator under the paper's zero-phase protocol, paired
over the same test manoeuvres, with the verdict words of the paper's claims. The filters
read the cleaned log and are causal under both protocols: they are the same estimator.

evaluate (pipeline.evaluate.causal) writes it to reports/causal_eval/protocol.json and hands
the same payload, as written, to the zero-phase tables, which read it as ``CausalNumbers`` to
put the causal KPIs beside the zero-phase ones."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from pipeline import kpi
from pipeline.contrasts import Contrast
from pipeline.kpi import KpiSummary
from pipeline.metrics import KPIS
from pipeline.reporting.claims import TOO_FEW, Claim, adjusted_verdict, decision_p, holm, verdict
from pipeline.reporting.paper import HYBRID, KPI_LABELS, label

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


def causal_kpis(
    summary: KpiSummary, names: Sequence[str]
) -> dict[str, dict[str, dict[str, dict[str, float]]]]:
    """Each rebuilt estimator's causal KPIs with their bootstrap intervals, {name: {aggregate:
    {kpi: {value, lo, hi}}}} (kpi_details.json's schema), from protocol_summary: its resamples
    are evaluate's (the same seed and manoeuvres), so these intervals are the ones the
    zero-phase values carry in reports/kpi_tables.md."""
    return {
        name: {
            agg: {k: iv.as_dict() for k, iv in by_kpi.items()}
            for agg, by_kpi in summary.aggregates[f"{name}{CAUSAL}"].items()
        }
        for name in names
        if f"{name}{CAUSAL}" in summary.aggregates
    }


def hybrid_contrasts(summary: KpiSummary) -> dict[str, dict[str, Any]]:
    """The causal run's "<hybrid> vs all others" contrasts (mean over manoeuvres), for the
    difference table under Table 3."""
    out = {}
    for hybrid in HYBRID:
        entry = summary.contrasts.get(f"{hybrid} vs all others")
        if entry is not None:
            out[f"{hybrid} vs all others"] = {"mean": entry["mean"]}
    return out


def _verdict_cell(row: Mapping[str, Any]) -> str:
    """The adjusted verdict, the unadjusted one beside it where it differs (protocol.json
    written before the adjustment has only the one)."""
    unadjusted = row.get("unadjusted", row["verdict"])
    if unadjusted == row["verdict"]:
        return str(row["verdict"])
    return f"{row['verdict']} (unadjusted: {unadjusted})"


def protocol_payload(
    rows: Sequence[Mapping[str, Any]],
    group_delay_s: float,
    n_manoeuvres: int,
    filters: Sequence[str],
    kpis: Mapping[str, Any] | None = None,
    contrasts: Mapping[str, Any] | None = None,
    confidence: float = 0.95,
) -> dict[str, Any]:
    """reports/causal_eval/protocol.json: what evaluate reads back for its tables and findings
    (`kpis`: causal_kpis; `contrasts`: hybrid_contrasts of the causal run)."""
    return {
        "group_delay_s": group_delay_s,
        "n_manoeuvres": n_manoeuvres,
        "confidence": confidence,
        "filters_unchanged": list(filters),
        "changes": [dict(r) for r in rows],
        "causal_kpis": dict(kpis or {}),
        "causal_contrasts": dict(contrasts or {}),
    }


def _nan_for_null(value: Any) -> Any:
    """JSON's null back to NaN (write_json writes NaN as null), through dicts and lists."""
    if value is None:
        return math.nan
    if isinstance(value, dict):
        return {k: _nan_for_null(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_nan_for_null(v) for v in value]
    return value


@dataclass(frozen=True)
class CausalNumbers:
    """protocol.json read back: what the tables of reports/kpi_tables.md show beside the
    zero-phase numbers. `kpis` holds the rebuilt estimators only; the filters (`filters`) are
    the same estimators under both protocols."""

    group_delay_s: float
    n_manoeuvres: int
    confidence: float
    filters: tuple[str, ...]
    changes: tuple[Mapping[str, Any], ...]
    # kpis[name][aggregate][kpi] -> {"value", "lo", "hi"} (deg)
    kpis: Mapping[str, Mapping[str, Mapping[str, Mapping[str, float]]]]
    # contrasts["<hybrid> vs all others"]["mean"][kpi] -> summarise's contrast entry
    contrasts: Mapping[str, Mapping[str, Any]]

    @classmethod
    def from_payload(cls, payload: Mapping[str, Any]) -> CausalNumbers:
        changes = tuple(_nan_for_null(dict(r)) for r in payload["changes"])
        kpis = payload.get("causal_kpis")
        if kpis is None:
            # a protocol.json from before the intervals were written: its means alone
            kpis = {}
            for r in changes:
                by_kpi = kpis.setdefault(r["estimator"], {}).setdefault("mean", {})
                by_kpi[r["kpi"]] = {"value": r["causal_deg"], "lo": math.nan, "hi": math.nan}
        return cls(
            group_delay_s=float(payload["group_delay_s"]),
            n_manoeuvres=int(payload["n_manoeuvres"]),
            confidence=float(payload.get("confidence", 0.95)),
            filters=tuple(payload["filters_unchanged"]),
            changes=changes,
            kpis=_nan_for_null(kpis),
            contrasts=_nan_for_null(payload.get("causal_contrasts") or {}),
        )

    def interval(self, name: str, aggregate: str, kpi_name: str) -> Mapping[str, float] | None:
        """A rebuilt estimator's causal KPI {value, lo, hi}, None where there is none."""
        return self.kpis.get(name, {}).get(aggregate, {}).get(kpi_name)

    def has(self, names: Sequence[str], aggregate: str = "mean") -> bool:
        """Whether any of `names` has a causal number of `aggregate` (a row worth showing)."""
        return any(self.interval(n, aggregate, k) is not None for n in names for k in KPIS)


def _pct(value: float) -> str:
    return f"{value + 0.0:+.1f}"  # + 0.0: an exact -0.0 (no change, negated) reads +0.0


def _change_cell(row: Mapping[str, Any]) -> str:
    if not math.isfinite(row["change_pct"]):
        return "n/a"
    text = _pct(row["change_pct"])
    if math.isfinite(row["change_pct_lo"]):
        text += f" [{_pct(row['change_pct_lo'])}, {_pct(row['change_pct_hi'])}]"
    return f"{text} {_verdict_cell(row)}"


def change_markdown(causal: CausalNumbers, causal_run: bool = False) -> str:
    """The section "causal against zero-phase": per rebuilt estimator and KPI the paired change
    of the deployable protocol with its interval and verdict; the two protocols' values
    themselves are in Tables 2 and 3 above it (`causal_run`: the causal ones; the zero-phase
    ones in reports/kpi_tables.md)."""
    conf = int(round(100 * causal.confidence))
    filters = ", ".join(label(f) for f in causal.filters) or "the filters"
    values = (
        "the causal values are in Tables 2 and 3, the zero-phase ones in reports/kpi_tables.md"
        if causal_run
        else "the zero-phase and causal values are in Tables 2 and 3"
    )
    lines = [
        "## The deployable protocol's cost: causal against zero-phase",
        "",
        f"The same {causal.n_manoeuvres} test manoeuvres; {values}. The networks (and the "
        "hybrids' networks) retrained with their search's champion configuration on inputs "
        "low-passed causally (the same FIR forward only, group delay "
        f"{causal.group_delay_s * 1000:.0f} ms); {filters} read the cleaned log under both "
        "protocols and are the same estimators. Change = (causal - zero-phase) "
        f"/ zero-phase in %, mean over manoeuvres, [{conf} % paired bootstrap interval], then "
        "the verdict on 'the causal protocol costs accuracy' (holds: causal worse; reversed: "
        "causal better; equivalent: within the margin).",
        "",
        "| Change [%] | " + " | ".join(KPI_LABELS[k] for k in KPIS) + " |",
        "|---" * (len(KPIS) + 1) + "|",
    ]
    for name in dict.fromkeys(r["estimator"] for r in causal.changes):
        own = {r["kpi"]: r for r in causal.changes if r["estimator"] == name}
        cells = [_change_cell(own[k]) if k in own else "n/a" for k in KPIS]
        lines.append(f"| {label(name)} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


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
