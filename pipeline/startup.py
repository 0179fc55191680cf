"""The estimators' start-up transient: the error in the first seconds of each test series
against the error in the rest of it (issue 24).

The clean stage drops the samples below `clean.vx_min` and splits a manoeuvre at any invalid
stretch (pipeline.clean), so every series an estimator sees (a test manoeuvre, or a segment
`<id>~<k>`) begins where the run crossed vx_min, where a hole ended, or at the log's start.
The filters (EKF, UKF) and the LSTM start from an initial state at the series' first sample,
so their transient sits in its first seconds, and the test set's KPIs, which average over the
whole series, cannot tell it from the estimator's steady error. Here each series is cut at
`startup_s` (params.yaml `evaluate.startup_s`) after its first sample and the two parts are
scored apart, pooled over the test set. Against the reference beta, in degrees, as the KPIs
of pipeline.metrics; no bootstrap: a description of where the error is, not a claim.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import pandas as pd

from pipeline.schema import REFERENCE, TIME

# seconds: a sample counts as start-up when it lies less than startup_s - this after the
# series' first one, so that float jitter in a log's time stamps (12.34 + k * 0.01) does not
# move the sample at exactly startup_s into the window
TIME_TOLERANCE_S = 1e-6


@dataclass(frozen=True)
class PartErrors:
    """The errors of one part (start-up or rest) of the series, pooled over the test set."""

    n_series: int  # series with at least one scored sample in this part
    n_samples: int  # scored samples (reference and estimate both finite)
    seconds: float  # n_samples times each series' sample period
    rmse: float  # deg, over all the pooled samples; NaN without one
    me: float  # deg, the largest absolute error among them; NaN without one

    def as_dict(self) -> dict[str, float]:
        return {
            "n_series": self.n_series,
            "n_samples": self.n_samples,
            "seconds": self.seconds,
            "rmse": self.rmse,
            "me": self.me,
        }


@dataclass(frozen=True)
class StartupErrors:
    """One estimator's start-up window against the rest of its series."""

    startup: PartErrors
    rest: PartErrors

    @property
    def ratio(self) -> float:
        """Start-up RMSE / rest RMSE (the issue's target: at most 2); NaN without a rest."""
        return _ratio(self.startup.rmse, self.rest.rmse)

    @property
    def me_ratio(self) -> float:
        """Start-up ME / rest ME; NaN without a rest."""
        return _ratio(self.startup.me, self.rest.me)

    def as_dict(self) -> dict[str, object]:
        """kpi_details.json's entry of one estimator."""
        return {
            "startup": self.startup.as_dict(),
            "rest": self.rest.as_dict(),
            "ratio": self.ratio,
            "me_ratio": self.me_ratio,
        }


def _ratio(num: float, den: float) -> float:
    return num / den if math.isfinite(num) and math.isfinite(den) and den > 0 else math.nan


class _Pool:
    """Running sums of one part over series: sample count, squared error, largest error."""

    def __init__(self) -> None:
        self.n_series = 0
        self.n = 0
        self.seconds = 0.0
        self.sse = 0.0
        self.me = -math.inf

    def add(self, error_deg: np.ndarray, dt: float) -> None:
        if error_deg.size == 0:
            return
        self.n_series += 1
        self.n += int(error_deg.size)
        self.seconds += error_deg.size * dt
        self.sse += float(np.sum(error_deg**2))
        self.me = max(self.me, float(np.max(np.abs(error_deg))))

    def result(self) -> PartErrors:
        if not self.n:
            return PartErrors(0, 0, 0.0, math.nan, math.nan)
        return PartErrors(
            self.n_series, self.n, self.seconds, math.sqrt(self.sse / self.n), self.me
        )


def series_errors(
    series: Mapping[str, pd.DataFrame] | list[pd.DataFrame], startup_s: float
) -> StartupErrors:
    """One estimator's errors in the first `startup_s` seconds of each series against those in
    the rest, pooled over the series: per part the RMSE over all its samples of every series
    together (so a long rest weighs more than a short one), the ME the largest error among
    them, and how many series and seconds the part holds.

    Each series is a frame with the time `t` (s), the reference `beta` and the estimate
    `beta_hat` (rad), one row a sample, as pipeline.scoring.predict_manoeuvre gives it. The
    window starts at the series' first sample (where the estimator starts, whether or not
    that sample is scored) and holds the samples less than `startup_s` after it. A series
    shorter than `startup_s` counts wholly as start-up: it adds to the start-up part and not
    to the rest (not to the rest's series count either). Samples whose reference or estimate
    is NaN are left out, as the KPIs leave them out; a series' seconds are its scored samples
    times its median sample period (a single sample: none)."""
    if not startup_s > 0:
        raise ValueError(f"startup_s must be > 0, got {startup_s}")
    frames = series.values() if isinstance(series, Mapping) else series
    startup, rest = _Pool(), _Pool()
    for frame in frames:
        t = frame[TIME].to_numpy(dtype=float)
        if t.size == 0:
            continue
        beta = frame[REFERENCE].to_numpy(dtype=float)
        error = np.degrees(frame["beta_hat"].to_numpy(dtype=float) - beta)
        valid = np.isfinite(error)
        early = (t - t[0]) < startup_s - TIME_TOLERANCE_S
        dt = float(np.median(np.diff(t))) if t.size > 1 else 0.0
        startup.add(error[valid & early], dt)
        rest.add(error[valid & ~early], dt)
    return StartupErrors(startup.result(), rest.result())


def startup_errors(
    predictions: Mapping[str, Mapping[str, pd.DataFrame]], startup_s: float
) -> dict[str, StartupErrors]:
    """`series_errors` of every estimator of `predictions` ({estimator: {series id: frame}},
    pipeline.scoring.ScoredPredictions.predictions), in its order."""
    return {name: series_errors(by_id, startup_s) for name, by_id in predictions.items()}
