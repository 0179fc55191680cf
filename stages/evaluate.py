"""evaluate: every available trained estimator on the test set under both protocols -> KPIs,
tables, findings, plots.

Reads the test ids of the split, their cleaned manoeuvres (the unfiltered reference beta), the
models and the causal stages' rebuilt networks and hybrids (--causal), and scores them all once
(pipeline.evaluate.causal). Writes reports/metrics.json and uncertainty.json (DVC metrics),
kpi_details.json, kpi_tables.md, findings.md, per_manoeuvre.csv and plots/evaluate/, with the
deployable protocol's changes in the tables and findings; and to --causal-reports the
deployable protocol's own kpi_tables.md, findings.md, metrics.json and protocol.json. Nothing
goes to MLflow here: the log_results stage, which runs after every `dvc repro` (also when DVC
skipped this one), logs these reports, one run per estimator, from the files.

    python -m stages.evaluate --data data/clean --split data/split.json --models models \
        --causal models/causal --reports reports --causal-reports reports/causal_eval
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from pipeline.evaluate.budget import budget_lines, wall_clock_caps
from pipeline.evaluate.causal import evaluate_protocols
from pipeline.evaluate.run import ablate_filters, evaluate_estimators
from pipeline.evaluate.settings import EvaluateSettings
from pipeline.io.canonical import read_dataset, read_powered_test, read_split
from pipeline.reporting.write import write_reports
from pipeline.settings import from_params
from pipeline.signal import LowPass
from pipeline.tuning.causal import causal_lowpass
from stages.common import PARAMS_FILE, load_params, run_stage, seed_of, setup_logging


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True, help="cleaned manoeuvres")
    parser.add_argument("--split", type=Path, required=True, help="split.json (test ids)")
    parser.add_argument("--models", type=Path, required=True, help="the trained models")
    parser.add_argument("--causal", type=Path, required=True, help="the causal stages' models")
    parser.add_argument("--reports", type=Path, required=True, help="where the reports go")
    parser.add_argument(
        "--causal-reports", type=Path, required=True, help="the deployable protocol's reports"
    )
    parser.add_argument("--params", type=Path, default=PARAMS_FILE)
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    log = setup_logging("evaluate")
    params = load_params(args.params)
    settings = from_params(EvaluateSettings, params.get("evaluate"), "evaluate")
    lowpass = causal_lowpass(from_params(LowPass, params.get("filter"), "filter"))
    start = time.perf_counter()
    # with the simulator's truth where the data has one: evaluate takes it off before any
    # estimator runs and scores their estimates against it too
    manoeuvres = read_dataset(args.data, read_split(args.split)["test"], truth=True)
    result, causal = evaluate_protocols(
        manoeuvres, args.models, args.causal, settings, lowpass, seed_of(params)
    )
    result.ablation = ablate_filters(manoeuvres, args.models, settings)
    powered_ids = read_powered_test(args.split)
    if powered_ids:
        log.info("the powered test campaign: %d manoeuvres", len(powered_ids))
        result.powered = evaluate_estimators(
            read_dataset(args.data, powered_ids, truth=True),
            args.models,
            settings,
            seed_of(params),
            draw_plots=False,
        )
    capped = wall_clock_caps(args.models, result.estimators)
    result.budget = budget_lines(params, len(manoeuvres), len(powered_ids), capped)
    write_reports(result, args.reports)
    causal.write(args.causal_reports)
    seconds = time.perf_counter() - start
    # bench/bench_pipeline.py reads the time from this line
    log.info("wrote %s/ in %.1f s (%s)", args.reports, seconds, ", ".join(result.estimators))
    log.info("and %s/ (rebuilt: %s)", args.causal_reports, ", ".join(causal.rebuilt))
    return 0


if __name__ == "__main__":
    run_stage(main)
