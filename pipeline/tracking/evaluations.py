"""One evaluation as MLflow runs: a parent run with the reports, a child per estimator and
protocol, each evaluated estimator's model registered; and the evaluations already logged.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from pipeline.tracking.registry import CHALLENGER, log_estimator_model, set_alias
from pipeline.tracking.runs import log_metrics, log_params
from pipeline.tracking.store import _mlflow, experiment_id

EVALUATION_STAGE = "evaluation"  # the parent run of one evaluation
RESULTS_STAGE = "evaluate"  # its children, one per estimator (the README's filter)
CAUSAL_STAGE = "evaluate_causal"  # its children of the deployable protocol


def find_evaluation(digest: str) -> Any | None:
    """The finished parent run logged for this results digest, or None."""
    mlflow = _mlflow()
    runs = mlflow.search_runs(
        experiment_ids=[experiment_id()],
        filter_string=(
            f"tags.stage = '{EVALUATION_STAGE}' and tags.results_digest = '{digest}' "
            "and attributes.status = 'FINISHED'"
        ),
        output_format="list",
        max_results=1,
    )
    return runs[0] if runs else None


def run_tags(run_id: str) -> dict[str, str]:
    return dict(_mlflow().get_run(run_id).data.tags)


def evaluation_children(parent_run_id: str) -> list[Any]:
    """The per-estimator runs of an evaluation, in the order they were logged."""
    mlflow = _mlflow()
    runs = mlflow.search_runs(
        experiment_ids=[experiment_id()],
        filter_string=f"tags.mlflow.parentRunId = '{parent_run_id}'",
        output_format="list",
        order_by=["attributes.start_time ASC"],
    )
    return runs


def log_evaluation(
    evaluation: Any,
    models: Mapping[tuple[str, str], Any],
    entries: Sequence[Any],
    challengers: Mapping[str, Any],
    test_set: Any | None = None,
    reports_digest: str = "",
    cards: Mapping[tuple[str, str], str] | None = None,
) -> tuple[str, bool]:
    """One evaluation (pipeline.results.Evaluation) as a parent run with its report files as
    artifacts and one child per estimator (params, KPIs, tags); each of `entries`
    (pipeline.results.ModelEntry: an estimator under a protocol) with its packaged model in
    `models` ((estimator, protocol) -> pipeline.mlflow_model.PackagedModel) also as a pyfunc
    model, registered as a version of its signature's and protocol's registered model, its
    KPIs linked to the model and to `test_set` (a DataFrame of the test manoeuvres, logged as
    a dataset), its model card (`cards`, pipeline.results.model_card) as the version's
    description. `challenger` moves, per
    registered model, to the version of `challengers` (chosen on validation); `champion` is
    left alone (stages/promote.py moves it). Nothing is logged when a finished parent with the
    same digest exists. Returns (parent run id, whether it was logged now)."""
    found = find_evaluation(evaluation.digest)
    if found is not None:
        return found.info.run_id, False
    mlflow = _mlflow()
    common = {
        "results_digest": evaluation.digest,
        "reports_digest": reports_digest,
        "evaluation": evaluation.run_name,
        "git_commit": evaluation.commit,
        "data_source": evaluation.source,
    }
    dataset = None
    if test_set is not None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # see log_dataset
            dataset = mlflow.data.from_pandas(
                test_set, source=evaluation.source, name=f"test set ({evaluation.source})"
            )
    by_estimator: dict[str, list[Any]] = {}
    for entry in entries:
        by_estimator.setdefault(entry.estimator, []).append(entry)
    versions: dict[tuple[str, str], str] = {}
    with mlflow.start_run(
        run_name=evaluation.run_name,
        experiment_id=experiment_id(),
        tags={"stage": EVALUATION_STAGE, **common},
    ) as parent:
        log_params(evaluation.params)
        log_metrics(evaluation.metrics)
        if dataset is not None:
            mlflow.log_input(dataset, context="test")
        for path in evaluation.artifacts:
            if Path(path).is_dir():
                mlflow.log_artifacts(str(path), artifact_path=f"reports/{Path(path).name}")
            else:
                mlflow.log_artifact(str(path), artifact_path="reports")
        for result in evaluation.estimators:
            own = {e.protocol: e for e in by_estimator.get(result.name, [])}
            for protocol, stage in (("zero_phase", RESULTS_STAGE), ("causal", CAUSAL_STAGE)):
                entry = own.get(protocol)
                if protocol == "causal" and entry is None:
                    continue  # no causal model of this estimator: no second run
                with mlflow.start_run(
                    run_name=f"{stage}@{result.name}",
                    nested=True,
                    experiment_id=parent.info.experiment_id,
                    tags={"stage": stage, "protocol": protocol, **common, **result.tags},
                ):
                    log_params(result.params)
                    metrics = result.metrics if protocol == "zero_phase" else {}
                    if entry is None:
                        log_metrics(metrics)
                        continue
                    metrics = metrics or {f"kpi/{k}": v for k, v in entry.test_kpis.items()}
                    challenger = challengers.get(entry.registered_model) is entry
                    tags = {
                        **common,
                        "protocol": protocol,
                        "measurements": entry.measurements,
                        "challenger": str(challenger).lower(),
                        "validation_rmse": str(entry.validation_rmse),
                    }
                    versions[(result.name, protocol)] = log_estimator_model(
                        entry,
                        models[(result.name, protocol)],
                        result.params,
                        tags,
                        metrics,
                        dataset,
                        (cards or {}).get((result.name, protocol), ""),
                    )
    for model_name, entry in challengers.items():
        version = versions.get((entry.estimator, entry.protocol))
        if version is not None:
            set_alias(model_name, CHALLENGER, version)
    return parent.info.run_id, True
