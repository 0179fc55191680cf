"""Every trained estimator as an MLflow pyfunc model.

The model holds the estimator's own files (models/filters/<name>.json, or the network or hybrid
folder) as its one artifact, a models folder laid out as the project's, and loads them with the
project's loader (pipeline.estimators.registry), so an MLflow model and
`sideslip predict` are one implementation. Its input is a DataFrame of named canonical
channels in SI units (pipeline.schema: vx m/s, ax and ay m/s^2, yaw_rate rad/s, delta rad,
wheel forces N), one row per 100 Hz sample of one cleaned manoeuvre; its output beta_hat and
beta_std (rad). pipeline.tracking.log_estimator_model logs one.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mlflow.pyfunc
import pandas as pd

from pipeline.estimators.catalogue import entry
from pipeline.estimators.registry import load_estimator
from pipeline.predict import required_inputs

MODEL_ARTIFACT = "models"  # the artifact: a models/ folder holding this one estimator
OUTPUTS = ("beta_hat", "beta_std")


class EstimatorModel(mlflow.pyfunc.PythonModel):
    """A trained sideslip estimator, loaded from its files when MLflow loads the model."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.estimator: Any = None

    def load_context(self, context: Any) -> None:
        self.estimator = load_estimator(self.name, Path(context.artifacts[MODEL_ARTIFACT]))

    def predict(self, context: Any, model_input: pd.DataFrame, params: Any = None) -> pd.DataFrame:
        out = self.estimator.predict(model_input.reset_index(drop=True))
        return pd.DataFrame({k: out[k].to_numpy(dtype=float) for k in OUTPUTS})


@dataclass(frozen=True)
class PackagedModel:
    """What pipeline.tracking.log_estimator_model logs: the python model, its artifacts (a
    models/ folder holding only this estimator) and the channels it reads."""

    python_model: EstimatorModel
    artifacts: dict[str, str]
    inputs: tuple[str, ...]
    outputs: tuple[str, ...] = OUTPUTS


def package(name: str, model_path: str | Path, workdir: str | Path) -> PackagedModel:
    """The estimator whose files are at `model_path`, copied into `workdir`/models/ as the
    project lays them out; its inputs are those `sideslip predict` checks
    (pipeline.predict.required_inputs)."""
    models = Path(workdir) / name / "models"
    target = entry(name).model_path(models)
    target.parent.mkdir(parents=True, exist_ok=True)
    if Path(model_path).is_dir():
        shutil.copytree(model_path, target)
    else:
        shutil.copy2(model_path, target)
    inputs = required_inputs(load_estimator(name, models))
    return PackagedModel(EstimatorModel(name), {MODEL_ARTIFACT: str(models)}, tuple(inputs))
