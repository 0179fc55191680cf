"""Run trained estimators over manoeuvres and score them against the reference sideslip.

Each estimator receives the cleaned canonical frame (unfiltered; it does its own
preprocessing, e.g. the networks' low-pass) and is scored against that frame's ``beta``, the
unfiltered optical reference, with the KPIs of pipeline.metrics. The evaluate stage
(pipeline.evaluate) and the hybrid stage's validation choice both score through here; this
module knows nothing of reports, so editing those does not rerun the hybrids.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm import tqdm

from pipeline import metrics
from pipeline.estimators import catalogue
from pipeline.estimators.registry import (
    Estimator,
    load_estimator,
    model_path,
    not_applicable_reason,
)
from pipeline.schema import REFERENCE, TIME, Manoeuvre

log = logging.getLogger(__name__)

PREDICTION_COLUMNS = ("beta_hat", "beta_std")


@dataclass
class ScoredPredictions:
    """Predictions per estimator and manoeuvre, and the per-manoeuvre KPI table."""

    predictions: dict[str, dict[str, pd.DataFrame]]
    per_manoeuvre: pd.DataFrame
    seconds: dict[str, float] = field(default_factory=dict)


def load_available(
    names: Iterable[str], models_dir: str | Path, tyre_forces_missing: str | None
) -> tuple[dict[str, Estimator], dict[str, str]]:
    """The estimators that can run here, and for each one that cannot, the reason.

    A tyre variant whose stage found no wheel forces (its model says "not applicable"), a test
    set without them (`tyre_forces_missing`, the reason) or a missing model is an expected
    situation (DESIGN.md: a dataset without tyre forces is valid): a reason, not an error.
    """
    loaded: dict[str, Estimator] = {}
    skipped: dict[str, str] = {}
    for name in names:
        path = model_path(name, models_dir)
        reason = not_applicable_reason(name, models_dir)
        if reason:
            skipped[name] = reason
        elif catalogue.entry(name).needs_tyre_forces and tyre_forces_missing:
            skipped[name] = f"{tyre_forces_missing} (test set)"
        elif not path.exists():
            skipped[name] = f"no trained model at {path}"
        else:
            loaded[name] = load_estimator(name, models_dir)
            if loaded[name].needs_tyre_forces and tyre_forces_missing:
                del loaded[name]
                skipped[name] = f"{tyre_forces_missing} (test set)"
    return loaded, skipped


def predict_manoeuvre(estimator: Estimator, manoeuvre: Manoeuvre) -> pd.DataFrame:
    """The estimator's output on one manoeuvre next to the reference and ay, one row a sample."""
    frame = manoeuvre.data
    try:
        out = estimator.predict(frame)
    except Exception as err:
        err.add_note(f"while running '{estimator.name}' on manoeuvre '{manoeuvre.manoeuvre_id}'")
        raise
    missing = [c for c in PREDICTION_COLUMNS if c not in out.columns]
    if missing or len(out) != len(frame):
        raise ValueError(
            f"estimator '{estimator.name}' on '{manoeuvre.manoeuvre_id}': expected {len(frame)} "
            f"rows with {PREDICTION_COLUMNS}, got {len(out)} rows, missing {missing}"
        )
    result = pd.DataFrame(
        {
            TIME: frame[TIME].to_numpy(),
            REFERENCE: frame[REFERENCE].to_numpy() if REFERENCE in frame else np.nan,
            "ay": frame["ay"].to_numpy(),
        }
    )
    extra = out.reset_index(drop=True)
    for column in extra.columns:
        if column not in result.columns:
            result[column] = extra[column].to_numpy()
    return result


def score(
    name: str,
    manoeuvre: Manoeuvre,
    prediction: pd.DataFrame,
    ay_threshold: float,
    interval_confidence: float = 0.95,
) -> dict[str, object]:
    """One row of the per-manoeuvre table: the KPIs and the sums of the interval KPIs."""
    values = metrics.manoeuvre_kpis(
        prediction[REFERENCE].to_numpy(),
        prediction["beta_hat"].to_numpy(),
        prediction["ay"].to_numpy(),
        ay_threshold,
    )
    intervals = metrics.manoeuvre_uncertainty(
        prediction[REFERENCE].to_numpy(),
        prediction["beta_hat"].to_numpy(),
        prediction["beta_std"].to_numpy(),
        interval_confidence,
    )
    return {
        "estimator": name,
        "manoeuvre_id": manoeuvre.manoeuvre_id,
        "type": manoeuvre.type,
        "esc": manoeuvre.esc,
        **values,
        **intervals,
    }


def run_estimators(
    estimators: Mapping[str, Estimator],
    manoeuvres: Sequence[Manoeuvre],
    ay_threshold: float,
    progress: bool = True,
    interval_confidence: float = 0.95,
) -> ScoredPredictions:
    """Every estimator on every manoeuvre: predictions and the per-manoeuvre KPI table."""
    without_reference = [m.manoeuvre_id for m in manoeuvres if REFERENCE not in m.data]
    if without_reference:
        raise ValueError(f"manoeuvres without reference '{REFERENCE}': {without_reference[:5]}")
    predictions: dict[str, dict[str, pd.DataFrame]] = {}
    rows: list[dict[str, object]] = []
    seconds: dict[str, float] = {}
    for name, estimator in estimators.items():
        start = time.perf_counter()
        predictions[name] = {}
        bar = tqdm(
            manoeuvres,
            desc=f"evaluate {name}",
            unit="manoeuvre",
            disable=None if progress else True,
        )
        for manoeuvre in bar:
            prediction = predict_manoeuvre(estimator, manoeuvre)
            predictions[name][manoeuvre.manoeuvre_id] = prediction
            rows.append(score(name, manoeuvre, prediction, ay_threshold, interval_confidence))
        seconds[name] = time.perf_counter() - start
        invalid = sum(int(r["n_invalid"]) for r in rows if r["estimator"] == name)
        log.info(
            "%s: %d manoeuvres in %.1f s%s",
            name,
            len(manoeuvres),
            seconds[name],
            f", {invalid} samples without an estimate (not scored)" if invalid else "",
        )
    columns = [
        "estimator",
        "manoeuvre_id",
        "type",
        "esc",
        *metrics.PER_MANOEUVRE_COLUMNS,
        *metrics.UNCERTAINTY_COLUMNS,
    ]
    return ScoredPredictions(predictions, pd.DataFrame(rows, columns=columns), seconds)
