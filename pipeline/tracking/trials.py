"""One nested MLflow run per tuning or search trial (`TrialRuns`), its run name, and a filter
tuning's result in its stage run (`log_tuning`)."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

from pipeline.tracking.provenance import flatten
from pipeline.tracking.runs import OFFLINE_RUN, log_artifact, log_metrics, log_params, offline
from pipeline.tracking.store import _mlflow, experiment_id


def trial_run_name(estimator: str, number: int, study: str = "") -> str:
    """`ekf-s2-007` for evaluation 7 of a tuning study's stage 2, `rnn-trial-012` otherwise."""
    stage = study.rsplit("-stage", 1)[1] if "-stage" in study else ""
    return (
        f"{estimator}-s{stage}-{number:03d}"
        if stage.isdigit()
        else (f"{estimator}-trial-{number:03d}")
    )


class TrialRuns:
    """One nested run per trial (pipeline.tuning.trials.TrialTracker), opened when the trial
    starts and closed when it ends, so MLflow shows its real start and end times; tagged with
    the stage, estimator, study and trial number. Network trials log their losses per epoch;
    a tuning evaluation logs its cost at step = its rank in the study. Each worker process
    nests its trials under its own stage run; the `study` tag groups the trials of all
    workers on one study. Written with the client in three batched calls per trial (the
    fluent API takes about twice as many transactions), so a tuning evaluation waits on the
    tracking store as little as it can."""

    def __init__(self, estimator: str) -> None:
        self.estimator = estimator
        self.run_ids: dict[str, str] = {}  # trial run name -> run id, for results known later
        self._run_id: str | None = None  # the trial open now

    @contextlib.contextmanager
    def trial(self, number: int, params: dict[str, Any], study: str = "") -> Iterator[str]:
        from mlflow.entities import Param

        if offline() is not None:
            yield OFFLINE_RUN.info.run_id
            return
        mlflow = _mlflow()
        parent = mlflow.active_run()
        client = mlflow.MlflowClient()
        tags = {"trial": str(number), "estimator": self.estimator}
        if study:
            tags["study"] = study
        if parent is not None:
            parent_tags = parent.data.tags
            tags |= {k: parent_tags[k] for k in ("stage", "estimator") if k in parent_tags}
            tags["mlflow.parentRunId"] = parent.info.run_id
        experiment = parent.info.experiment_id if parent else experiment_id()
        name = trial_run_name(self.estimator, number, study)
        run = client.create_run(experiment, tags=tags, run_name=name)
        run_id = run.info.run_id
        self.run_ids[name] = run_id
        flat = [Param(k, str(v)[:500]) for k, v in flatten(params).items()]
        if flat:
            client.log_batch(run_id, params=flat)
        self._run_id = run_id
        status = "FAILED"
        try:
            yield run_id
            status = "FINISHED"
        finally:
            self._run_id = None
            client.set_terminated(run_id, status=status)

    def epoch(self, epoch: int, train_loss: float, val_loss: float) -> None:
        self._log({"train_loss": train_loss, "val_loss": val_loss}, step=epoch)

    def end(
        self, state: str, value: float | None, attrs: dict[str, Any], step: int | None = None
    ) -> None:
        import math

        metrics = {k: float(v) for k, v in attrs.items() if isinstance(v, int | float)}
        if value is not None and math.isfinite(value):
            metrics["best_val_loss"] = float(value)
        self._log(metrics, step=step or 0, tags={"trial_state": state})

    def _log(
        self, metrics: Mapping[str, float], step: int, tags: Mapping[str, str] | None = None
    ) -> None:
        from mlflow.entities import Metric, RunTag

        if offline() is not None:
            return
        if self._run_id is None:
            raise RuntimeError("a trial's results are logged inside its trial() context")
        now = int(time.time() * 1000)
        client = _mlflow().MlflowClient()
        client.log_batch(
            self._run_id,
            metrics=[Metric(k, float(v), now, step) for k, v in metrics.items()],
            tags=[RunTag(k, v) for k, v in (tags or {}).items()],
        )

    def log_after(self, name: str, metrics: Mapping[str, float | None], step: int = 0) -> None:
        """Results known only after the study (a tuning evaluation's validation cost) on the
        finished run of trial `name`; a trial this process did not run is left alone."""
        import math

        from mlflow.entities import Metric

        run_id = self.run_ids.get(name)
        values = {k: float(v) for k, v in metrics.items() if v is not None and math.isfinite(v)}
        if run_id is None or not values or offline() is not None:
            return
        now = int(time.time() * 1000)
        _mlflow().MlflowClient().log_batch(
            run_id, metrics=[Metric(k, v, now, step) for k, v in values.items()]
        )


def log_tuning(
    tuning: Any,
    name: str,
    seed: int,
    files: Mapping[str, Path],
    tracker: TrialRuns | None,
) -> None:
    """Filter `name`'s tuning (a pipeline.tuning.tune_result.FilterTuning: not imported, since
    every stage imports tracking) into the open stage run: what it ran with and its best parameters
    (params), its metrics, `files` (artifact folder -> file: the model, the report), and each
    evaluation's validation cost on that evaluation's trial run of `tracker`."""
    log_params(tuning.params(seed))
    log_params({f"best.{k}": repr(v) for k, v in tuning.best.params.items()})
    log_metrics(tuning.metrics())
    for folder, path in files.items():
        log_artifact(path, folder)
    if tracker is not None:
        for t in tuning.trials():
            trial = trial_run_name(name, t["number"], f"-stage{t['stage']}")
            tracker.log_after(trial, {"val_cost": t["val_cost"]})
