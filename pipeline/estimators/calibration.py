"""The post-hoc calibration of a standard deviation: beta_std = sqrt(scale^2 var + floor^2).

One fit for every estimator whose own spread is not in radians of real error: the networks'
MC-dropout variance (pipeline.estimators.uncertainty) and the filters' first-order covariance
(pipeline.tuning.tune_calibration), both fitted on the validation manoeuvres by maximising the Gaussian
likelihood of the residuals. The floor carries the homoscedastic part the spread does not see.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import minimize

# bounds of the fit, relative to the residual RMS (floor) or absolute (scale), finite so that
# a degenerate set cannot run away; the floor does reach its lower bound when the MC spread
# alone explains the residuals (the LSTMs of the default search)
_SCALE_BOUNDS = (1e-4, 1e4)
_FLOOR_BOUNDS = (1e-6, 10.0)


def fit_calibration(residual: np.ndarray, var_mc: np.ndarray) -> tuple[float, float, float]:
    """(scale, floor, mean NLL) minimising the Gaussian negative log-likelihood of the
    residuals (rad) under variances scale^2 var_mc + floor^2 (var_mc in rad^2).

    Without any MC spread the likelihood does not depend on the scale: scale is 0 and the
    floor is the residual RMS, the closed-form maximum.
    """
    residual = np.asarray(residual, dtype=float)
    var_mc = np.asarray(var_mc, dtype=float)
    if residual.shape != var_mc.shape or residual.size == 0:
        raise ValueError(f"residual and var_mc need one non-empty shape: {residual.shape}")
    if not (np.all(np.isfinite(residual)) and np.all(np.isfinite(var_mc))):
        raise ValueError("residuals and MC variances must be finite")
    rms = float(np.sqrt(np.mean(residual**2)))
    if rms == 0:
        raise ValueError("residuals are all zero: nothing to calibrate")
    # in units of the residual RMS, so that both log-parameters start near 0
    r2 = (residual / rms) ** 2
    v = np.clip(var_mc, 0.0, None) / rms**2
    if not np.any(v > 0):
        return 0.0, rms, _nll(r2, np.ones_like(r2), rms)

    def objective(theta: np.ndarray) -> tuple[float, np.ndarray]:
        a2, b2 = math.exp(2 * theta[0]), math.exp(2 * theta[1])
        s2 = a2 * v + b2
        w = 1.0 / s2 - r2 / s2**2  # d NLL / d s2, times 2
        value = 0.5 * float(np.mean(np.log(s2) + r2 / s2))
        grad = np.array([float(np.mean(w * a2 * v)), float(np.mean(w * b2))])
        return value, grad

    # start by sharing the residual variance equally between the two terms
    a0 = 0.5 * math.log(0.5 / max(float(np.mean(v)), 1e-300))
    theta0 = np.array([np.clip(a0, *np.log(_SCALE_BOUNDS)), math.log(math.sqrt(0.5))])
    bounds = [tuple(np.log(_SCALE_BOUNDS)), tuple(np.log(_FLOOR_BOUNDS))]
    result = minimize(objective, theta0, jac=True, method="L-BFGS-B", bounds=bounds)
    scale, floor = math.exp(result.x[0]), math.exp(result.x[1]) * rms
    return scale, floor, _nll(r2, scale**2 * v + (floor / rms) ** 2, rms)


def _nll(r2: np.ndarray, s2: np.ndarray, rms: float) -> float:
    """Mean Gaussian NLL per sample in radians, from quantities in units of the residual RMS."""
    return float(0.5 * np.mean(np.log(2 * np.pi * s2 * rms**2) + r2 / s2))


__all__ = ["fit_calibration"]
