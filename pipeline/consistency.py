"""Is an estimator's standard deviation honest on the test set? Per estimator with one: the 95 %
interval's coverage, its mean width and the ANEES, each with the bootstrap interval over
manoeuvres (pipeline.kpi's draws), and the NEES consistency test at the effective degrees of
freedom of autocorrelated errors. The per-manoeuvre sums are pipeline.metrics'
(manoeuvre_uncertainty); docs/evaluation.md says how to read the verdicts.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pandas as pd

from pipeline.kpi import _interval, bootstrap_counts
from pipeline.metrics import UNCERTAINTY_COLUMNS, nees_bounds

UNCERTAINTY_KPIS = ("coverage", "mean_width", "anees")


def anees_dof(n_eff: np.ndarray) -> float:
    """The effective degrees of freedom of ANEES, the mean over manoeuvres of each
    manoeuvre's time-averaged NEES, from each manoeuvre's nees_n_eff.

    Each manoeuvre's average is ~ chi-square(n_m) / n_m, variance 2 / n_m, and the
    manoeuvres are independent, so the mean of M of them has variance 2 sum(1 / n_m) / M^2;
    chi-square(d) / d with the same mean 1 and variance (Satterthwaite) has

        d = M^2 / sum_m (1 / n_m),

    which is sum_m n_m when every manoeuvre has the same n_m and less otherwise: with equal
    weights, the manoeuvres with the fewest independent samples dominate the mean's spread."""
    n_eff = np.asarray(n_eff, dtype=float)
    n_eff = n_eff[np.isfinite(n_eff) & (n_eff > 0)]
    if n_eff.size == 0:
        return float("nan")
    return float(n_eff.size**2 / np.sum(1.0 / n_eff))


def nees_verdict(anees: float, bounds: tuple[float, float]) -> str:
    """consistent inside the bounds; above them the stated std is too small (overconfident),
    below them too large (underconfident); undecided without an ANEES or bounds."""
    lo, hi = bounds
    if not (np.isfinite(anees) and np.isfinite(lo) and np.isfinite(hi)):
        return "undecided"
    if lo <= anees <= hi:
        return "consistent"
    return "overconfident" if anees > hi else "underconfident"


def _uncertainty_aggregate(values: Mapping[str, np.ndarray], counts: np.ndarray):
    """coverage and mean width pooled over samples, ANEES as the mean over manoeuvres of each
    manoeuvre's time-averaged NEES; (B, E) arrays for (B, M) draw counts."""
    with np.errstate(invalid="ignore", divide="ignore"):
        n = counts @ values["n_std"].T
        covered = counts @ values["n_covered"].T
        width = counts @ values["width_sum"].T
        per_manoeuvre = np.where(values["n_std"] > 0, values["nees_sum"] / values["n_std"], 0.0)
        present = (values["n_std"] > 0).astype(float)
        weight = counts @ present.T
        return {
            "coverage": np.where(n > 0, covered / n, np.nan),
            "mean_width": np.where(n > 0, width / n, np.nan),
            "anees": np.where(weight > 0, (counts @ per_manoeuvre.T) / weight, np.nan),
        }


def summarise_uncertainty(
    per_manoeuvre: pd.DataFrame,
    *,
    n_resamples: int,
    confidence: float = 0.95,
    seed: int = 0,
) -> dict[str, dict[str, object]]:
    """Per estimator with a standard deviation: 95 % interval coverage (fraction of test
    samples inside), mean interval width (deg) and ANEES, each with the bootstrap interval
    over manoeuvres (same draws as the KPI bootstrap for this seed), and the NEES
    consistency test: ANEES against nees_bounds at the effective degrees of freedom
    ``anees_dof`` (anees_dof of the manoeuvres' nees_n_eff), with its verdict
    ``consistency`` (nees_verdict). Estimators without uncertainty are listed with
    ``available: False``."""
    estimators = tuple(dict.fromkeys(per_manoeuvre["estimator"]))
    manoeuvres = tuple(dict.fromkeys(per_manoeuvre["manoeuvre_id"]))
    indexed = per_manoeuvre.set_index(["estimator", "manoeuvre_id"])
    values = {
        c: indexed[c]
        .unstack("manoeuvre_id")
        .loc[list(estimators), list(manoeuvres)]
        .to_numpy(float)
        for c in UNCERTAINTY_COLUMNS
    }
    point = _uncertainty_aggregate(values, np.ones((1, len(manoeuvres))))
    reps = _uncertainty_aggregate(values, bootstrap_counts(len(manoeuvres), n_resamples, seed))
    out: dict[str, dict[str, object]] = {}
    for e, name in enumerate(estimators):
        present = values["n_std"][e] > 0
        if not present.any():
            out[name] = {"available": False}
            continue
        entry: dict[str, object] = {"available": True, "n_manoeuvres": int(present.sum())}
        for key in UNCERTAINTY_KPIS:
            entry[key] = _interval(point[key][0, e], reps[key][:, e], confidence).as_dict()
        dof = anees_dof(values["nees_n_eff"][e][present])
        bounds = nees_bounds(dof, confidence)
        entry["anees_dof"] = dof
        entry["anees_bounds"] = list(bounds)
        entry["consistency"] = nees_verdict(entry["anees"]["value"], bounds)
        out[name] = entry
    return out
