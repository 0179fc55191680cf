"""`EvaluationResult`: the evaluation of the available estimators on a test set, and the
reports it says of itself (metrics, details, power, kpi_tables.md, findings.md).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import pandas as pd

from pipeline import evidence, kpi, robust, schema
from pipeline.ablation import AblationRow, ablation_markdown
from pipeline.evaluate.settings import EvaluateSettings
from pipeline.reporting import (
    figures,
    findings,
    powered_tables,
    protocol,
    robust_tables,
    tables,
    truth_tables,
)
from pipeline.scoring import ScoredPredictions
from pipeline.startup import StartupErrors


@dataclass
class EvaluationResult:
    """The evaluation of the available estimators on a test set, and its reports."""

    settings: EvaluateSettings
    seed: int
    skipped: dict[str, str]  # estimator -> why it was not evaluated
    scored: ScoredPredictions
    summary: kpi.KpiSummary
    uncertainty: dict[str, dict[str, Any]]
    n_manoeuvres_nl: int  # test manoeuvres with samples in the non-linear range
    plots: figures.PlotSet
    # the same estimators on the held-out powered test campaign, where the data has one
    powered: EvaluationResult | None = None
    budget: tuple[str, ...] = ()  # what the numbers rest on, for findings.md (budget_lines)
    # reports/seeds.json: each searched network's seeds on the test set (seed_test_kpis)
    seeds: dict[str, dict[str, Any]] = field(default_factory=dict)
    # the same test set with every network at its s-th seed, s below the smallest number of
    # seeds of any network (manoeuvre-only bootstraps): the claims' verdicts seed by seed
    per_seed: tuple[kpi.KpiSummary, ...] = ()
    # the protocol the claims are decided under (findings.PROTOCOLS): the paper's zero-phase
    # input low-pass, or the deployable causal one (pipeline/evaluate/causal.py)
    decided_under: str = findings.ZERO_PHASE
    # the KPIs against the simulator's noise-free beta; None where the data has none
    truth: evidence.TruthResult | None = None
    # the hybrids beside their fused candidate and the smoothing control of its network
    controls: evidence.ControlResult | None = None
    # reports/causal_eval/protocol.json as written (pipeline.evaluate.causal), where it ran: each
    # rebuilt estimator's change under the deployable protocol (pipeline.reporting.protocol)
    protocol: dict[str, Any] | None = None
    # each estimator's first settings.startup_s of every test series against the rest of it
    # (pipeline.startup); None where the predictions were not at hand
    startup: dict[str, StartupErrors] | None = None
    # the same of the deployable protocol's rebuilt networks and hybrids (the filters' rows
    # above hold under both), set by pipeline.evaluate.causal for the zero-phase tables
    startup_causal: dict[str, StartupErrors] | None = None
    # the tuned filters with each sensor compensation taken out (pipeline.ablation); None
    # where it was not run (the causal protocol's own result, the powered test set)
    ablation: list[AblationRow] | None = None

    @property
    def estimators(self) -> tuple[str, ...]:
        return self.summary.estimators

    @property
    def per_manoeuvre(self) -> pd.DataFrame:
        return self.scored.per_manoeuvre

    def metrics(self) -> dict[str, dict[str, float]]:
        """reports/metrics.json: {estimator: {kpi: mean over manoeuvres}} (deg)."""
        return self.summary.metrics()

    def uncertainty_metrics(self) -> dict[str, dict[str, float]]:
        """reports/uncertainty.json: the flat interval metrics per estimator with a std, and
        the NEES consistency test (pipeline.consistency.summarise_uncertainty): ANEES, its
        chi-square bounds at the effective degrees of freedom anees_dof, and nees_consistent
        1.0 inside them, 0.0 outside (numbers only: the file is a DVC metric and feeds
        MLflow; the verdict's direction is anees against the bounds)."""
        out = {}
        for name, entry in self.uncertainty.items():
            if not entry.get("available"):
                continue
            lo, hi = entry["anees_bounds"]
            out[name] = {
                "coverage": entry["coverage"]["value"],
                "mean_width_deg": entry["mean_width"]["value"],
                "anees": entry["anees"]["value"],
                "anees_dof": entry["anees_dof"],
                "anees_lower_bound": lo,
                "anees_upper_bound": hi,
                "nees_consistent": float(entry["consistency"] == "consistent"),
            }
        return out

    def claim_verdicts(self) -> findings.ReportClaims:
        """The paper's claims, the hybrids' and the smoothing controls' with their verdicts,
        family-wise adjusted together (findings.report_claims)."""
        return findings.report_claims(
            self.summary,
            per_seed=self.per_seed,
            controls=self.controls,
            min_manoeuvres=self.settings.min_test_manoeuvres,
            skipped=self.skipped,
            margin_pct=self.settings.equivalence_pct,
        )

    def power(self) -> dict[str, Any]:
        """reports/power.json: per test set (the split's test set; the powered test campaign,
        null without one) and contrast (and interaction) of the paper, the set's size and the
        minimum improvement detectable at `power` (mean over manoeuvres, %)."""
        powered = self.powered
        return {
            "test": kpi.power_table(self.summary, self.settings.power),
            schema.POWERED_TEST: (
                kpi.power_table(powered.summary, self.settings.power) if powered else None
            ),
        }

    def metrics_powered(self) -> dict[str, dict[str, float]]:
        """reports/metrics_powered.json: metrics.json's schema on the powered test campaign
        (empty without one)."""
        return self.powered.metrics() if self.powered else {}

    def details(self, plot_files: Sequence[str]) -> dict[str, Any]:
        """reports/kpi_details.json, given where the figures were written."""
        decided = self.claim_verdicts()
        return {
            **self.summary.as_dict(),
            "findings": decided.paper,
            "hybrid_findings": decided.hybrid,
            "family_wise": decided.as_dict(),
            "uncertainty": self.uncertainty,
            "interval_confidence": self.settings.interval_confidence,
            "skipped": self.skipped,
            "robust": robust.robust_summary(self.per_manoeuvre, self.summary),
            "plots": self.plots.summary(plot_files),
            "ay_nl": self.settings.ay_nl,
            "n_manoeuvres_nl": self.n_manoeuvres_nl,
            "truth": self.truth_details(),
            "hybrid_controls": self.controls.as_dict() if self.controls else None,
            "startup": self.startup_details(),
            "ablation": [r.as_dict() for r in self.ablation] if self.ablation is not None else None,
        }

    def startup_details(self) -> dict[str, Any] | None:
        """kpi_details.json's `startup`: the window and each estimator's two parts, under the
        zero-phase protocol and (the rebuilt estimators) the causal one."""
        if self.startup is None:
            return None
        causal = self.startup_causal
        return {
            "startup_s": self.settings.startup_s,
            "estimators": {n: e.as_dict() for n, e in self.startup.items()},
            "causal": {n: e.as_dict() for n, e in causal.items()} if causal is not None else None,
        }

    def truth_details(self) -> dict[str, Any]:
        """kpi_details.json's `truth`: the test set's (and the powered test campaign's) KPIs
        against the simulator's noise-free beta, or why there are none."""
        out = self.truth.as_dict() if self.truth else evidence.absent_truth()
        if self.powered is not None:
            powered = self.powered.truth
            out[schema.POWERED_TEST] = powered.as_dict() if powered else evidence.absent_truth()
        return out

    def kpi_tables_markdown(self, causal_run: bool = False) -> str:
        """reports/kpi_tables.md: the paper's tables (with the causal protocol's numbers beside
        the zero-phase ones where protocol.json was read), the powered test campaign's beside
        them where there is one, the KPIs against the truth, the start-up window (with the
        causal protocol's rows, so only here), then the robust summaries. `causal_run`: this
        result is the causal protocol's own (reports/causal_eval/kpi_tables.md), which has no
        start-up section."""
        causal = protocol.CausalNumbers.from_payload(self.protocol) if self.protocol else None
        text = tables.kpi_tables_markdown(
            self.summary,
            self.settings.ay_nl,
            self.skipped,
            self.n_manoeuvres_nl,
            self.uncertainty,
            self.settings.interval_confidence,
            seeds=self.seeds,
            controls=self.controls,
            causal=causal,
            causal_run=causal_run,
        )
        if self.powered:
            text += "\n" + powered_tables.side_by_side_markdown(self.summary, self.powered.summary)
        text += "\n" + truth_tables.truth_markdown(
            self.truth, self.powered.truth if self.powered else None, self.powered is not None
        )
        if self.startup is not None and not causal_run:
            text += "\n" + tables.startup_markdown(
                self.startup, self.settings.startup_s, self.startup_causal
            )
        if self.ablation is not None and not causal_run:
            text += "\n" + ablation_markdown(self.ablation)
        text += "\n" + robust_tables.robust_tables_markdown(self.per_manoeuvre, self.summary)
        return text

    def findings_markdown(self) -> str:
        """reports/findings.md."""
        text = findings.findings_markdown(
            self.summary,
            self.skipped,
            self.plots.observations(),
            self.uncertainty,
            min_manoeuvres=self.settings.min_test_manoeuvres,
            interval_confidence=self.settings.interval_confidence,
            margin_pct=self.settings.equivalence_pct,
            power=self.settings.power,
            powered=self.powered.summary if self.powered else None,
            budget=self.budget,
            truth=self.truth,
            controls=self.controls,
            powered_controls=self.powered.controls if self.powered else None,
            per_seed=self.per_seed,
            powered_per_seed=self.powered.per_seed if self.powered else (),
            protocol=self.decided_under,
        )
        if self.protocol is not None:
            text += "\n" + protocol.protocol_findings(self.protocol)
        return text
