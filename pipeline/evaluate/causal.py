"""`evaluate_causal`, the evaluate_causal stage's job: every estimator on the test set as it
would run in a car (the deployable protocol, pipeline.tuning.causal), the filters as tuned and
the networks and hybrids as the causal stages rebuilt them, then the paired change of each
rebuilt estimator against itself under the paper's zero-phase protocol on the same manoeuvres
(pipeline.reporting.protocol), as one ``CausalEvaluation`` that writes its reports.
"""

from __future__ import annotations

import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from pipeline.estimators import catalogue
from pipeline.evaluate.result import EvaluationResult
from pipeline.evaluate.run import evaluate_estimators
from pipeline.evaluate.settings import EvaluateSettings
from pipeline.reporting import findings
from pipeline.reporting.protocol import (
    causal_kpis,
    hybrid_contrasts,
    protocol_payload,
    protocol_rows,
    protocol_summary,
)
from pipeline.reporting.write import write_json, write_text
from pipeline.schema import Manoeuvre, tyre_forces_missing
from pipeline.scoring import load_available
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


def _causal_models(models: Path, causal: Path, into: Path) -> Path:
    """A model folder of the causal protocol in `into`: the filters as they are (links to
    `models`/filters), the networks and hybrids that `causal` holds."""
    (into / "filters").symlink_to((models / "filters").resolve())
    for kind in ("networks", "hybrids"):
        if (causal / kind).is_dir():
            (into / kind).symlink_to((causal / kind).resolve())
    return into


def evaluate_causal(
    manoeuvres: Sequence[Manoeuvre],
    models: str | Path,
    causal: str | Path,
    settings: EvaluateSettings,
    lowpass: LowPass,
    seed: int,
) -> CausalEvaluation:
    """The estimators of `models` (zero-phase) and `causal` (the causal stages' networks and
    hybrids, with their seeds) on the test `manoeuvres`, `lowpass` the causal low-pass their
    delay is reported for; the claims decided over the causal seeds as evaluate's are."""
    models, causal = Path(models), Path(causal)
    with tempfile.TemporaryDirectory() as tmp:
        merged = _causal_models(models, causal, Path(tmp))
        result = evaluate_estimators(manoeuvres, merged, settings, seed, draw_plots=False)
    result.decided_under = findings.CAUSAL
    rebuilt = [n for n in result.estimators if catalogue.entry(n).family != catalogue.MODEL_BASED]
    filters = [n for n in result.estimators if n not in rebuilt]
    # the same estimators under the paper's protocol, on the same manoeuvres
    missing = tyre_forces_missing({"test": [m.data for m in manoeuvres]})
    originals, _ = load_available(rebuilt, models, missing)
    rebuilt = [n for n in rebuilt if n in originals]
    zero_phase = (
        score_jobs(
            originals,
            manoeuvres,
            settings.ay_nl,
            settings.interval_confidence,
            settings.workers,
            keep_predictions=(),
        )
        .select(originals)
        .per_manoeuvre
    )
    summary = protocol_summary(
        zero_phase,
        result.per_manoeuvre,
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
        # the causal KPIs' own intervals, for evaluate's tables to show beside the zero-phase
        kpis=causal_kpis(summary, rebuilt),
        contrasts=hybrid_contrasts(result.summary),
        confidence=settings.confidence,
    )
    return CausalEvaluation(result, payload, rebuilt)
