"""log_results: evaluate's outputs into the MLflow tracking store, whatever DVC skipped.

A DVC stage with `always_changed: true` and no outputs: it runs after every `dvc repro` (so a
fresh clone whose stages were all skipped or restored from the run-cache still gets its
results into the store) and leaves dvc.lock as it was. It never recomputes anything: it reads
reports/ (metrics.json, uncertainty.json, kpi_details.json, the tables and plots) and the
models/ that evaluate scored, and logs one parent run per evaluation with one child per
estimator (pipeline.tracking.log_evaluation), each evaluated estimator also as a registered
pyfunc model. Keyed on the digest of every file it reads, so a rerun on the same dvc.lock logs
nothing. Ends by printing the KPI table and the link that compares the estimators.

    python -m stages.log_results --reports reports --models models [--params params.yaml]
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from pathlib import Path
from urllib.parse import quote, urlencode

import pandas as pd

from pipeline import mlflow_model, results, tracking
from stages.common import PARAMS_FILE, load_params, run_stage, setup_logging

MODEL_KINDS = ("filters", "networks", "hybrids", "causal")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reports", type=Path, default=Path("reports"))
    parser.add_argument("--models", type=Path, default=Path("models"))
    parser.add_argument("--params", type=Path, default=PARAMS_FILE)
    return parser.parse_args(argv)


def inputs(reports: Path, models: Path) -> list[Path]:
    """Every file the stage reads: its deps in dvc.yaml, and the stages' reports whose
    validation KPIs choose the challengers. Those are not deps: a folder dep would hash their
    timings/ too, whose wall-clock figures would change dvc.lock on every run; evaluate comes
    after all of them anyway."""
    paths = [reports / name for name in results.REPORT_FILES]
    paths += [reports / results.PLOTS_DIR, reports / results.CAUSAL_METRICS]
    paths += [*(models / kind for kind in MODEL_KINDS)]
    paths += sorted(
        p for folder in results.STAGE_REPORTS for p in (reports / folder).glob("*.json")
    )
    return [p for p in paths if p.exists()]


def results_digest(reports: Path, models: Path) -> str:
    """The key of an evaluation in the store: the content of what this stage reads, which is
    what dvc.lock records of it."""
    return tracking.files_digest(inputs(reports, models))


def test_manoeuvres(reports: Path) -> pd.DataFrame | None:
    """The test manoeuvres (id, type, ESC) of evaluate's per_manoeuvre.csv: the dataset the
    models' KPIs are linked to."""
    path = reports / "per_manoeuvre.csv"
    if not path.is_file():
        return None
    table = pd.read_csv(path, usecols=["manoeuvre_id", "type", "esc"])
    return table.drop_duplicates("manoeuvre_id").reset_index(drop=True)


def ui_base() -> str:
    uri = tracking.tracking_uri()
    if uri.startswith(("http://", "https://")):
        return uri.rstrip("/")
    host = os.environ.get("MLFLOW_HOST", "127.0.0.1")
    return f"http://{host}:{os.environ.get('MLFLOW_PORT', '5000')}"


def results_filter(digest: str) -> str:
    """The runs filter of one evaluation's estimator runs."""
    return f"tags.stage = '{tracking.RESULTS_STAGE}' and tags.results_digest = '{digest}'"


def chart_url(base: str, experiment: str, digest: str) -> str:
    """The experiment page in Chart view showing one evaluation's estimator runs: one bar chart
    per KPI, the estimators side by side, best rmse first. Sorted by a metric rather than by time: the UI then lists
    the runs flat instead of folding them under their parent run."""
    query = urlencode(
        {
            "searchFilter": results_filter(digest),
            "orderByKey": f"metrics.`{results.KPI}rmse`",
            "orderByAsc": "true",
            "compareRunsMode": "CHART",
        },
        quote_via=quote,
    )
    return f"{base}/#/experiments/{experiment}/runs?{query}"


def compare_url(base: str, experiment: str, run_ids: list[str]) -> str:
    """The MLflow UI's compare page of these runs (its route: runs and experiments as JSON
    lists in the query)."""
    runs = quote(json.dumps(run_ids, separators=(",", ":")))
    experiments = quote(json.dumps([experiment]))
    return f"{base}/#/compare-runs?runs={runs}&experiments={experiments}"


def instructions(parent_run_id: str) -> str:
    """How to see the estimators side by side in the MLflow UI (`make ui` first)."""
    experiment = tracking.experiment_id()
    tags = tracking.run_tags(parent_run_id)
    children = tracking.evaluation_children(parent_run_id)
    base = ui_base()
    return "\n".join(
        [
            f"MLflow: '{tags['evaluation']}' (run {parent_run_id}), {len(children)} estimator "
            "runs. With `make ui` running, open",
            f"  the KPIs of every estimator side by side: "
            f"{chart_url(base, experiment, tags['results_digest'])}",
            f"  params and metrics in one table: "
            f"{compare_url(base, experiment, [r.info.run_id for r in children])}",
            f"  by hand: experiment '{tracking.EXPERIMENT}', search "
            f"{results_filter(tags['results_digest'])},",
            "  Sort by rmse, Chart view (the first section holds the four KPIs).",
        ]
    )


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    log = setup_logging("log_results")
    params = load_params(args.params)
    source = Path(str(params.get("data", {}).get("log_dir", "unknown"))).name
    evaluation = results.read_evaluation(
        args.reports,
        args.models,
        digest=results_digest(args.reports, args.models),
        commit=tracking.short_commit(),
        source=source,
    )
    down = tracking.probe()
    if down is not None:
        # the evaluation lives in these files: logging it later replays it whole
        log.warning(
            "%s: the evaluation is not logged. Everything else of this repro is written; "
            "once the server is back, log it with: python -m stages.log_results --reports %s "
            "--models %s",
            down,
            args.reports,
            args.models,
        )
        print(results.kpi_table(evaluation))
        return 0
    entries = results.model_entries(evaluation, args.reports, args.models)
    challengers = results.challengers(entries)
    with tempfile.TemporaryDirectory() as workdir:
        models = {
            (e.estimator, e.protocol): mlflow_model.package(
                e.estimator, e.model_path, Path(workdir) / e.protocol
            )
            for e in entries
        }
        parent, logged = tracking.log_evaluation(
            evaluation,
            models,
            entries,
            challengers,
            test_set=test_manoeuvres(args.reports),
            reports_digest=results.reports_digest(args.reports),
            cards={
                (e.estimator, e.protocol): results.model_card(
                    e, source, evaluation.commit, models[(e.estimator, e.protocol)].inputs
                )
                for e in entries
            },
        )
    for name, entry in sorted(challengers.items()):
        log.info(
            "%s@%s: %s (validation RMSE %.3f deg; champion moves there when its pull request "
            "is merged: python -m stages.promote)",
            name,
            tracking.CHALLENGER,
            entry.estimator,
            entry.validation_rmse,
        )
    if logged:
        log.info("logged evaluation %s as run %s", evaluation.digest[:12], parent)
    else:
        log.info("evaluation %s already in the store (run %s)", evaluation.digest[:12], parent)
    print(results.kpi_table(evaluation))
    print(instructions(parent))
    return 0


if __name__ == "__main__":
    run_stage(main)
