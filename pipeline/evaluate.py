"""Run trained estimators over manoeuvres, score them against the reference sideslip, and
build the evaluation's reports.

Each estimator receives the cleaned canonical frame (unfiltered; it does its own
preprocessing, e.g. the networks' low-pass) and is scored against that frame's ``beta``, the
unfiltered optical reference, with the KPIs of pipeline.kpi.

``run_estimators`` scores given estimators on given manoeuvres (also the hybrid stage's
validation choice); ``evaluate_estimators`` is the evaluate stage's whole job on the test set:
load what is available, score it, bootstrap the KPIs and uncertainties, decide the paper's
claims and draw the figures, as one ``EvaluationResult`` that says its own reports
(pipeline.reporting.write writes them).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from tqdm import tqdm

from pipeline import kpi, schema
from pipeline.estimators import catalogue
from pipeline.estimators.registry import (
    Estimator,
    load_estimator,
    model_path,
    not_applicable_reason,
)
from pipeline.reporting import claims, figures, findings, tables
from pipeline.schema import REFERENCE, TIME, DataError, Manoeuvre
from pipeline.settings import SettingsError

log = logging.getLogger(__name__)

PREDICTION_COLUMNS = ("beta_hat", "beta_std")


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
        }
        for key, value in coerced.items():
            object.__setattr__(self, key, value)
        for key in ("confidence", "interval_confidence"):
            if not 0.0 < getattr(self, key) < 1.0:
                raise SettingsError(
                    f"params.yaml: evaluate.{key} must lie in (0, 1), got {getattr(self, key)}"
                )
        for key in ("ay_nl", "hist_bin_deg", "bootstrap_resamples"):
            if not getattr(self, key) > 0:
                raise SettingsError(f"params.yaml: evaluate.{key} must be > 0")

    def mlflow_params(self, seed: int) -> dict[str, Any]:
        """The settings as MLflow params (the selection as one comma-separated string)."""
        values = {k: getattr(self, k) for k in self.__dataclass_fields__}
        return {**values, "seed": seed, "estimators": ",".join(self.estimators)}


@dataclass
class ScoredPredictions:
    """Predictions per estimator and manoeuvre, and the per-manoeuvre KPI table."""

    predictions: dict[str, dict[str, pd.DataFrame]]
    per_manoeuvre: pd.DataFrame
    seconds: dict[str, float] = field(default_factory=dict)


def load_available(
    names: Iterable[str], models_dir: str | Path, tyre_forces_missing: str | None
) -> tuple[dict[str, Estimator], dict[str, str]]:
    """The estimators that can run here, and for each one that cannot, the reason.

    A tyre variant whose stage found no wheel forces (its model says "not applicable"), a test
    set without them (`tyre_forces_missing`, the reason) or a missing model is an expected
    situation (DESIGN.md: a dataset without tyre forces is valid): a reason, not an error.
    """
    loaded: dict[str, Estimator] = {}
    skipped: dict[str, str] = {}
    for name in names:
        path = model_path(name, models_dir)
        reason = not_applicable_reason(name, models_dir)
        if reason:
            skipped[name] = reason
        elif catalogue.entry(name).needs_tyre_forces and tyre_forces_missing:
            skipped[name] = f"{tyre_forces_missing} (test set)"
        elif not path.exists():
            skipped[name] = f"no trained model at {path}"
        else:
            loaded[name] = load_estimator(name, models_dir)
            if loaded[name].needs_tyre_forces and tyre_forces_missing:
                del loaded[name]
                skipped[name] = f"{tyre_forces_missing} (test set)"
    return loaded, skipped


def predict_manoeuvre(estimator: Estimator, manoeuvre: Manoeuvre) -> pd.DataFrame:
    """The estimator's output on one manoeuvre next to the reference and ay, one row a sample."""
    frame = manoeuvre.data
    try:
        out = estimator.predict(frame)
    except Exception as err:
        err.add_note(f"while running '{estimator.name}' on manoeuvre '{manoeuvre.manoeuvre_id}'")
        raise
    missing = [c for c in PREDICTION_COLUMNS if c not in out.columns]
    if missing or len(out) != len(frame):
        raise ValueError(
            f"estimator '{estimator.name}' on '{manoeuvre.manoeuvre_id}': expected {len(frame)} "
            f"rows with {PREDICTION_COLUMNS}, got {len(out)} rows, missing {missing}"
        )
    result = pd.DataFrame(
        {
            TIME: frame[TIME].to_numpy(),
            REFERENCE: frame[REFERENCE].to_numpy() if REFERENCE in frame else np.nan,
            "ay": frame["ay"].to_numpy(),
        }
    )
    extra = out.reset_index(drop=True)
    for column in extra.columns:
        if column not in result.columns:
            result[column] = extra[column].to_numpy()
    return result


def score(
    name: str,
    manoeuvre: Manoeuvre,
    prediction: pd.DataFrame,
    ay_threshold: float = kpi.NL_AY_THRESHOLD,
    interval_confidence: float = 0.95,
) -> dict[str, object]:
    """One row of the per-manoeuvre table: the KPIs and the sums of the interval KPIs."""
    values = kpi.manoeuvre_kpis(
        prediction[REFERENCE].to_numpy(),
        prediction["beta_hat"].to_numpy(),
        prediction["ay"].to_numpy(),
        ay_threshold,
    )
    intervals = kpi.manoeuvre_uncertainty(
        prediction[REFERENCE].to_numpy(),
        prediction["beta_hat"].to_numpy(),
        prediction["beta_std"].to_numpy(),
        interval_confidence,
    )
    return {
        "estimator": name,
        "manoeuvre_id": manoeuvre.manoeuvre_id,
        "type": manoeuvre.type,
        "esc": manoeuvre.esc,
        **values,
        **intervals,
    }


def run_estimators(
    estimators: Mapping[str, Estimator],
    manoeuvres: Sequence[Manoeuvre],
    ay_threshold: float = kpi.NL_AY_THRESHOLD,
    progress: bool = True,
    interval_confidence: float = 0.95,
) -> ScoredPredictions:
    """Every estimator on every manoeuvre: predictions and the per-manoeuvre KPI table."""
    without_reference = [m.manoeuvre_id for m in manoeuvres if REFERENCE not in m.data]
    if without_reference:
        raise ValueError(f"manoeuvres without reference '{REFERENCE}': {without_reference[:5]}")
    predictions: dict[str, dict[str, pd.DataFrame]] = {}
    rows: list[dict[str, object]] = []
    seconds: dict[str, float] = {}
    for name, estimator in estimators.items():
        start = time.perf_counter()
        predictions[name] = {}
        bar = tqdm(manoeuvres, desc=f"evaluate {name}", unit="manoeuvre", disable=not progress)
        for manoeuvre in bar:
            prediction = predict_manoeuvre(estimator, manoeuvre)
            predictions[name][manoeuvre.manoeuvre_id] = prediction
            rows.append(score(name, manoeuvre, prediction, ay_threshold, interval_confidence))
        seconds[name] = time.perf_counter() - start
        invalid = sum(int(r["n_invalid"]) for r in rows if r["estimator"] == name)
        log.info(
            "%s: %d manoeuvres in %.1f s%s",
            name,
            len(manoeuvres),
            seconds[name],
            f", {invalid} samples without an estimate (not scored)" if invalid else "",
        )
    columns = [
        "estimator",
        "manoeuvre_id",
        "type",
        "esc",
        *kpi.PER_MANOEUVRE_COLUMNS,
        *kpi.UNCERTAINTY_COLUMNS,
    ]
    return ScoredPredictions(predictions, pd.DataFrame(rows, columns=columns), seconds)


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
        """reports/uncertainty.json: the flat interval metrics per estimator with a std."""
        out = {}
        for name, entry in self.uncertainty.items():
            if not entry.get("available"):
                continue
            out[name] = {
                "coverage": entry["coverage"]["value"],
                "mean_width_deg": entry["mean_width"]["value"],
                "anees": entry["anees"]["value"],
                "anees_upper_bound": entry["anees_bounds"][1],
            }
        return out

    def claim_verdicts(
        self, which: Sequence[claims.Claim] = claims.CLAIMS
    ) -> list[dict[str, object]]:
        """The paper's claims (or the hybrids', claims.HYBRID_CLAIMS) with their verdicts."""
        return claims.check_claims(
            self.summary,
            claims=which,
            min_manoeuvres=self.settings.min_test_manoeuvres,
            skipped=self.skipped,
        )

    def details(self, plot_files: Sequence[str]) -> dict[str, Any]:
        """reports/kpi_details.json, given where the figures were written."""
        return {
            **self.summary.as_dict(),
            "findings": self.claim_verdicts(),
            "hybrid_findings": self.claim_verdicts(claims.HYBRID_CLAIMS),
            "uncertainty": self.uncertainty,
            "interval_confidence": self.settings.interval_confidence,
            "skipped": self.skipped,
            "plots": self.plots.summary(plot_files),
            "ay_nl": self.settings.ay_nl,
            "n_manoeuvres_nl": self.n_manoeuvres_nl,
            "predict_seconds": self.scored.seconds,
        }

    def kpi_tables_markdown(self) -> str:
        """reports/kpi_tables.md."""
        return tables.kpi_tables_markdown(
            self.summary,
            self.skipped,
            self.n_manoeuvres_nl,
            self.uncertainty,
            self.settings.interval_confidence,
            self.settings.ay_nl,
        )

    def findings_markdown(self) -> str:
        """reports/findings.md."""
        return findings.findings_markdown(
            self.summary,
            self.skipped,
            self.plots.observations(),
            self.uncertainty,
            min_manoeuvres=self.settings.min_test_manoeuvres,
            interval_confidence=self.settings.interval_confidence,
        )

    def estimator_metrics(self, name: str) -> dict[str, float]:
        """One estimator's MLflow metrics: each KPI (mean and pooled) with its interval, the
        interval metrics, the test set's size; finite values only."""
        metrics: dict[str, float] = {}
        for kpi_name in kpi.KPIS:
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


def evaluate_estimators(
    manoeuvres: Sequence[Manoeuvre],
    models_dir: str | Path,
    settings: EvaluateSettings,
    seed: int,
    progress: bool = True,
) -> EvaluationResult:
    """The selected estimators that can run on these (test) manoeuvres, scored, summarised
    with bootstrap intervals over manoeuvres (seeded), their claims decided and their figures
    drawn. No trained estimator at all is bad input (DataError)."""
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
    scored = run_estimators(
        estimators,
        manoeuvres,
        ay_threshold=settings.ay_nl,
        progress=progress,
        interval_confidence=settings.interval_confidence,
    )
    log.info("bootstrap: %d resamples over manoeuvres", settings.bootstrap_resamples)
    bootstrap = {
        "n_resamples": settings.bootstrap_resamples,
        "confidence": settings.confidence,
        "seed": seed,
    }
    summary = kpi.summarise(scored.per_manoeuvre, **bootstrap)
    uncertainty = kpi.summarise_uncertainty(scored.per_manoeuvre, **bootstrap)
    n_nl = int((scored.per_manoeuvre.groupby("manoeuvre_id")["n_nl"].max() > 0).sum())
    plots = figures.plot_set(scored.predictions, manoeuvres, settings.hist_bin_deg)
    return EvaluationResult(settings, seed, skipped, scored, summary, uncertainty, n_nl, plots)
