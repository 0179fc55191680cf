"""One way to load any trained estimator by its name, for evaluate and predict."""

from __future__ import annotations

from pathlib import Path
from typing import Protocol

import pandas as pd

FILTERS = ("ekf", "ekf_tyre", "ukf", "ukf_tyre")
NETWORKS = ("ffnn", "ffnn_tyre", "rnn", "rnn_tyre")
HYBRIDS = ("hybrid", "hybrid_tyre")
ESTIMATORS = (*FILTERS, *NETWORKS, *HYBRIDS)


class Estimator(Protocol):
    """A trained estimator that runs on one canonical (cleaned, unfiltered) manoeuvre."""

    name: str
    needs_tyre_forces: bool

    def predict(self, frame: pd.DataFrame) -> pd.DataFrame:
        """Columns beta_hat and beta_std (rad; NaN where the estimator has no uncertainty),
        one row per row of `frame`, plus any diagnostics the estimator offers."""
        ...


def model_path(name: str, models_dir: str | Path = "models") -> Path:
    models_dir = Path(models_dir)
    if name in FILTERS:
        return models_dir / "filters" / f"{name}.json"
    if name in NETWORKS:
        return models_dir / "networks" / name
    if name in HYBRIDS:
        return models_dir / "hybrids" / name
    raise ValueError(f"unknown estimator '{name}'; known: {ESTIMATORS}")


def load_estimator(name: str, models_dir: str | Path = "models") -> Estimator:
    path = model_path(name, models_dir)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no trained '{name}' (run its tune/search stage)")
    if name in FILTERS:
        from pipeline.estimators.filters import load_filter

        return load_filter(path)
    if name in HYBRIDS:
        from pipeline.estimators.hybrids import load_hybrid

        return load_hybrid(path)
    from pipeline.estimators.networks import load_network

    return load_network(path)
