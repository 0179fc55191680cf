"""One way to load any trained estimator by its name, for evaluate and predict."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Protocol

import pandas as pd

from pipeline.estimators.catalogue import DATA_DRIVEN, HYBRID, MODEL_BASED, entry, names
from pipeline.estimators.catalogue import ESTIMATORS as ESTIMATORS  # re-exported
from pipeline.estimators.catalogue import NOT_APPLICABLE_FILE as NOT_APPLICABLE_FILE
from pipeline.estimators.catalogue import NotApplicableError as NotApplicableError

FILTERS = names(MODEL_BASED)
NETWORKS = names(DATA_DRIVEN)
HYBRIDS = names(HYBRID)


class Estimator(Protocol):
    """A trained estimator that runs on one canonical (cleaned, unfiltered) manoeuvre."""

    name: str
    needs_tyre_forces: bool

    def predict(self, frame: pd.DataFrame) -> pd.DataFrame:
        """Columns beta_hat and beta_std (rad; NaN where the estimator has no uncertainty),
        one row per row of `frame`, plus any diagnostics the estimator offers."""
        ...


def model_path(name: str, models_dir: str | Path = "models") -> Path:
    return entry(name).model_path(models_dir)


def not_applicable_reason(name: str, models_dir: str | Path = "models") -> str | None:
    """The reason its stage gave for not building `name`, or None for a model (or none)."""
    path = model_path(name, models_dir)
    marker = path / NOT_APPLICABLE_FILE if path.is_dir() else path
    if not marker.is_file():
        return None
    try:
        blob = json.loads(marker.read_text())
    except ValueError:
        return None
    reason = blob.get("not_applicable") if isinstance(blob, dict) else None
    return str(reason) if reason else None


def load_estimator(name: str, models_dir: str | Path = "models") -> Estimator:
    path = model_path(name, models_dir)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no trained '{name}' (run its tune/search stage)")
    reason = not_applicable_reason(name, models_dir)
    if reason:
        raise NotApplicableError(f"{name} is not available in this project: {reason}")
    if name in FILTERS:
        from pipeline.estimators.filters import load_filter

        return load_filter(path)
    if name in HYBRIDS:
        from pipeline.estimators.hybrids import load_hybrid

        return load_hybrid(path)
    from pipeline.estimators.networks import load_network

    return load_network(path)
