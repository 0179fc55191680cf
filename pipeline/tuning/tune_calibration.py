"""The tuned filter's beta_std calibration on validation (`calibrate_filter_std`): the
networks' Gaussian-likelihood fit of sqrt(scale^2 std_P^2 + floor^2), with the 95 % coverage
and ANEES before and after (`interval_summary`)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd

from pipeline.estimators.calibration import fit_calibration
from pipeline.estimators.filter_config import FilterConfig
from pipeline.estimators.filters import SideslipFilter


def interval_summary(
    beta: Sequence[np.ndarray], beta_hat: Sequence[np.ndarray], beta_std: Sequence[np.ndarray]
) -> dict[str, float]:
    """Coverage of the 95 % interval (pooled over samples) and ANEES (mean over manoeuvres of
    the time-averaged NEES), as the evaluate stage defines them (pipeline.metrics)."""
    from pipeline.metrics import manoeuvre_uncertainty

    sums = [manoeuvre_uncertainty(*a) for a in zip(beta, beta_hat, beta_std, strict=True)]
    n = sum(x["n_std"] for x in sums)
    return {
        "coverage_95": sum(x["n_covered"] for x in sums) / n if n else math.nan,
        "anees": float(np.mean([x["nees_sum"] / x["n_std"] for x in sums if x["n_std"]])),
    }


def calibrate_filter_std(
    config: FilterConfig, frames: Mapping[str, pd.DataFrame]
) -> dict[str, Any]:
    """Fit beta_std = sqrt(scale^2 std_P^2 + floor^2) (pipeline.estimators.calibration, the
    networks' fit) to the chosen filter's residuals on `frames` (validation), with the interval
    statistics there before and after."""
    raw = config.with_tuned({"std_scale": 1.0, "std_floor": 0.0})
    flt = SideslipFilter(raw)
    betas, hats, stds = [], [], []
    for frame in frames.values():
        out = flt.predict(frame)
        betas.append(frame["beta"].to_numpy(float))
        hats.append(out["beta_hat"].to_numpy())
        stds.append(out["beta_std"].to_numpy())
    beta, hat, std = (np.concatenate(a) for a in (betas, hats, stds))
    ok = np.isfinite(beta) & np.isfinite(hat) & np.isfinite(std)
    scale, floor, nll = fit_calibration(beta[ok] - hat[ok], std[ok] ** 2)
    cal = raw.with_tuned({"std_scale": scale, "std_floor": floor})
    after = [cal.calibrate_std(x) for x in stds]
    return {
        "method": "gaussian_nll",
        "scale": scale,
        "floor_rad": floor,
        "fitted_on": "validation",
        "n_manoeuvres": len(frames),
        "n_samples": int(ok.sum()),
        "nll": nll,
        "before": interval_summary(betas, hats, stds),
        "after": interval_summary(betas, hats, after),
    }
