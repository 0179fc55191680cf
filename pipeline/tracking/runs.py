"""One MLflow run per stage execution and what a stage logs on it.

`stage_run` opens the run, tagged so that a run in the UI can be traced back to the exact
pipeline state (stage, estimator, git commit, digests of the stage's params and of its input
data), or, with the tracking server down, none: every logging call here then does nothing.
"""

from __future__ import annotations

import contextlib
import logging
import warnings
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from types import SimpleNamespace
from typing import Any

from pipeline.tracking.provenance import files_digest, flatten, git_commit, params_digest
from pipeline.tracking.store import _mlflow, experiment_id, probe

# Why MLflow tracking is off in this process, or None. stage_run sets it when the tracking
# server does not answer: an outage then costs the stage's MLflow records (its run, params,
# trials), never its DVC outputs, and every logging call below does nothing. The evaluation
# itself is replayed from the files by `python -m stages.log_results` once the server is back.
_offline: str | None = None
OFFLINE_RUN = SimpleNamespace(
    info=SimpleNamespace(run_id="offline (tracking server down)", experiment_id=None)
)


def offline() -> str | None:
    return _offline


LONG_STAGES = ("tune", "search", "hybrid", "causal")


@contextlib.contextmanager
def stage_run(
    stage: str,
    params: Mapping[str, Any],
    inputs: Iterable[str | Path] = (),
    estimator: str | None = None,
    run_name: str | None = None,
) -> Iterator[Any]:
    """An MLflow run for one stage execution, with the pipeline's tags and params logged; with
    the tracking server down, a warning and no run (`offline`): the stage runs all the same."""
    global _offline
    _offline = probe()
    if _offline is not None:
        logging.getLogger(__name__).warning(
            "MLflow tracking is off for %s: %s. Its outputs are written as usual; its run, "
            "params and trials are not logged (the evaluation is: run `python -m "
            "stages.log_results` once the server is back)",
            stage,
            _offline,
        )
        yield OFFLINE_RUN
        return
    mlflow = _mlflow()
    inputs = [p for p in inputs if Path(p).exists()]
    tags = {
        "stage": stage,
        "git_commit": git_commit(),
        "params_digest": params_digest(params),
        "inputs_digest": files_digest(inputs) if inputs else "none",
        "inputs": ",".join(str(p) for p in inputs),
    }
    if estimator:
        tags["estimator"] = estimator
    name = run_name or (f"{stage}@{estimator}" if estimator else stage)
    with mlflow.start_run(
        run_name=name,
        tags=tags,
        experiment_id=experiment_id(),
        # CPU, memory (and GPU where there is one) every 10 s of the stages that take minutes
        log_system_metrics=stage in LONG_STAGES,
    ) as run:
        log_params(params)
        yield run


@contextlib.contextmanager
def child_run(
    name: str, params: Mapping[str, Any] | None = None, tags: Mapping[str, str] | None = None
) -> Iterator[Any]:
    """A nested run under the active one (one per tuning trial or search trial), with the
    parent's `stage` and `estimator` tags, so the README's tag filters find the trials too."""
    if _offline is not None:
        yield OFFLINE_RUN
        return
    mlflow = _mlflow()
    parent = mlflow.active_run()
    experiment = parent.info.experiment_id if parent else experiment_id()
    run_tags = {}
    if parent is not None:
        parent_tags = mlflow.get_run(parent.info.run_id).data.tags
        run_tags = {k: parent_tags[k] for k in ("stage", "estimator") if k in parent_tags}
    run_tags |= dict(tags or {})
    with mlflow.start_run(
        run_name=name, nested=True, experiment_id=experiment, tags=run_tags
    ) as run:
        if params:
            mlflow.log_params({k: str(v)[:500] for k, v in flatten(params).items()})
        yield run


def log_dataset(manifest: Any, name: str, source: str, context: str) -> None:
    """Record a dataset (its manifest) as a run input, so MLflow shows its digest."""
    if _offline is not None:
        return
    mlflow = _mlflow()
    with warnings.catch_warnings():
        # a local path 'can be interpreted in multiple ways', and the manifest's integer
        # columns draw a schema hint: both are about model serving, not a dataset record
        warnings.simplefilter("ignore", UserWarning)
        dataset = mlflow.data.from_pandas(manifest, source=source, name=name)
        mlflow.log_input(dataset, context=context)


def log_split(
    manifest: Any, split: Mapping[str, Any], source: str, subsets=("train", "val")
) -> None:
    """The manoeuvres a stage fits and selects on as the run's inputs, one dataset per subset
    (the manifest's rows of its ids; context = the subset), so that a run says what it saw."""
    for subset in subsets:
        ids = set(split.get(subset, ()))
        if ids:
            rows = manifest[manifest["manoeuvre_id"].isin(ids)].reset_index(drop=True)
            log_dataset(rows, subset, source, subset)


def set_tag(key: str, value: str) -> None:
    if _offline is not None:
        return
    _mlflow().set_tag(key, value[:5000])


def log_metrics(metrics: Mapping[str, float], step: int | None = None) -> None:
    if _offline is not None:
        return
    mlflow = _mlflow()
    mlflow.log_metrics({k: float(v) for k, v in metrics.items()}, step=step)


def log_artifact(path: str | Path, artifact_path: str | None = None) -> None:
    """A file on the active run, under `artifact_path` (a model and a report of the same name
    must not share one: the second would replace the first)."""
    if _offline is not None:
        return
    _mlflow().log_artifact(str(path), artifact_path=artifact_path)


def log_params(params: Mapping[str, Any]) -> None:
    """Params of the active run (values as text, MLflow's 500-character cap)."""
    if _offline is not None:
        return
    flat = {k: str(v)[:500] for k, v in flatten(params).items()}
    items = list(flat.items())
    for start in range(0, len(items), 100):  # MLflow caps a batch at 100 params
        _mlflow().log_params(dict(items[start : start + 100]))


def log_artifacts(folder: str | Path, artifact_path: str | None = None) -> None:
    if _offline is not None:
        return
    _mlflow().log_artifacts(str(folder), artifact_path=artifact_path)


def log_torch_model(name: str, module: Any, example: Any, output: Any, folder: str | Path) -> None:
    """A trained network on the active run: as an MLflow PyTorch model (`example` in, `output`
    out, for its signature) and as the pipeline's own folder `folder` (which applies the
    low-pass and normalisation itself), under `<name>_network`."""
    if _offline is not None:
        return
    import torch
    from mlflow.models import infer_signature

    mlflow = _mlflow()
    with warnings.catch_warnings():
        # torch.export's notice about nn.LSTM's flat weights; the pickled model is unaffected
        warnings.simplefilter("ignore", UserWarning)
        mlflow.pytorch.log_model(
            module,
            name=name,
            input_example=example,
            signature=infer_signature(example, output),
            # pinned rather than inferred: inference re-imports the model in a subprocess
            pip_requirements=[f"torch=={torch.__version__.split('+')[0]}", "numpy"],
        )
    mlflow.log_artifacts(str(folder), artifact_path=f"{name}_network")
