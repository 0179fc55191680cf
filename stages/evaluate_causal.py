"""evaluate_causal: every estimator on the test set as it would run in a car (the deployable
protocol, pipeline.tuning.causal): the filters as tuned, the networks and hybrids rebuilt by
the causal stages. Writes to --out: kpi_tables.md (the paper's tables under the causal
protocol, the causal-against-zero-phase change after Table 3), findings.md (the paper's claims
decided under it), metrics.json (metrics.json's schema) and protocol.json (the paired changes
against the same estimators under the paper's zero-phase protocol, scored here on the same
manoeuvres, the causal KPIs with their bootstrap intervals and the hybrids' causal differences
from the best other; evaluate reads it into reports/kpi_tables.md and findings.md).

    python -m stages.evaluate_causal --data data/clean --split data/split.json --models models \
        --causal models/causal --out reports/causal_eval
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from pipeline.estimators import catalogue
from pipeline.evaluate.run import evaluate_estimators
from pipeline.evaluate.settings import EvaluateSettings
from pipeline.io.canonical import read_dataset, read_split
from pipeline.reporting import findings
from pipeline.reporting.protocol import (
    causal_kpis,
    hybrid_contrasts,
    protocol_payload,
    protocol_rows,
    protocol_summary,
)
from pipeline.reporting.write import write_json, write_text
from pipeline.schema import tyre_forces_missing
from pipeline.scoring import load_available
from pipeline.scoring_pool import score_jobs
from pipeline.settings import from_params
from pipeline.signal import LowPass
from pipeline.tuning.causal import causal_lowpass
from stages.common import PARAMS_FILE, load_params, run_stage, seed_of, setup_logging


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True, help="cleaned manoeuvres")
    parser.add_argument("--split", type=Path, required=True, help="split.json (test ids)")
    parser.add_argument("--models", type=Path, required=True, help="the zero-phase models")
    parser.add_argument("--causal", type=Path, required=True, help="the causal stages' models")
    parser.add_argument("--out", type=Path, required=True, help="where the reports go")
    parser.add_argument("--params", type=Path, default=PARAMS_FILE)
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    log = setup_logging("evaluate_causal")
    params = load_params(args.params)
    settings = from_params(EvaluateSettings, params.get("evaluate"), "evaluate")
    lowpass = causal_lowpass(from_params(LowPass, params.get("filter"), "filter"))
    start = time.perf_counter()
    manoeuvres = read_dataset(args.data, read_split(args.split)["test"])
    with tempfile.TemporaryDirectory() as tmp:
        # the causal protocol's model folder: the filters as they are, the rest rebuilt
        merged = Path(tmp)
        (merged / "filters").symlink_to((args.models / "filters").resolve())
        for kind in ("networks", "hybrids"):
            if (args.causal / kind).is_dir():
                (merged / kind).symlink_to((args.causal / kind).resolve())
        # the networks' seeds where the causal stages kept them (models/causal/networks/
        # <name>/seeds/): the claims below are then decided over them as evaluate's are
        result = evaluate_estimators(
            manoeuvres, merged, settings, seed_of(params), draw_plots=False
        )
    result.decided_under = findings.CAUSAL
    rebuilt = [n for n in result.estimators if catalogue.entry(n).family != catalogue.MODEL_BASED]
    filters = [n for n in result.estimators if n not in rebuilt]
    # the same estimators under the paper's protocol, on the same manoeuvres
    missing = tyre_forces_missing({"test": [m.data for m in manoeuvres]})
    originals, _ = load_available(rebuilt, args.models, missing)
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
        seed=seed_of(params),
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
    args.out.mkdir(parents=True, exist_ok=True)
    # the causal result with the payload: its tables take the change table from it (and only
    # that: their numbers are already the causal ones); its findings stay without
    write_text(
        args.out / "kpi_tables.md",
        replace(result, protocol=payload).kpi_tables_markdown(causal_run=True),
    )
    write_text(
        args.out / "findings.md",
        "# Findings under the deployable (causal) protocol\n\n"
        "The same rules as reports/findings.md, on estimators that could run in a car.\n\n"
        + result.findings_markdown(),
    )
    write_json(args.out / "metrics.json", result.metrics())
    write_json(args.out / "protocol.json", payload)
    log.info("wrote %s/ in %.1f s (%s)", args.out, time.perf_counter() - start, ", ".join(rebuilt))
    return 0


if __name__ == "__main__":
    run_stage(main)
