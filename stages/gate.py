"""The regression gate command (not a DVC stage: it judges a finished `dvc repro`).

    python -m stages.gate --baseline main            # a git revision's reports/metrics.json
    python -m stages.gate --baseline old/metrics.json

Exit code 1 with a readable table when any KPI of any estimator worsens beyond the tolerance
in params.yaml (`gate:`); 0 otherwise. The table is also written to reports/gate.md.

When it passes, the MLflow registry's alias `champion` (and `challenger`) moves to the
registered version of the best estimator of this evaluation (pipeline.results.best_estimator:
the lowest geometric mean of its four KPIs in the metrics judged), the version the log_results
stage registered for these reports and models (pipeline.tracking.promote). Without a models/
folder, or with --no-promote, the registry is left alone.
"""

from __future__ import annotations

import argparse
import json
import logging
import subprocess
import sys
from pathlib import Path

from pipeline.gate import Tolerance, compare, markdown_table
from pipeline.schema import DataError
from pipeline.settings import from_params
from stages.common import load_params, run_stage, setup_logging

METRICS = Path("reports/metrics.json")
OUT = Path("reports/gate.md")
MODELS = Path("models")


def load_baseline(ref: str, metrics_path: Path = METRICS) -> dict:
    path = Path(ref)
    if path.is_file():
        return json.loads(path.read_text())
    proc = subprocess.run(
        ["git", "show", f"{ref}:{metrics_path.as_posix()}"], capture_output=True, text=True
    )
    if proc.returncode != 0:
        raise DataError(
            ref,
            None,
            f"neither a file nor a git revision with {metrics_path}: {proc.stderr.strip()}",
        )
    return json.loads(proc.stdout)


def main() -> None:
    log = setup_logging("gate")
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--baseline", required=True, help="a metrics JSON file or a git revision")
    parser.add_argument("--metrics", default=str(METRICS), help="the metrics to judge")
    parser.add_argument(
        "--no-promote",
        action="store_true",
        help="leave the MLflow registry's aliases alone when the gate passes",
    )
    args = parser.parse_args()
    tolerance = from_params(Tolerance, load_params().get("gate"), "gate")
    current_path = Path(args.metrics)
    if not current_path.exists():
        raise DataError(str(current_path), None, "no metrics to judge: run dvc repro first")
    rows = compare(json.loads(current_path.read_text()), load_baseline(args.baseline), tolerance)
    table = markdown_table(rows)
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(f"# Regression gate against {args.baseline}\n\n{table}\n")
    print(table)
    regressed = [r for r in rows if r.regressed]
    if regressed:
        log.error(
            "%d KPI(s) worse than the baseline beyond tolerance %s", len(regressed), tolerance
        )
        sys.exit(1)
    log.info("no KPI worse than the baseline beyond tolerance %s", tolerance)
    if not args.no_promote and MODELS.is_dir():
        promote(json.loads(current_path.read_text()), current_path.parent, MODELS, log)


def promote(metrics: dict, reports: Path, models: Path, log: logging.Logger) -> str | None:
    """Move `champion` to the best estimator's registered version of the evaluation of these
    reports and models; None (and a warning) when log_results did not register it."""
    from pipeline import tracking
    from pipeline.results import best_estimator
    from stages.log_results import results_digest

    best = best_estimator(metrics)
    digest = results_digest(reports, models)
    version = tracking.promote(digest, best)
    if version is None:
        log.warning(
            "no registered model of %s for these reports (digest %s): run `dvc repro` "
            "(its log_results stage registers them); the aliases stay where they were",
            best,
            digest[:12],
        )
    else:
        log.info(
            "MLflow: %s@%s and @%s -> version %s (%s)",
            tracking.REGISTERED_MODEL,
            tracking.CHAMPION,
            tracking.CHALLENGER,
            version,
            best,
        )
    return version


if __name__ == "__main__":
    run_stage(main)
