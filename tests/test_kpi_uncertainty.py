"""The interval KPIs (coverage, width, NEES) on cases whose answer is known in closed form."""

import math

import numpy as np
import pandas as pd
import pytest

from pipeline import consistency, metrics


def test_known_errors_give_exact_coverage_width_and_nees():
    # half the errors at 1 sigma (inside the 95 % interval), half at 3 sigma (outside)
    sigma = np.radians(0.2)
    n = 1000
    error = np.where(np.arange(n) % 2 == 0, 1.0, -3.0) * sigma
    beta = np.zeros(n)
    out = metrics.manoeuvre_uncertainty(beta, beta + error, np.full(n, sigma))
    assert out["n_std"] == n
    assert out["n_covered"] == n // 2
    assert out["nees_sum"] == pytest.approx(n * (1.0 + 9.0) / 2.0, rel=1e-12)
    assert out["width_sum"] / n == pytest.approx(2 * 1.959964 * 0.2, rel=1e-6)


def test_gaussian_errors_with_their_true_std_cover_95_percent():
    rng = np.random.default_rng(3)
    sigma = rng.uniform(0.001, 0.01, 200_000)  # heteroscedastic, each sample its own std
    error = rng.normal(0.0, sigma)
    out = metrics.manoeuvre_uncertainty(np.zeros_like(error), error, sigma)
    assert out["n_covered"] / out["n_std"] == pytest.approx(0.95, abs=0.002)
    assert out["nees_sum"] / out["n_std"] == pytest.approx(1.0, abs=0.01)
    # a 68 % interval at 1 sigma
    out68 = metrics.manoeuvre_uncertainty(np.zeros_like(error), error, sigma, confidence=0.6827)
    assert out68["n_covered"] / out68["n_std"] == pytest.approx(0.6827, abs=0.003)


def test_samples_without_std_are_not_scored():
    beta = np.zeros(10)
    std = np.full(10, 0.01)
    std[:4] = np.nan
    std[4] = 0.0  # a zero std is no interval
    out = metrics.manoeuvre_uncertainty(beta, beta, std)
    assert out["n_std"] == 5 and out["n_covered"] == 5
    none = metrics.manoeuvre_uncertainty(beta, beta, np.full(10, np.nan))
    assert none["n_std"] == 0 and none["nees_sum"] == 0.0


def test_nees_bounds_contain_one_and_narrow_as_runs_grow():
    lo5, hi5 = metrics.nees_bounds(5)
    lo500, hi500 = metrics.nees_bounds(500)
    assert lo5 < lo500 < 1.0 < hi500 < hi5
    # large M: chi2(M)/M ~ N(1, 2/M)
    assert hi500 == pytest.approx(1 + 1.96 * math.sqrt(2 / 500), abs=0.01)
    assert all(math.isnan(v) for v in metrics.nees_bounds(0))


def _table(scale_by_estimator: dict[str, float], n_manoeuvres: int = 30) -> pd.DataFrame:
    rng = np.random.default_rng(0)
    rows = []
    for m in range(n_manoeuvres):
        sigma = 0.004
        error = rng.normal(0.0, sigma, 500)
        for name, scale in scale_by_estimator.items():
            std = np.full(500, np.nan if scale is None else sigma * scale)
            rows.append(
                {
                    "estimator": name,
                    "manoeuvre_id": f"m{m}",
                    **metrics.manoeuvre_uncertainty(np.zeros(500), error, std),
                }
            )
    return pd.DataFrame(rows)


def test_summary_tells_consistent_from_over_and_underconfident():
    table = _table({"honest": 1.0, "overconfident": 0.1, "underconfident": 10.0, "none": None})
    out = consistency.summarise_uncertainty(table, n_resamples=200, seed=1)
    assert out["none"] == {"available": False}
    assert out["honest"]["consistency"] == "consistent"
    assert out["overconfident"]["consistency"] == "overconfident"
    assert out["underconfident"]["consistency"] == "underconfident"
    honest = out["honest"]
    assert honest["coverage"]["lo"] <= 0.95 <= honest["coverage"]["hi"]
    assert honest["anees"]["value"] == pytest.approx(1.0, abs=0.05)
    assert out["overconfident"]["anees"]["value"] == pytest.approx(100.0, rel=0.1)
    # the width scales with the stated std
    assert out["underconfident"]["mean_width"]["value"] == pytest.approx(
        10 * honest["mean_width"]["value"], rel=1e-9
    )
    # white errors: every one of the 30 x 500 samples an independent NEES draw
    assert 0.9 * 30 * 500 < honest["anees_dof"] <= 30 * 500
    lo, hi = honest["anees_bounds"]
    assert (lo, hi) == pytest.approx(metrics.nees_bounds(honest["anees_dof"]))
