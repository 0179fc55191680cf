"""`evaluate_protocols`, the evaluate stage's job: every estimator on the test set under both
protocols, scored once in one pool. The paper's zero-phase protocol is the models as trained;
the deployable (causal) one, as it would run in a car (pipeline.tuning.causal), is the filters
as tuned (the same estimators: they read the cleaned log under both) with the networks and
hybrids the causal stages rebuilt. Then the paired change of each rebuilt estimator against
itself under the paper's protocol on the same manoeuvres (pipeline.reporting.protocol), which
joins the zero-phase tables and findings; the causal side is one ``CausalEvaluation`` that
writes its own reports.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from pipeline import evidence, schema
from pipeline.estimators import catalogue
from pipeline.evaluate.result import EvaluationResult
from pipeline.evaluate.run import EstimatorSet, load_estimator_set, log_test_set, summarise_set
from pipeline.evaluate.seeds import seed_name
from pipeline.evaluate.settings import EvaluateSettings
from pipeline.reporting import findings
from pipeline.reporting.protocol import (
    CAUSAL,
    causal_kpis,
    hybrid_contrasts,
    protocol_payload,
    protocol_rows,
    protocol_summary,
)
from pipeline.reporting.write import as_written, write_json, write_text
from pipeline.schema import Manoeuvre
from pipeline.scoring_pool import score_jobs
from pipeline.signal import LowPass

FINDINGS_HEADER = (
    "# Findings under the deployable (causal) protocol\n\n"
    "The same rules as reports/findings.md, on estimators that could run in a car.\n\n"
)


@dataclass
class CausalEvaluation:
    """The causal protocol's evaluation and its paired changes (protocol.json's payload)."""

    result: EvaluationResult
    payload: dict[str, Any]
    rebuilt: list[str]

    def write(self, out: str | Path) -> None:
        """kpi_tables.md, findings.md, metrics.json and protocol.json in `out`. The tables take
        the change table from the payload (and only that: their numbers are already the causal
        ones); the findings stay without."""
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        tables = replace(self.result, protocol=self.payload).kpi_tables_markdown(causal_run=True)
        write_text(out / "kpi_tables.md", tables)
        write_text(out / "findings.md", FINDINGS_HEADER + self.result.findings_markdown())
        write_json(out / "metrics.json", self.result.metrics())
        write_json(out / "protocol.json", self.payload)


def causal_set(
    names: Sequence[str], zero_phase: EstimatorSet, causal: str | Path, missing: str | None
) -> EstimatorSet:
    """The deployable protocol's `names`: the filters of `zero_phase` (scored under their own
    names, once for both protocols), the networks and hybrids of `causal` with their seeds
    (scored as "<name>@causal")."""
    rebuilt = load_estimator_set(
        [n for n in names if catalogue.entry(n).family != catalogue.MODEL_BASED], causal, missing
    )
    estimators, skipped = {}, {}
    for name in names:
        own = zero_phase if catalogue.entry(name).family == catalogue.MODEL_BASED else rebuilt
        if name in own.estimators:
            estimators[name] = own.estimators[name]
        elif name in own.skipped:
            skipped[name] = own.skipped[name]
    seeded = [seed_name(n, k) for n, networks in rebuilt.seeds.items() for k in networks]
    jobs = {n: f"{n}{CAUSAL}" for n in [*rebuilt.estimators, *seeded]}
    return EstimatorSet(estimators, skipped, rebuilt.seeds, Path(causal), jobs)


def evaluate_protocols(
    manoeuvres: Sequence[Manoeuvre],
    models: str | Path,
    causal: str | Path,
    settings: EvaluateSettings,
    lowpass: LowPass,
    seed: int,
    progress: bool = True,
) -> tuple[EvaluationResult, CausalEvaluation]:
    """The estimators of `models` (zero-phase) and of the deployable protocol (`causal`: the
    causal stages' networks and hybrids, with their seeds) on the test `manoeuvres`, all
    scored in one pool of settings.workers processes; `lowpass` the causal low-pass whose delay
    is reported. Each protocol's claims are decided over its own seeds; the zero-phase result
    carries the protocol payload (protocol.json as written) for its tables and findings. The
    causal side has no truth table: the truth is reported for the paper's protocol."""
    manoeuvres, truth = evidence.split_truth(manoeuvres)
    missing = schema.tyre_forces_missing({"test": [m.data for m in manoeuvres]})
    log_test_set(manoeuvres, missing, settings)
    zero_phase = load_estimator_set(settings.estimators, models, missing)
    deployable = causal_set(settings.estimators, zero_phase, causal, missing)
    everything = score_jobs(
        zero_phase.scoring_jobs() | deployable.scoring_jobs(),
        manoeuvres,
        settings.ay_nl,
        settings.interval_confidence,
        settings.workers,
        keep_predictions=[*zero_phase.estimators, *map(deployable.job, deployable.estimators)],
        progress=progress,
    )
    result = summarise_set(zero_phase, everything, manoeuvres, truth, settings, seed)
    causal_result = summarise_set(
        deployable, everything, manoeuvres, None, settings, seed, draw_plots=False
    )
    causal_result.decided_under = findings.CAUSAL
    filters = [
        n for n in causal_result.estimators if catalogue.entry(n).family == catalogue.MODEL_BASED
    ]
    rebuilt = [
        n for n in causal_result.estimators if n not in filters and n in zero_phase.estimators
    ]
    summary = protocol_summary(
        everything.select(rebuilt).per_manoeuvre,
        causal_result.per_manoeuvre,
        rebuilt,
        n_resamples=settings.bootstrap_resamples,
        confidence=settings.confidence,
        seed=seed,
        power=settings.power,
    )
    rows = protocol_rows(summary, rebuilt, settings.equivalence_pct, settings.min_test_manoeuvres)
    payload = protocol_payload(
        rows,
        lowpass.group_delay_s,
        len(manoeuvres),
        filters,
        # the causal KPIs' own intervals, for the zero-phase tables to show beside their own
        kpis=causal_kpis(summary, rebuilt),
        contrasts=hybrid_contrasts(causal_result.summary),
        confidence=settings.confidence,
    )
    result.protocol = as_written(payload)
    if causal_result.startup is not None:
        result.startup_causal = {n: causal_result.startup[n] for n in rebuilt}
    return result, CausalEvaluation(causal_result, payload, rebuilt)
