"""MLflow conventions shared by every stage.

One experiment for the pipeline; one run per stage execution, tagged so that a run in the UI
can be traced back to the exact pipeline state: stage, estimator, git commit, and digests of the
stage's params and of its input data.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import subprocess
import time
import warnings
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

EXPERIMENT = "sideslip-pipeline"
DEFAULT_TRACKING_URI = "sqlite:///mlflow.db"


def tracking_uri() -> str:
    """MLFLOW_TRACKING_URI when set (a team server), else the SQLite file in the repository."""
    return os.environ.get("MLFLOW_TRACKING_URI", DEFAULT_TRACKING_URI)


def params_digest(params: Mapping[str, Any]) -> str:
    """A stable digest of a params mapping (key order does not matter)."""
    blob = json.dumps(params, sort_keys=True, default=str).encode()
    return hashlib.md5(blob).hexdigest()


def files_digest(paths: Iterable[str | Path]) -> str:
    """A digest of the content of files and folders (recursively, in sorted order)."""
    digest = hashlib.md5()
    for root in sorted(Path(p) for p in paths):
        files = sorted(root.rglob("*")) if root.is_dir() else [root]
        for path in files:
            if path.is_file():
                digest.update(str(path.relative_to(root.parent)).encode())
                with path.open("rb") as handle:
                    for chunk in iter(lambda: handle.read(1 << 20), b""):
                        digest.update(chunk)
    return digest.hexdigest()


def git_commit() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True, timeout=10
        )
        return out.stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def flatten(params: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested params as dotted keys, the form MLflow's params view shows well."""
    flat: dict[str, Any] = {}
    for key, value in params.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(flatten(value, f"{name}."))
        else:
            flat[name] = value
    return flat


def _mlflow():
    # imported lazily: mlflow takes seconds to import and pure library users never need it
    import mlflow

    mlflow.set_tracking_uri(tracking_uri())
    return mlflow


def experiment_id() -> str:
    """The pipeline's experiment, created on first use. Workers that start together against a
    new server race to create it; the loser reads the winner's, rather than falling back to
    the Default experiment."""
    mlflow = _mlflow()
    for _ in range(5):
        experiment = mlflow.get_experiment_by_name(EXPERIMENT)
        if experiment is not None:
            return experiment.experiment_id
        try:
            return mlflow.create_experiment(EXPERIMENT)
        except Exception:  # RESOURCE_ALREADY_EXISTS from the race, or a transient error
            time.sleep(0.2)
    raise RuntimeError(
        f"cannot create or find the MLflow experiment '{EXPERIMENT}' at {tracking_uri()}"
    )


@contextlib.contextmanager
def stage_run(
    stage: str,
    params: Mapping[str, Any],
    inputs: Iterable[str | Path] = (),
    estimator: str | None = None,
    run_name: str | None = None,
) -> Iterator[Any]:
    """An MLflow run for one stage execution, with the pipeline's tags and params logged."""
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
    with mlflow.start_run(run_name=name, tags=tags, experiment_id=experiment_id()) as run:
        flat = {k: str(v)[:500] for k, v in flatten(params).items()}
        items = list(flat.items())
        for start in range(0, len(items), 100):  # MLflow caps a batch at 100 params
            mlflow.log_params(dict(items[start : start + 100]))
        yield run


@contextlib.contextmanager
def child_run(name: str, params: Mapping[str, Any] | None = None) -> Iterator[Any]:
    """A nested run under the active one (one per tuning trial or search trial)."""
    mlflow = _mlflow()
    parent = mlflow.active_run()
    experiment = parent.info.experiment_id if parent else experiment_id()
    with mlflow.start_run(run_name=name, nested=True, experiment_id=experiment) as run:
        if params:
            mlflow.log_params({k: str(v)[:500] for k, v in flatten(params).items()})
        yield run


def log_dataset(manifest: Any, name: str, source: str, context: str) -> None:
    """Record a dataset (its manifest) as a run input, so MLflow shows its digest."""
    mlflow = _mlflow()
    with warnings.catch_warnings():
        # a local path 'can be interpreted in multiple ways', and the manifest's integer
        # columns draw a schema hint: both are about model serving, not a dataset record
        warnings.simplefilter("ignore", UserWarning)
        dataset = mlflow.data.from_pandas(manifest, source=source, name=name)
        mlflow.log_input(dataset, context=context)


def set_tag(key: str, value: str) -> None:
    _mlflow().set_tag(key, value[:5000])


def log_metrics(metrics: Mapping[str, float], step: int | None = None) -> None:
    mlflow = _mlflow()
    mlflow.log_metrics({k: float(v) for k, v in metrics.items()}, step=step)


def log_artifact(path: str | Path) -> None:
    _mlflow().log_artifact(str(path))
