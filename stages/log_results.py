"""log_results: evaluate's outputs into the MLflow tracking store, whatever DVC skipped.

A DVC stage with `always_changed: true` and no outputs: it runs after every `dvc repro` (so a
fresh clone whose stages were all skipped or restored from the run-cache still gets its
results into the store) and leaves dvc.lock as it was. It never recomputes anything: it reads
reports/ (metrics.json, uncertainty.json, kpi_details.json, the tables and plots) and the
models/ that evaluate scored, and logs one parent run per evaluation with one child per
estimator (pipeline.tracking.log_evaluation), each evaluated estimator also as a registered
pyfunc model. Keyed on the digest of every file it reads (results.evaluation_inputs), so a
rerun on the same dvc.lock logs nothing. Ends by printing the KPI table and the UI's links.

    python -m stages.log_results --reports reports --models models [--params params.yaml]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from pipeline import mlflow_model, mlflow_ui, results, tracking
from stages.common import PARAMS_FILE, load_params, run_stage, setup_logging


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reports", type=Path, default=Path("reports"))
    parser.add_argument("--models", type=Path, default=Path("models"))
    parser.add_argument("--params", type=Path, default=PARAMS_FILE)
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    log = setup_logging("log_results")
    params = load_params(args.params)
    source = Path(str(params.get("data", {}).get("log_dir", "unknown"))).name
    evaluation = results.read_evaluation(
        args.reports,
        args.models,
        # the key of an evaluation in the store: the content of what this stage reads
        digest=tracking.files_digest(results.evaluation_inputs(args.reports, args.models)),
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
            test_set=results.test_manoeuvres(args.reports),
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
    state = "logged as" if logged else "already in the store:"
    log.info("evaluation %s %s run %s", evaluation.digest[:12], state, parent)
    print(results.kpi_table(evaluation))
    print(mlflow_ui.instructions(parent))
    return 0


if __name__ == "__main__":
    run_stage(main)
