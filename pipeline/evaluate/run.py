"""`evaluate_estimators`, one test set's evaluation: load what is available
(`load_estimator_set`), score it with every searched network's seeds (one pool of
pipeline.scoring_pool), then `summarise_set`: bootstrap the KPIs and uncertainties, score
against the truth and the smoothing controls, and draw the figures. pipeline.evaluate.causal
scores two protocols' sets in one pool and summarises each.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline import consistency, evidence, kpi, schema
from pipeline.ablation import AblationRow, compensation_ablation
from pipeline.estimators import catalogue
from pipeline.estimators.registry import Estimator, model_path
from pipeline.evaluate.result import EvaluationResult
from pipeline.evaluate.seeds import load_seeds, seed_name, seed_table, seed_test_kpis
from pipeline.evaluate.settings import EvaluateSettings
from pipeline.metrics import SEEDS_DIR
from pipeline.reporting import figures
from pipeline.schema import DataError, Manoeuvre
from pipeline.scoring import load_available
from pipeline.scoring_pool import ScoredJobs, score_jobs
from pipeline.startup import startup_errors

log = logging.getLogger(__name__)


@dataclass
class EstimatorSet:
    """What one evaluation scores: the estimators that can run on the test set (in the user's
    order), why each other one cannot, every searched network's seeds, and the folder its
    hybrids' fused candidates are read from. `jobs` names each estimator's (and seed's) job
    in the scoring pool where that is not its own name."""

    estimators: dict[str, Estimator]
    skipped: dict[str, str]
    seeds: dict[str, dict[int, Estimator]]
    models_dir: Path
    jobs: dict[str, str] = field(default_factory=dict)

    def job(self, name: str) -> str:
        return self.jobs.get(name, name)

    def scoring_jobs(self) -> dict[str, Estimator]:
        """{job name: estimator} of the shipped estimators and every seed."""
        seeds = {
            seed_name(name, k): e
            for name, networks in self.seeds.items()
            for k, e in networks.items()
        }
        return {self.job(n): e for n, e in (self.estimators | seeds).items()}


def load_estimator_set(
    names: Sequence[str],
    models_dir: str | Path,
    tyre_forces_missing: str | None,
    seed_kpis: bool = True,
) -> EstimatorSet:
    """The `names` that can run here from `models_dir` (pipeline.scoring.load_available), with
    each one's seeds/ folder where it has one (`seed_kpis`)."""
    estimators, skipped = load_available(names, models_dir, tyre_forces_missing)
    seeds = {}
    for name in estimators if seed_kpis else ():
        folder = model_path(name, models_dir) / SEEDS_DIR
        if folder.is_dir():
            seeds[name] = load_seeds(folder)
    return EstimatorSet(estimators, skipped, seeds, Path(models_dir))


def log_test_set(
    manoeuvres: Sequence[Manoeuvre], missing: str | None, settings: EvaluateSettings
) -> None:
    log.info("test set: %d manoeuvres, tyre forces: %s", len(manoeuvres), missing or "all")
    if len(manoeuvres) < settings.min_test_manoeuvres:
        log.warning(
            "%d test manoeuvres, fewer than evaluate.min_test_manoeuvres = %d: the KPIs are "
            "reported, the paper's claims are not decided",
            len(manoeuvres),
            settings.min_test_manoeuvres,
        )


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
    log_test_set(manoeuvres, missing, settings)
    chosen = load_estimator_set(settings.estimators, models_dir, missing, seed_kpis)
    # every seed of every searched network on these manoeuvres too: the second level of the
    # bootstrap and the claims' verdicts seed by seed; scored with the shipped estimators in
    # one pool of settings.workers processes (only the shipped ones' predictions kept)
    everything = score_jobs(
        chosen.scoring_jobs(),
        manoeuvres,
        settings.ay_nl,
        settings.interval_confidence,
        settings.workers,
        keep_predictions=chosen.estimators,
        progress=progress,
    )
    return summarise_set(chosen, everything, manoeuvres, truth, settings, seed, draw_plots)


def summarise_set(
    chosen: EstimatorSet,
    everything: ScoredJobs,
    manoeuvres: Sequence[Manoeuvre],
    truth: Mapping[str, np.ndarray] | None,
    settings: EvaluateSettings,
    seed: int,
    draw_plots: bool = True,
) -> EvaluationResult:
    """`chosen`'s evaluation from the pool that scored its jobs (`everything`) on the
    manoeuvres (without their truth, which `truth` holds where there is one)."""
    estimators = chosen.estimators
    for name, why in chosen.skipped.items():
        log.info("%s: %s", name, why)
    if not estimators:
        raise DataError(
            str(chosen.models_dir), None, "no trained estimator to evaluate: " + str(chosen.skipped)
        )
    scored = everything.select({n: chosen.job(n) for n in estimators})
    bootstrap = {
        "n_resamples": settings.bootstrap_resamples,
        "confidence": settings.confidence,
        "seed": seed,
    }
    seeds, rows = {}, []
    for name, networks in chosen.seeds.items():
        names = {seed_name(name, k): chosen.job(seed_name(name, k)) for k in networks}
        own = seed_table(name, everything.select(names), networks)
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
        evidence.fused_candidates(hybrids, chosen.models_dir),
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
        chosen.skipped,
        scored,
        summary,
        uncertainty,
        n_nl,
        plots,
        seeds=seeds,
        per_seed=per_seed,
        truth=truth_result,
        controls=controls if hybrids else None,
        startup=startup_errors(scored.predictions, settings.startup_s),
    )


def ablate_filters(
    manoeuvres: Sequence[Manoeuvre], models_dir: str | Path, settings: EvaluateSettings
) -> list[AblationRow]:
    """The tuned filters of `settings.estimators` on the (test) manoeuvres with each sensor
    compensation taken out in turn (pipeline.ablation; empty when none is applied)."""
    manoeuvres, _ = evidence.split_truth(manoeuvres)
    missing = schema.tyre_forces_missing({"test": [m.data for m in manoeuvres]})
    names = [n for n in settings.estimators if catalogue.entry(n).family == catalogue.MODEL_BASED]
    filters, _ = load_available(names, models_dir, missing)
    return compensation_ablation(filters, manoeuvres, settings.ay_nl)
