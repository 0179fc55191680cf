"""The per-manoeuvre metrics of a sideslip estimate (paper section 4.2), the ones every level
scores with: the tuning's costs, the search's selection, the evaluation's KPIs.

Per manoeuvre, in degrees:

- ``rmse``: Eq. 7 over all samples of the manoeuvre,
- ``rmse_nl``: the same over the samples with |ay| >= ``ay_threshold`` (tyres in their non-linear
  range; the paper's 4 m/s^2, params.yaml evaluate.ay_nl, which every level that scores reads),
- ``me``: the absolute maximum error, ``me_nl``: the same over the non-linear samples.

A manoeuvre without non-linear samples has no ``rmse_nl`` / ``me_nl`` (NaN). With a standard
deviation: the sums of one manoeuvre that the interval KPIs need (coverage, width, NEES) and
the chi-square bounds of an average NEES. The aggregates over a test set and their bootstrap
are pipeline.kpi's, the test set's NEES consistency test pipeline.consistency's.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

KPIS = ("rmse", "rmse_nl", "me", "me_nl")

# the numbers per manoeuvre that the aggregates need: sums of squares for the pooled RMSE
PER_MANOEUVRE_COLUMNS = (
    "n",
    "n_nl",
    "n_invalid",
    *KPIS,
    "sse",
    "sse_nl",
    "bias",
)


def manoeuvre_kpis(
    beta: np.ndarray,
    beta_hat: np.ndarray,
    ay: np.ndarray,
    ay_threshold: float,
) -> dict[str, float]:
    """The four KPIs of one manoeuvre, in degrees, from beta and its estimate in radians; the
    _nl ones over the samples with |ay| >= `ay_threshold` [m/s^2].

    Samples where the reference or the estimate is NaN cannot be scored; they are counted in
    ``n_invalid`` (and left out) so that a gap never passes silently as zero error.
    """
    beta = np.asarray(beta, dtype=float)
    beta_hat = np.asarray(beta_hat, dtype=float)
    ay = np.asarray(ay, dtype=float)
    if not beta.shape == beta_hat.shape == ay.shape or beta.ndim != 1:
        raise ValueError(
            f"beta, beta_hat and ay must be 1-D of one length, got "
            f"{beta.shape}, {beta_hat.shape}, {ay.shape}"
        )
    valid = np.isfinite(beta) & np.isfinite(beta_hat) & np.isfinite(ay)
    error = np.degrees(beta_hat[valid] - beta[valid])
    nonlinear = np.abs(ay[valid]) >= ay_threshold
    error_nl = error[nonlinear]
    sse = float(np.sum(error**2))
    sse_nl = float(np.sum(error_nl**2))
    n, n_nl = int(error.size), int(error_nl.size)
    nan = float("nan")
    return {
        "n": n,
        "n_nl": n_nl,
        "n_invalid": int(valid.size - n),
        "rmse": float(np.sqrt(sse / n)) if n else nan,
        "rmse_nl": float(np.sqrt(sse_nl / n_nl)) if n_nl else nan,
        "me": float(np.max(np.abs(error))) if n else nan,
        "me_nl": float(np.max(np.abs(error_nl))) if n_nl else nan,
        "sse": sse,
        "sse_nl": sse_nl,
        "bias": float(np.mean(error)) if n else nan,
    }


# --------------------------------------------------------------------------------------------
# uncertainty: is the estimator's standard deviation honest?

UNCERTAINTY_COLUMNS = ("n_std", "n_covered", "width_sum", "nees_sum", "nees_n_eff")


def z_value(confidence: float) -> float:
    """The two-sided Gaussian quantile of an interval of this confidence (1.96 for 0.95)."""
    from scipy.stats import norm

    return float(norm.ppf(0.5 + confidence / 2.0))


def nees_effective_samples(normalised_error: np.ndarray) -> float:
    """The effective number of independent samples in the time average of NEES = z^2, for a
    normalised estimation error z = e / std sampled in time (one manoeuvre).

    The time-average test of Bar-Shalom, Li and Kirubarajan (2001, sec. 5.4) takes the K
    samples of one run as K independent chi-square(1) draws, true for white errors only; a
    filter's error is strongly autocorrelated. For a zero-mean Gaussian z with autocorrelation rho_j, Isserlis' theorem
    gives corr(z_k^2, z_{k+j}^2) = rho_j^2, so the variance of the time-averaged NEES is
    2 tau / K with the integrated autocorrelation time of z^2,

        tau = 1 + 2 sum_{j >= 1} rho_j^2,     n_eff = K / tau, clipped to [1, K],

    and K * ANEES / tau is approximately chi-square with n_eff degrees of freedom. rho_j is
    the sample autocorrelation of z about zero (its mean under the consistency hypothesis,
    so a bias that persists over the manoeuvre counts as correlation, not as independent
    draws), the sum is truncated with Geyer's initial positive sequence on rho (stop before
    the first lag pair rho_2m + rho_2m+1 <= 0): beyond it the estimates are noise whose
    squares would only add. An AR(1) error with phi = 0.99 has tau = (1 + phi^2) /
    (1 - phi^2) = 99.5; summing rho rather than rho^2 (the effective size of the mean of z)
    would double it and make the test too lenient."""
    z = np.asarray(normalised_error, dtype=float)
    n = z.size
    if n < 2:
        return float(n)
    energy = float(np.dot(z, z))
    if not energy > 0.0:
        # no error at all: no variation to measure a correlation time from; one draw
        return 1.0
    spectrum = np.fft.rfft(z, 2 * n)  # zero-padded: the linear, not circular, correlation
    rho = np.fft.irfft(spectrum * np.conj(spectrum), 2 * n)[:n] / energy
    pairs = rho[0 : 2 * (n // 2) : 2] + rho[1 : 2 * (n // 2) : 2]
    non_positive = np.flatnonzero(pairs <= 0.0)
    stop = 2 * int(non_positive[0]) if non_positive.size else 2 * (n // 2)
    tau = 1.0 + 2.0 * float(np.sum(rho[1:stop] ** 2))
    return float(np.clip(n / tau, 1.0, n))


def manoeuvre_uncertainty(
    beta: np.ndarray, beta_hat: np.ndarray, beta_std: np.ndarray, confidence: float = 0.95
) -> dict[str, float]:
    """Sums over one manoeuvre of what the interval KPIs need, from radians.

    ``n_std`` samples have a finite, positive standard deviation (and a scored estimate);
    ``n_covered`` of them lie inside beta_hat +- z * std; ``width_sum`` adds the interval
    widths 2 z std in degrees; ``nees_sum`` adds e^2 / std^2, the normalised estimation error
    squared of the scalar beta (chi-square with one degree of freedom per sample for a
    consistent estimator); ``nees_n_eff`` is the effective number of independent samples in
    it (nees_effective_samples), so that the manoeuvre's time-averaged NEES nees_sum / n_std
    is approximately chi-square(nees_n_eff) / nees_n_eff. Samples without a std are left out
    and the rest treated as one series. An estimator without uncertainty has n_std = 0 and
    nees_n_eff = 0.
    """
    beta = np.asarray(beta, dtype=float)
    beta_hat = np.asarray(beta_hat, dtype=float)
    beta_std = np.asarray(beta_std, dtype=float)
    if not beta.shape == beta_hat.shape == beta_std.shape:
        raise ValueError(
            f"beta, beta_hat and beta_std must have one shape, got "
            f"{beta.shape}, {beta_hat.shape}, {beta_std.shape}"
        )
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(beta) & np.isfinite(beta_hat) & np.isfinite(beta_std) & (beta_std > 0)
    error = beta_hat[valid] - beta[valid]
    std = beta_std[valid]
    normalised = error / std
    z = z_value(confidence)
    return {
        "n_std": int(valid.sum()),
        "n_covered": int(np.sum(np.abs(error) <= z * std)),
        "width_sum": float(np.sum(np.degrees(2.0 * z * std))),
        "nees_sum": float(np.sum(normalised**2)),
        "nees_n_eff": nees_effective_samples(normalised) if normalised.size else 0.0,
    }


def nees_bounds(dof: float, confidence: float = 0.95) -> tuple[float, float]:
    """Two-sided chi-square bounds chi2.ppf((1 -+ c) / 2, dof) / dof of an average NEES
    that is chi-square(dof) / dof for a consistent estimator (Bar-Shalom's test).

    ``dof`` need not be a whole number: the ANEES of a test set has the effective degrees of
    freedom of anees_dof, N independent runs of a scalar state have dof = N."""
    from scipy.stats import chi2

    if not dof > 0:
        return float("nan"), float("nan")
    tail = (1.0 - confidence) / 2.0
    return float(chi2.ppf(tail, dof) / dof), float(chi2.ppf(1.0 - tail, dof) / dof)


# the folder of a searched network's folder holding every seed's network (models/networks/
# <name>/seeds/<index>/): the search writes it, evaluate scores each seed on the test set
SEEDS_DIR = "seeds"


def seed_spread(runs: Sequence[Mapping[str, float]]) -> dict[str, dict[str, float]]:
    """Median, min, max and spread (max - min) of each KPI over runs of one configuration
    trained with different seeds: how much of a difference between two networks is seed
    noise. NaN values (no non-linear samples) are left out."""
    out = {}
    for name in KPIS:
        values = np.array([run[name] for run in runs if name in run], dtype=float)
        values = values[np.isfinite(values)]
        if values.size == 0:
            out[name] = dict.fromkeys(("median", "min", "max", "spread"), float("nan"))
            continue
        lo, hi = float(values.min()), float(values.max())
        out[name] = {"median": float(np.median(values)), "min": lo, "max": hi, "spread": hi - lo}
    return out
