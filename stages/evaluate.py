"""evaluate: every available trained estimator on the test set -> KPIs, tables, findings, plots.

Reads the test ids of the split, their cleaned manoeuvres (the unfiltered reference beta) and
the models; writes reports/metrics.json and uncertainty.json (DVC metrics), kpi_details.json,
kpi_tables.md, findings.md, per_manoeuvre.csv and plots/evaluate/. One MLflow run per
estimator (its KPIs with their intervals), one per estimator not evaluated (tagged why), one
for the stage (its time and the reports).

    python -m stages.evaluate --data data/clean --split data/split.json --models models \
        --reports reports [--params params.yaml]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from pipeline import tracking
from pipeline.estimators.registry import model_path
from pipeline.evaluate import EvaluateSettings, EvaluationResult, evaluate_estimators
from pipeline.io.canonical import read_dataset, read_split
from pipeline.reporting.write import write_reports
from pipeline.settings import from_params
from stages.common import PARAMS_FILE, load_params, run_stage, seed_of, setup_logging


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True, help="cleaned manoeuvres")
    parser.add_argument("--split", type=Path, required=True, help="split.json (test ids)")
    parser.add_argument("--models", type=Path, required=True, help="the trained models")
    parser.add_argument("--reports", type=Path, required=True, help="where the reports go")
    parser.add_argument("--params", type=Path, default=PARAMS_FILE)
    return parser.parse_args(argv)


def log_runs(result: EvaluationResult, args: argparse.Namespace, seconds: float) -> None:
    """One MLflow run per estimator, one per estimator not evaluated, one for the stage."""
    params = result.settings.mlflow_params(result.seed)
    inputs = [args.data, args.split]
    for name in result.estimators:
        model = model_path(name, args.models)
        with tracking.stage_run("evaluate", params, [*inputs, model], estimator=name):
            tracking.log_metrics(result.estimator_metrics(name))
    for name, why in result.skipped.items():
        with tracking.stage_run("evaluate", {"estimator": name}, estimator=name):
            tag = "not_applicable" if why.startswith("not applicable") else "not_evaluated"
            tracking.set_tag(tag, why)
    with tracking.stage_run("evaluate", params, inputs):
        tracking.log_metrics(
            {"evaluate_s": seconds}
            | {f"predict_s.{k}": v for k, v in result.scored.seconds.items()}
        )
        for name in ("kpi_tables.md", "findings.md", "per_manoeuvre.csv", "kpi_details.json"):
            tracking.log_artifact(args.reports / name)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    log = setup_logging("evaluate")
    params = load_params(args.params)
    settings = from_params(EvaluateSettings, params.get("evaluate"), "evaluate")
    start = time.perf_counter()
    manoeuvres = read_dataset(args.data, read_split(args.split)["test"])
    result = evaluate_estimators(manoeuvres, args.models, settings, seed_of(params))
    write_reports(result, args.reports)
    seconds = time.perf_counter() - start
    log_runs(result, args, seconds)
    # bench/bench_pipeline.py reads the time from this line
    log.info("wrote %s/ in %.1f s (%s)", args.reports, seconds, ", ".join(result.estimators))
    return 0


if __name__ == "__main__":
    run_stage(main)
