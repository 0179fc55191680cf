"""A standard deviation for the networks' sideslip estimate: MC dropout, calibrated post hoc.

The epistemic part is the spread of ``passes`` forward passes with the dropout layers active
(Gal and Ghahramani's MC dropout; every trained network here has dropout, and a deep ensemble
would multiply the search's training time). That spread alone is neither in radians of real
error nor aware of the noise the network cannot explain, so it is calibrated on held-out
(validation) manoeuvres:

    beta_std = sqrt(scale^2 * var_mc + floor^2)

with ``scale`` and ``floor`` (rad) maximising the Gaussian likelihood of the validation
residuals beta - beta_hat, where beta_hat is the deterministic eval-mode prediction. The
floor carries the homoscedastic part the dropout spread does not see.

Limits: residuals are autocorrelated within a manoeuvre (the effective sample count is far
smaller than the sample count), and the calibration is marginal over the validation set, not
conditional on the manoeuvre type or the operating point.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd

from pipeline import metrics
from pipeline.estimators.calibration import fit_calibration
from pipeline.estimators.networks import TrainedNetwork
from pipeline.schema import REFERENCE

METHOD = "mc_dropout"


def interval_stats(
    beta: np.ndarray,
    beta_hat: np.ndarray,
    beta_std: np.ndarray,
    confidence: float = 0.95,
) -> dict[str, float]:
    """Coverage of beta_hat +- z std (fraction of samples with a finite, positive std),
    mean interval width (deg) and ANEES, pooled over the samples given (radians in), with the
    same definitions as the evaluate stage's interval KPIs (pipeline.metrics)."""
    sums = metrics.manoeuvre_uncertainty(beta, beta_hat, beta_std, confidence)
    n = sums["n_std"]
    return {
        "confidence": float(confidence),
        "coverage": sums["n_covered"] / n if n else float("nan"),
        "mean_width_deg": sums["width_sum"] / n if n else float("nan"),
        "anees": sums["nees_sum"] / n if n else float("nan"),
        "n": n,
    }


def calibrate_uncertainty(
    network: TrainedNetwork,
    frames: Sequence[pd.DataFrame],
    prefiltered: bool = True,
    *,
    passes: int,
    seed: int,
    stride: int,
    fitted_on: str = "validation",
    confidence: float = 0.95,
) -> TrainedNetwork:
    """A copy of `network` whose spec.uncertainty holds an MC-dropout calibration fitted on
    `frames` (manoeuvres with beta and the network's input channels, including the UKF
    features of an I1U/I2U network): low-passed already (``prefiltered``, the filter stage
    output) or clean. `passes`, `seed` and `stride` are params.yaml search.uncertainty's (the
    stages pass them; their sizing is explained there); the MC variance is computed at every `stride`-th sample and interpolated (TrainedNetwork.mc_variance), in the
    calibration as in every later prediction. The weights and beta_hat are unchanged; the
    calibration set's interval statistics are stored alongside."""
    if not frames:
        raise ValueError("calibrate_uncertainty needs at least one manoeuvre")
    passes = int(passes)
    if passes < 2:
        raise ValueError(f"MC dropout needs at least 2 passes, got {passes}")
    betas, hats, variances = [], [], []
    spec = network.spec
    for k, frame in enumerate(frames):
        source = f"calibration manoeuvre {k}"
        if REFERENCE not in frame.columns:
            raise ValueError(f"{source}: no '{REFERENCE}' column to calibrate against")
        filtered = frame if prefiltered else network.lowpass_inputs(frame)
        x = network.normalised_inputs(filtered, source)
        hats.append(network.predict_normalised(x) * spec.y_std + spec.y_mean)
        if spec.dropout > 0:
            variances.append(network.mc_variance(x, passes, seed, stride))
        else:
            variances.append(np.zeros(len(x)))
        betas.append(frame[REFERENCE].to_numpy(dtype=float))
    beta, beta_hat, var_mc = (np.concatenate(a) for a in (betas, hats, variances))
    valid = np.isfinite(beta)
    scale, floor, nll = fit_calibration(beta[valid] - beta_hat[valid], var_mc[valid])
    beta_std = np.sqrt(scale**2 * var_mc + floor**2)
    stats = interval_stats(beta[valid], beta_hat[valid], beta_std[valid], confidence)
    mc_std_deg = np.degrees(np.sqrt(var_mc[valid]))
    calibration: dict[str, Any] = {
        "method": METHOD,
        "passes": passes,
        "seed": int(seed),
        "stride": int(stride),
        "scale": scale,
        "floor": floor,
        "fitted_on": fitted_on,
        "n_manoeuvres": len(frames),
        "n_samples": int(valid.sum()),
        "nll": nll,
        "residual_rms_deg": float(np.degrees(np.sqrt(np.mean((beta - beta_hat)[valid] ** 2)))),
        "mc_std_median_deg": float(np.median(mc_std_deg)),
        "mc_std_p95_deg": float(np.percentile(mc_std_deg, 95)),
        "fit_interval": stats,
    }
    out_spec = copy.deepcopy(spec)
    out_spec.uncertainty = calibration
    return TrainedNetwork(out_spec, copy.deepcopy(network.module))


__all__ = [
    "calibrate_uncertainty",
    "fit_calibration",
    "interval_stats",
]
