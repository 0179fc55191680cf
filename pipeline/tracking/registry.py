"""The model registry: an estimator packaged as a registered model version, its aliases, and
`champion` moved to a merged evaluation's challengers.
"""

from __future__ import annotations

import logging
import os
import warnings
from collections.abc import Mapping, Sequence
from typing import Any

from pipeline.tracking.store import _mlflow

CHAMPION, CHALLENGER = "champion", "challenger"


def log_estimator_model(
    entry: Any,
    model: Any,
    params: Mapping[str, Any],
    tags: Mapping[str, str],
    metrics: Mapping[str, float],
    dataset: Any | None = None,
    description: str = "",
) -> str:
    """A trained estimator packaged as a pyfunc model (pipeline.mlflow_model.PackagedModel) on
    the active run, named `<estimator>-<protocol>`, registered as a new version of
    `entry.registered_model` with `tags`; its tuned parameters are the model's params, its KPIs
    `metrics` are logged to the run after the model so that they belong to it (and to
    `dataset`), `description` (its model card) the version's. The signature names the
    canonical input channels (SI units, also in the model's metadata) and the outputs (rad).
    Returns the version."""
    from mlflow.models import ModelSignature
    from mlflow.types import ColSpec, Schema

    from pipeline.schema import UNITS

    mlflow = _mlflow()
    # MLflow draws a progress bar per artifact copied, cursor codes in a `dvc repro` log
    os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")
    signature = ModelSignature(
        inputs=Schema([ColSpec("double", c) for c in model.inputs]),
        outputs=Schema([ColSpec("double", c) for c in model.outputs]),
    )
    units = {c: UNITS.get(c, "rad") for c in (*model.inputs, *model.outputs)}
    pyfunc_log = logging.getLogger("mlflow.pyfunc")
    level = pyfunc_log.level
    # its warning about pickling the python model, once per model: the pickle holds only the
    # estimator's name, its files travel as the model's artifacts
    pyfunc_log.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # pip-requirements hints about the local project
            info = mlflow.pyfunc.log_model(
                name=f"{entry.estimator}-{entry.protocol}",
                python_model=model.python_model,
                artifacts=dict(model.artifacts),
                signature=signature,
                # pinned rather than inferred (inference imports the model in a subprocess,
                # seconds per model); the project itself must be installed where it loads
                pip_requirements=_requirements(),
                metadata={"units": units, "protocol": entry.protocol},
                params={k: str(v)[:500] for k, v in params.items()},
                tags={"estimator": entry.estimator, "protocol": entry.protocol},
                registered_model_name=entry.registered_model,
            )
    finally:
        pyfunc_log.setLevel(level)
    if metrics:
        mlflow.log_metrics(dict(metrics), model_id=info.model_id, dataset=dataset)
    version = str(info.registered_model_version)
    client = mlflow.MlflowClient()
    # the LoggedModel that holds the KPIs; this store leaves the version's model_id unset
    own = {"estimator": entry.estimator, "model_id": info.model_id}
    for key, value in {**own, **tags}.items():
        client.set_model_version_tag(entry.registered_model, version, key, str(value))
    if description:
        client.update_model_version(entry.registered_model, version, description=description)
    return version


def _requirements() -> list[str]:
    from importlib.metadata import PackageNotFoundError, version

    out = []
    for package in ("numpy", "pandas", "scipy", "numba", "torch"):
        try:
            out.append(f"{package}=={version(package).split('+')[0]}")
        except PackageNotFoundError:
            out.append(package)
    return out


def set_alias(model_name: str, alias: str, version: str) -> None:
    _mlflow().MlflowClient().set_registered_model_alias(model_name, alias, version)


def promote(reports_digest: str, model_names: Sequence[str]) -> dict[str, str]:
    """After the pull request of an evaluation is merged: `champion` of each registered model
    to the version that evaluation logged as its challenger (the one chosen on validation),
    found by the digest of its git-tracked reports. Returns {model: version} of the moves;
    a model without such a version keeps its champion."""
    client = _mlflow().MlflowClient()
    moved = {}
    for name in model_names:
        try:
            found = client.search_model_versions(
                f"name = '{name}' and tags.reports_digest = '{reports_digest}'"
            )
        except Exception as err:  # a model never registered on this server
            if "RESOURCE_DOES_NOT_EXIST" in str(err):
                continue
            raise
        chosen = [v.version for v in found if v.tags.get("challenger") == "true"]
        if chosen:
            moved[name] = str(max(int(v) for v in chosen))
            set_alias(name, CHAMPION, moved[name])
    return moved
