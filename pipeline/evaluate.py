"""The evaluate stage's library side. ``evaluate_estimators`` is its whole job on the test set:
load what is available, score it (pipeline.scoring), bootstrap the KPIs and uncertainties, decide the paper's
claims and draw the figures, as one ``EvaluationResult`` that says its own reports
(pipeline.reporting.write writes them).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pipeline import consistency, evidence, kpi, robust, schema
from pipeline.estimators import catalogue
from pipeline.estimators.registry import Estimator, model_path
from pipeline.metrics import KPIS, SEEDS_DIR, seed_spread
from pipeline.reporting import figures, findings, protocol, tables
from pipeline.schema import DataError, Manoeuvre
from pipeline.scoring import (  # re-exported: the evaluate stage's scoring
    PREDICTION_COLUMNS as PREDICTION_COLUMNS,
)
from pipeline.scoring import ScoredPredictions, load_available, run_estimators
from pipeline.scoring import predict_manoeuvre as predict_manoeuvre
from pipeline.scoring import score as score
from pipeline.scoring_pool import score_jobs
from pipeline.settings import SettingsError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class EvaluateSettings:
    """params.yaml `evaluate:` (read with pipeline.settings.from_params)."""

    estimators: tuple[str, ...]  # the user's selection, names of the estimator catalogue
    ay_nl: float  # m/s^2: |ay| at or above it is the non-linear range (_nl KPIs)
    bootstrap_resamples: int  # over test manoeuvres
    confidence: float  # of the bootstrap intervals
    hist_bin_deg: float  # Figs. 6 and 8
    interval_confidence: float  # the Gaussian interval whose coverage and width are reported
    min_test_manoeuvres: int  # below it findings.md decides no claim
    equivalence_pct: float  # an interval of the improvement within +- this: "equivalent"
    power: float  # of the minimum detectable differences in reports/power.json
    # processes that score the estimators and seeds (a count: no result depends on it)
    workers: int

    def __post_init__(self) -> None:
        unknown = [name for name in self.estimators if name not in catalogue.CATALOGUE]
        if unknown:
            raise SettingsError(
                f"params.yaml: evaluate.estimators: unknown estimator '{unknown[0]}' "
                f"(known: {', '.join(catalogue.ESTIMATORS)})"
            )
        coerced = {
            "estimators": tuple(self.estimators),
            "ay_nl": float(self.ay_nl),
            "bootstrap_resamples": int(self.bootstrap_resamples),
            "confidence": float(self.confidence),
            "hist_bin_deg": float(self.hist_bin_deg),
            "interval_confidence": float(self.interval_confidence),
            "min_test_manoeuvres": int(self.min_test_manoeuvres),
            "equivalence_pct": float(self.equivalence_pct),
            "power": float(self.power),
            "workers": int(self.workers),
        }
        for key, value in coerced.items():
            object.__setattr__(self, key, value)
        for key in ("confidence", "interval_confidence", "power"):
            if not 0.0 < getattr(self, key) < 1.0:
                raise SettingsError(
                    f"params.yaml: evaluate.{key} must lie in (0, 1), got {getattr(self, key)}"
                )
        for key in ("ay_nl", "hist_bin_deg", "bootstrap_resamples", "equivalence_pct", "workers"):
            if not getattr(self, key) > 0:
                raise SettingsError(f"params.yaml: evaluate.{key} must be > 0")

    def mlflow_params(self, seed: int) -> dict[str, Any]:
        """The settings as MLflow params (the selection as one comma-separated string)."""
        values = {k: getattr(self, k) for k in self.__dataclass_fields__}
        return {**values, "seed": seed, "estimators": ",".join(self.estimators)}


def _finite(metrics: Mapping[str, float]) -> dict[str, float]:
    # MLflow's compare view and SQLite store cope badly with NaN (a test set without
    # non-linear samples has no _nl KPIs)
    return {k: v for k, v in metrics.items() if v is not None and np.isfinite(v)}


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
    # input low-pass, or the deployable causal one (stages/evaluate_causal.py)
    decided_under: str = findings.ZERO_PHASE
    # the KPIs against the simulator's noise-free beta; None where the data has none
    truth: evidence.TruthResult | None = None
    # the hybrids beside their fused candidate and the smoothing control of its network
    controls: evidence.ControlResult | None = None
    # reports/causal_eval/protocol.json of the evaluate_causal stage, where it ran: each
    # rebuilt estimator's change under the deployable protocol (pipeline.reporting.protocol)
    protocol: dict[str, Any] | None = None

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
        them where there is one, then the robust summaries. `causal_run`: this result is the
        causal protocol's own (reports/causal_eval/kpi_tables.md)."""
        causal = protocol.CausalNumbers.from_payload(self.protocol) if self.protocol else None
        text = tables.kpi_tables_markdown(
            self.summary,
            self.skipped,
            self.n_manoeuvres_nl,
            self.uncertainty,
            self.settings.interval_confidence,
            self.settings.ay_nl,
            seeds=self.seeds,
            controls=self.controls,
            causal=causal,
            causal_run=causal_run,
        )
        if self.powered:
            text += "\n" + tables.side_by_side_markdown(self.summary, self.powered.summary)
        text += "\n" + tables.truth_markdown(
            self.truth, self.powered.truth if self.powered else None, self.powered is not None
        )
        text += "\n" + tables.robust_tables_markdown(self.per_manoeuvre, self.summary)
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

    def estimator_metrics(self, name: str) -> dict[str, float]:
        """One estimator's MLflow metrics: each KPI (mean and pooled) with its interval, the
        interval metrics, the test set's size; finite values only."""
        metrics: dict[str, float] = {}
        for kpi_name in KPIS:
            for agg, prefix in (("mean", ""), ("pooled", "pooled_")):
                iv = self.summary.aggregates[name][agg][kpi_name]
                metrics[f"{prefix}{kpi_name}"] = iv.value
                metrics[f"{prefix}{kpi_name}_lo"] = iv.lo
                metrics[f"{prefix}{kpi_name}_hi"] = iv.hi
        return {
            **_finite(metrics),
            **_finite(self.uncertainty_metrics().get(name, {})),
            "n_manoeuvres": len(self.summary.manoeuvres),
            "n_manoeuvres_nl": self.n_manoeuvres_nl,
        }


def wall_clock_caps(models_dir: str | Path, names: Sequence[str]) -> dict[str, list[str]]:
    """Per network or hybrid of `names` under `models_dir` (both protocols' folders), the
    wall-clock safety caps that stopped its search or its seeds, as the specs of its networks
    record them (pipeline.tuning.search.WALL_CLOCK_CAPPED); only those where one fired."""
    out: dict[str, list[str]] = {}
    root = Path(models_dir)
    for name in names:
        for suffix, base in (("", root), (" (causal)", root / "causal")):
            for folder in (base / "networks" / name, base / "hybrids" / name):
                caps = [
                    cap
                    for spec in sorted(folder.rglob("spec.json"))
                    if folder.is_dir()
                    for cap in json.loads(spec.read_text())
                    .get("training", {})
                    .get("wall_clock_capped")
                    or []
                ]
                if caps:
                    out[f"{name}{suffix}"] = sorted(set(caps))
    return out


def budget_lines(
    params: Mapping[str, Any],
    n_test: int,
    n_powered: int,
    capped: Mapping[str, Sequence[str]] | None = None,
) -> tuple[str, ...]:
    """findings.md's statement of what its numbers rest on: the data source, the search
    budget and seeds, the test set sizes (params: the whole params.yaml)."""
    data = params.get("data") or {}
    simulated = list(data.get("simulate") or [])
    source = (
        f"simulated campaign(s) {', '.join(simulated)} (pipeline/sim), read from {data.get('log_dir')}"
        if simulated
        else f"the logs in {data.get('log_dir')}"
    )
    search = params.get("search") or {}
    budget = (search.get("budgets") or {}).get(search.get("budget")) or {}
    kinds = [
        f"{kind} {b.get('n_trials')} trials"
        + (f" or {b['timeout_s']:g} s" if b.get("timeout_s") else "")
        + f", the champion retrained with {b.get('seeds')} seeds"
        for kind, b in budget.items()
        if isinstance(b, dict)
    ]
    causal_seeds = (params.get("causal") or {}).get("seeds")
    lines = [
        f"data: {source}",
        f"network search budget: '{search.get('budget')}' (params.yaml search.budgets)"
        + (f": {'; '.join(kinds)}" if kinds else ""),
        "deployable (causal) protocol: each champion configuration retrained on causally "
        "low-passed inputs with "
        + (f"{causal_seeds} seeds" if causal_seeds else "as many seeds as its search")
        + " (params.yaml causal.seeds), the best on val shipped",
        f"seed: {params.get('seed')}",
        f"test set: {n_test} manoeuvres"
        + (f"; powered test campaign: {n_powered} manoeuvres" if n_powered else ""),
        "reproducibility: "
        + (
            "NOT reproducible on another machine, a wall-clock cap ended "
            + "; ".join(f"{name}: {', '.join(caps)}" for name, caps in sorted(capped.items()))
            if capped
            else "every budget ran on its counts alone (no wall-clock cap fired), so the same "
            "commit and params give these numbers on any x86-64-v3 machine (README)"
        ),
    ]
    return tuple(lines)


def evaluate_estimators(
    manoeuvres: Sequence[Manoeuvre],
    models_dir: str | Path,
    settings: EvaluateSettings,
    seed: int,
    progress: bool = True,
    draw_plots: bool = True,
    seed_kpis: bool = True,
) -> EvaluationResult:
    """The selected estimators that can run on these (test) manoeuvres, scored, summarised
    with bootstrap intervals over manoeuvres (seeded) and, for a network with a seeds/ folder
    (`seed_kpis`), over its seeds too, their claims decided and their figures drawn. No
    trained estimator at all is bad input (DataError).

    Where the manoeuvres carry the simulator's noise-free beta, it is taken off before any
    estimator runs and only scores their estimates afterwards (`truth`)."""
    manoeuvres, truth = evidence.split_truth(manoeuvres)
    missing = schema.tyre_forces_missing({"test": [m.data for m in manoeuvres]})
    log.info("test set: %d manoeuvres, tyre forces: %s", len(manoeuvres), missing or "all")
    estimators, skipped = load_available(settings.estimators, models_dir, missing)
    for name, why in skipped.items():
        log.info("%s: %s", name, why)
    if not estimators:
        raise DataError(str(models_dir), None, "no trained estimator to evaluate: " + str(skipped))
    if len(manoeuvres) < settings.min_test_manoeuvres:
        log.warning(
            "%d test manoeuvres, fewer than evaluate.min_test_manoeuvres = %d: the KPIs are "
            "reported, the paper's claims are not decided",
            len(manoeuvres),
            settings.min_test_manoeuvres,
        )
    # every seed of every searched network on these manoeuvres too: the second level of the
    # bootstrap and the claims' verdicts seed by seed; scored with the shipped estimators in
    # one pool of settings.workers processes (only the shipped ones' predictions kept)
    seed_networks = {}
    for name in estimators if seed_kpis else ():
        folder = model_path(name, models_dir) / SEEDS_DIR
        if folder.is_dir():
            seed_networks[name] = load_seeds(folder)
    jobs = dict(estimators) | {
        seed_name(name, k): e
        for name, networks in seed_networks.items()
        for k, e in networks.items()
    }
    everything = score_jobs(
        jobs,
        manoeuvres,
        settings.ay_nl,
        settings.interval_confidence,
        settings.workers,
        keep_predictions=estimators,
        progress=progress,
    )
    scored = everything.select(estimators)
    bootstrap = {
        "n_resamples": settings.bootstrap_resamples,
        "confidence": settings.confidence,
        "seed": seed,
    }
    seeds, rows = {}, []
    for name, networks in seed_networks.items():
        own = seed_table(name, everything.select(seed_name(name, k) for k in networks), networks)
        seeds[name] = seed_test_kpis(
            name, estimators[name], networks, manoeuvres, settings.ay_nl, own
        )
        rows.append(own)
    seed_rows = pd.concat(rows, ignore_index=True) if rows else None
    log.info(
        "bootstrap: %d resamples over manoeuvres%s",
        settings.bootstrap_resamples,
        f" and the seeds of {', '.join(seeds)}" if seeds else "",
    )
    summary = kpi.summarise(
        scored.per_manoeuvre, **bootstrap, power=settings.power, seeds=seed_rows
    )
    # seed s of every network at once, s up to the fewest seeds any network has, so that each
    # per-seed test set is one complete set of shipped-like estimators
    n_common = min(kpi.seed_counts(seed_rows).values(), default=0)
    per_seed = tuple(
        kpi.summarise(
            kpi.at_seed(scored.per_manoeuvre, seed_rows, s), **bootstrap, power=settings.power
        )
        for s in range(n_common)
    )
    uncertainty = consistency.summarise_uncertainty(scored.per_manoeuvre, **bootstrap)
    n_nl = int((scored.per_manoeuvre.groupby("manoeuvre_id")["n_nl"].max() > 0).sum())
    plots = (
        figures.plot_set(scored.predictions, manoeuvres, settings.hist_bin_deg)
        if draw_plots
        else figures.PlotSet()
    )
    metrics = summary.metrics()
    for name in seeds:
        seeds[name]["shipped"] = metrics[name]
    truth_result = evidence.truth_kpis(
        scored.predictions, truth, metrics, settings.ay_nl, **bootstrap
    )
    hybrids = [n for n in estimators if catalogue.entry(n).family == catalogue.HYBRID]
    controls = evidence.hybrid_controls(
        evidence.fused_candidates(hybrids, models_dir),
        scored.per_manoeuvre,
        scored.predictions,
        manoeuvres,
        ay_threshold=settings.ay_nl,
        **bootstrap,
        min_manoeuvres=settings.min_test_manoeuvres,
        margin_pct=settings.equivalence_pct,
        shipped={n: str(getattr(estimators[n], "candidate", "")) for n in hybrids},
    )
    return EvaluationResult(
        settings,
        seed,
        skipped,
        scored,
        summary,
        uncertainty,
        n_nl,
        plots,
        seeds=seeds,
        per_seed=per_seed,
        truth=truth_result,
        controls=controls if hybrids else None,
    )


def load_seeds(folder: str | Path) -> dict[int, Estimator]:
    """Every seed's network of a searched network's seeds/ folder, by index."""
    from pipeline.estimators.networks import load_network

    paths = sorted(
        (p for p in Path(folder).iterdir() if p.name.isdigit()), key=lambda p: int(p.name)
    )
    return {int(p.name): load_network(p) for p in paths}


def seed_name(name: str, index: int) -> str:
    """The scoring name of network `name`'s seed `index` ("rnn@3")."""
    return f"{name}@{index}"


def seed_table(
    name: str, scored: ScoredPredictions, seeds: Mapping[int, Estimator]
) -> pd.DataFrame:
    """The seeds' scored rows (`seed_name`s) as per_manoeuvre.csv's rows with estimator `name`
    and the seed's index in kpi.SEED_COLUMN (kpi.summarise's `seeds`)."""
    table = scored.per_manoeuvre
    index = {seed_name(name, k): int(k) for k in seeds}
    return table.assign(**{kpi.SEED_COLUMN: table["estimator"].map(index), "estimator": name})


def score_seeds(
    name: str,
    seeds: Mapping[int, Estimator],
    manoeuvres: Sequence[Manoeuvre],
    ay_nl: float,
) -> pd.DataFrame:
    """Every seed of network `name` scored on the manoeuvres (`seed_table`)."""
    scored = run_estimators(
        {seed_name(name, k): e for k, e in seeds.items()},
        manoeuvres,
        ay_threshold=ay_nl,
        progress=False,
    )
    return seed_table(name, scored, seeds)


def seed_test_kpis(
    name: str,
    shipped: Estimator,
    seeds: Mapping[int, Estimator],
    manoeuvres: Sequence[Manoeuvre],
    ay_nl: float,
    scored: pd.DataFrame | None = None,
) -> dict[str, Any]:
    """The test KPIs (deg, mean over manoeuvres as metrics.json) of every seed of network
    `name`, their median, range and spread, and which seed was shipped (the one trained with
    the shipped network's seed): how much of a difference between two networks is seed noise.
    `scored`: the seeds' rows of `score_seeds` where they were already run."""
    if scored is None:
        scored = score_seeds(name, seeds, manoeuvres, ay_nl)
    by_seed = scored.assign(
        estimator=scored["estimator"] + "@" + scored[kpi.SEED_COLUMN].astype(str)
    )
    means = kpi.summarise(by_seed, [], [], n_resamples=1).metrics()
    per_seed = {str(k): means[f"{name}@{k}"] for k in seeds}
    trained_with = getattr(shipped, "spec", None)
    shipped_seed = None
    for k, e in seeds.items():
        spec = getattr(e, "spec", None)
        if spec is not None and trained_with is not None:
            if spec.training.get("seed") == trained_with.training.get("seed"):
                shipped_seed = k
    return {
        "shipped_seed": shipped_seed,
        "seeds": per_seed,
        "spread": seed_spread(list(per_seed.values())),
    }
