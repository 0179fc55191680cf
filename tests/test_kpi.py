import math

import numpy as np
import pandas as pd
import pytest

from pipeline import kpi, metrics


def _analytic_manoeuvre(a_deg: float, b_deg: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """400 samples: two full sine periods of amplitude a (non-linear, |ay| = 4 exactly) then two
    of amplitude b (linear). The error is known, so the KPIs are known in closed form."""
    k = np.arange(400)
    amplitude = np.where(k < 200, a_deg, b_deg)
    error_deg = amplitude * np.sin(2 * np.pi * k / 100)
    beta = 0.05 * np.cos(2 * np.pi * k / 400)  # any reference; only the error matters
    beta_hat = beta + np.radians(error_deg)
    ay = np.where(k < 200, -4.0, 3.99)  # |ay| >= 4 is non-linear, the boundary included
    return beta, beta_hat, ay


def test_analytic_error_signal_gives_exact_kpis():
    beta, beta_hat, ay = _analytic_manoeuvre(2.0, 1.0)
    out = metrics.manoeuvre_kpis(beta, beta_hat, ay, 4.0)
    # mean of sin^2 over full periods is exactly 1/2
    assert out["rmse"] == pytest.approx(math.sqrt((2.0**2 + 1.0**2) / 4), rel=1e-12)
    assert out["rmse_nl"] == pytest.approx(2.0 / math.sqrt(2), rel=1e-12)
    # 100 samples per period: k = 25 hits the peak exactly
    assert out["me"] == pytest.approx(2.0, rel=1e-12)
    assert out["me_nl"] == pytest.approx(2.0, rel=1e-12)
    assert (out["n"], out["n_nl"], out["n_invalid"]) == (400, 200, 0)
    assert out["bias"] == pytest.approx(0.0, abs=1e-12)


def test_constant_offset_and_linear_only_manoeuvre():
    beta = np.zeros(50)
    out = metrics.manoeuvre_kpis(beta, beta + np.radians(0.5), np.full(50, 1.0), 4.0)
    assert out["rmse"] == pytest.approx(0.5)
    assert out["me"] == pytest.approx(0.5)
    assert out["bias"] == pytest.approx(0.5)
    # no non-linear samples: undefined, never zero
    assert math.isnan(out["rmse_nl"]) and math.isnan(out["me_nl"])
    assert out["n_nl"] == 0


def test_nan_samples_are_counted_not_scored():
    beta = np.zeros(10)
    beta_hat = np.radians(np.full(10, 1.0))
    beta_hat[:3] = np.nan
    out = metrics.manoeuvre_kpis(beta, beta_hat, np.zeros(10), 4.0)
    assert out["n"] == 7 and out["n_invalid"] == 3
    assert out["rmse"] == pytest.approx(1.0)


def test_mismatched_lengths_raise():
    with pytest.raises(ValueError, match="one length"):
        metrics.manoeuvre_kpis(np.zeros(3), np.zeros(4), np.zeros(3), 4.0)


def _table(rows: dict[str, list[tuple[float, float, float]]]) -> pd.DataFrame:
    """Per-manoeuvre table from {estimator: [(a, b, n_scale) per manoeuvre]}."""
    records = []
    for name, manoeuvres in rows.items():
        for i, (a, b, linear_only) in enumerate(manoeuvres):
            beta, beta_hat, ay = _analytic_manoeuvre(a, b)
            if linear_only:
                ay = np.zeros_like(ay)
            records.append(
                {
                    "estimator": name,
                    "manoeuvre_id": f"m{i}",
                    **metrics.manoeuvre_kpis(beta, beta_hat, ay, 4.0),
                }
            )
    return pd.DataFrame(records)


def test_aggregates_mean_and_pooled_leave_out_manoeuvres_without_nl_samples():
    table = _table({"ekf": [(2.0, 1.0, False), (4.0, 4.0, True)]})
    summary = kpi.summarise(table, contrasts=[], n_resamples=50, seed=1)
    mean = summary.aggregates["ekf"]["mean"]
    pooled = summary.aggregates["ekf"]["pooled"]
    rmse0, rmse1 = math.sqrt(5 / 4), 4 / math.sqrt(2)
    assert mean["rmse"].value == pytest.approx((rmse0 + rmse1) / 2)
    # the second manoeuvre has no |ay| >= 4: the nl mean is the first manoeuvre's alone
    assert mean["rmse_nl"].value == pytest.approx(math.sqrt(2))
    assert mean["me"].value == pytest.approx((2.0 + 4.0) / 2)
    assert mean["me_nl"].value == pytest.approx(2.0)
    # pooled: every sample weighs the same (both manoeuvres have 400 samples here)
    assert pooled["rmse"].value == pytest.approx(math.sqrt((rmse0**2 + rmse1**2) / 2))
    assert pooled["rmse_nl"].value == pytest.approx(math.sqrt(2))
    assert pooled["me"].value == pytest.approx(4.0)
    assert pooled["me_nl"].value == pytest.approx(2.0)
    assert summary.metrics() == {
        "ekf": {k: mean[k].value for k in metrics.KPIS},
    }


def test_bootstrap_is_seeded_and_matches_the_analytic_standard_error():
    rng = np.random.default_rng(3)
    amplitudes = rng.uniform(0.5, 3.0, size=30)
    table = _table({"ukf": [(a, a, False) for a in amplitudes]})
    one = kpi.summarise(table, contrasts=[], n_resamples=4000, seed=7)
    two = kpi.summarise(table, contrasts=[], n_resamples=4000, seed=7)
    other = kpi.summarise(table, contrasts=[], n_resamples=4000, seed=8)
    assert one.as_dict() == two.as_dict()
    assert one.as_dict() != other.as_dict()

    rmse = amplitudes / math.sqrt(2)
    iv = one.aggregates["ukf"]["mean"]["rmse"]
    assert iv.lo < iv.value < iv.hi
    # the percentile interval of a mean is close to +-1.96 plug-in standard errors
    se = rmse.std(ddof=0) / math.sqrt(rmse.size)
    assert (iv.hi - iv.lo) / (2 * 1.96 * se) == pytest.approx(1.0, abs=0.1)


def test_paired_contrast_of_an_exactly_halved_error():
    rng = np.random.default_rng(5)
    amplitudes = rng.uniform(0.5, 3.0, size=12)
    table = _table(
        {
            "ekf": [(a, a, False) for a in amplitudes],
            "ukf": [(a / 2, a / 2, False) for a in amplitudes],
        }
    )
    summary = kpi.summarise(table, n_resamples=500, seed=0)
    contrast = summary.contrasts["ukf vs ekf"]["mean"]["rmse"]
    # paired draws: every resample sees ukf at exactly half of ekf, so no spread at all
    assert contrast["improvement_pct"]["value"] == pytest.approx(50.0)
    assert contrast["improvement_pct"]["lo"] == pytest.approx(50.0)
    assert contrast["improvement_pct"]["hi"] == pytest.approx(50.0)
    assert contrast["diff"]["hi"] < 0  # ukf better in every resample
    assert contrast["candidate"] == "ukf" and contrast["baseline"] == "ekf"


def test_group_contrast_takes_the_best_of_each_group():
    table = _table(
        {
            "ekf": [(2.0, 2.0, False), (2.2, 2.2, False)],
            "ukf": [(1.5, 1.5, False), (1.6, 1.6, False)],
            "ffnn": [(1.0, 1.0, False), (1.1, 1.1, False)],
            "rnn": [(3.0, 3.0, False), (3.0, 3.0, False)],
        }
    )
    summary = kpi.summarise(table, n_resamples=200, seed=0)
    entry = summary.contrasts["data-driven vs model-based (IMU)"]["mean"]["me"]
    assert (entry["candidate"], entry["baseline"]) == ("ffnn", "ukf")
    assert entry["diff"]["value"] == pytest.approx(((1.0 + 1.1) - (1.5 + 1.6)) / 2)
    # tyre contrasts are absent when no tyre estimator was scored
    assert "ekf_tyre vs ekf" not in summary.contrasts


def test_estimators_scored_on_different_manoeuvres_are_refused():
    table = _table({"ekf": [(1.0, 1.0, False), (1.0, 1.0, False)], "ukf": [(1.0, 1.0, False)]})
    with pytest.raises(ValueError, match="ukf"):
        kpi.summarise(table, n_resamples=10)


def test_interaction_is_the_difference_of_two_improvements():
    rng = np.random.default_rng(9)
    amplitudes = rng.uniform(0.5, 3.0, size=10)
    scaled = {"ekf": 1.0, "ekf_tyre": 0.5, "ukf": 0.8, "ukf_tyre": 0.6}
    table = _table({n: [(a * f, a * f, False) for a in amplitudes] for n, f in scaled.items()})
    summary = kpi.summarise(table, n_resamples=300, seed=2)
    benefit = summary.interactions["tyre benefit: ekf minus ukf"]["mean"]["rmse"]
    # ekf gains 50 %, ukf gains 25 %: tyre forces help the EKF by 25 points more
    assert benefit["value"] == pytest.approx(25.0)
    assert benefit["lo"] == pytest.approx(25.0) and benefit["hi"] == pytest.approx(25.0)
    best = summary.contrasts["ukf_tyre vs other model-based"]["mean"]["rmse"]
    assert best["baseline"] == "ekf_tyre"
    assert best["improvement_pct"]["value"] == pytest.approx(100 * (0.5 - 0.6) / 0.5)
