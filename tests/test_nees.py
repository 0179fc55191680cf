"""The NEES consistency test with autocorrelated errors (pipeline.metrics' sums and bounds,
pipeline.consistency's test): it passes a calibrated estimator and rejects an over- and an
under-confident one, where the old one-run-per-manoeuvre bounds pass all three and the
white-error bounds (every sample independent) reject all."""

import math

import numpy as np
import pandas as pd
import pytest
from scipy.signal import lfilter

from pipeline import consistency, metrics

PHI = 0.99  # a filter's error: 100 Hz samples, a correlation time of ~1 s
OVER, UNDER = 0.6, 1.6  # stated std over the true one


def ar1(rng: np.random.Generator, phi: float, n: int) -> np.ndarray:
    """A stationary unit-variance AR(1) series."""
    start = [phi * rng.normal()]
    return lfilter([math.sqrt(1.0 - phi**2)], [1.0, -phi], rng.normal(size=n), zi=start)[0]


def planted(rng: np.random.Generator, n_manoeuvres: int, n: int) -> list[dict[str, np.ndarray]]:
    """Manoeuvres with AR(1) errors of a time-varying true std (rad)."""
    out = []
    for _ in range(n_manoeuvres):
        sigma = np.radians(0.2) * (1.0 + 0.5 * np.sin(np.linspace(0.0, 6.0, n)))
        beta = rng.normal(0.0, 0.05, n)
        out.append({"beta": beta, "beta_hat": beta + sigma * ar1(rng, PHI, n), "sigma": sigma})
    return out


def table(manoeuvres: list[dict[str, np.ndarray]]) -> pd.DataFrame:
    """The per-manoeuvre table of a calibrated, an overconfident and an underconfident std."""
    rows = []
    for m, d in enumerate(manoeuvres):
        for name, scale in (
            ("calibrated", 1.0),
            ("overconfident", OVER),
            ("underconfident", UNDER),
        ):
            sums = metrics.manoeuvre_uncertainty(d["beta"], d["beta_hat"], scale * d["sigma"])
            rows.append({"estimator": name, "manoeuvre_id": f"m{m}", **sums})
    return pd.DataFrame(rows)


def test_effective_samples_of_known_series():
    rng = np.random.default_rng(0)
    n = 20_000
    white = metrics.nees_effective_samples(rng.normal(size=n))
    assert 0.9 * n < white <= n
    # AR(1): tau of z^2 is (1 + phi^2) / (1 - phi^2) = 99.5, not (1 + phi) / (1 - phi) = 199
    z = ar1(rng, PHI, n)
    tau = n / metrics.nees_effective_samples(z)
    assert tau == pytest.approx((1 + PHI**2) / (1 - PHI**2), rel=0.3)
    assert tau < 0.75 * (1 + PHI) / (1 - PHI)
    # a scale error of the std changes NEES, not its correlation time
    assert metrics.nees_effective_samples(0.6 * z) == pytest.approx(
        metrics.nees_effective_samples(z)
    )
    # a bias that persists over the run is one draw, not n
    assert metrics.nees_effective_samples(1.0 + 0.01 * rng.normal(size=n)) < 2.0
    assert metrics.nees_effective_samples(np.zeros(10)) == 1.0
    assert metrics.nees_effective_samples(np.array([0.3])) == 1.0


def test_anees_dof_is_satterthwaite_for_the_mean_over_manoeuvres():
    assert consistency.anees_dof(np.array([50.0, 50.0, 50.0])) == pytest.approx(150.0)
    # unequal: M^2 / sum(1 / n_m), below the sum 301 and above M * min = 3
    assert consistency.anees_dof(np.array([1.0, 100.0, 200.0])) == pytest.approx(9 / 1.015)
    assert math.isnan(consistency.anees_dof(np.array([])))


def test_nees_bounds_contain_one_and_narrow_with_the_dof():
    assert metrics.nees_bounds(23) == pytest.approx((0.5082, 1.6555), abs=1e-4)  # the old ones
    lo, hi = metrics.nees_bounds(150.5)  # a fractional dof
    assert 0.76 < lo < 1.0 < hi < 1.25
    assert all(math.isnan(v) for v in metrics.nees_bounds(float("nan")))
    assert consistency.nees_verdict(1.3, (0.9, 1.1)) == "overconfident"
    assert consistency.nees_verdict(0.8, (0.9, 1.1)) == "underconfident"
    assert consistency.nees_verdict(float("nan"), (0.9, 1.1)) == "undecided"


def test_the_test_rejects_planted_over_and_underconfident_estimators():
    manoeuvres = planted(np.random.default_rng(7), n_manoeuvres=3, n=5000)
    per_manoeuvre = table(manoeuvres)
    out = consistency.summarise_uncertainty(per_manoeuvre, n_resamples=200, seed=0)
    calibrated, over, under = out["calibrated"], out["overconfident"], out["underconfident"]
    assert calibrated["consistency"] == "consistent"
    assert over["consistency"] == "overconfident"
    assert under["consistency"] == "underconfident"
    # every manoeuvre has ~50 independent NEES samples of its 5000, so d ~ 150
    rows = per_manoeuvre[per_manoeuvre["estimator"] == "calibrated"]
    assert rows["nees_n_eff"].between(25, 100).all()
    assert 75 < calibrated["anees_dof"] < 300
    assert over["anees_dof"] == pytest.approx(calibrated["anees_dof"])
    lo, hi = calibrated["anees_bounds"]
    assert (lo, hi) == pytest.approx(metrics.nees_bounds(calibrated["anees_dof"]))
    assert over["anees"]["value"] == pytest.approx(calibrated["anees"]["value"] / OVER**2)
    # the old test (one chi-square(1) draw per manoeuvre) passes all three
    old = metrics.nees_bounds(3)
    for entry in (calibrated, over, under):
        assert consistency.nees_verdict(entry["anees"]["value"], old) == "consistent"
    # ignoring the autocorrelation (every one of the 15000 samples independent) rejects
    # the calibrated one too: its ANEES is off 1 by more than a white-error test allows
    white = metrics.nees_bounds(rows["n_std"].sum())
    assert consistency.nees_verdict(calibrated["anees"]["value"], white) != "consistent"


def test_the_test_keeps_its_size_and_power_over_many_seeds():
    """200 test sets of 3 manoeuvres: the calibrated estimator is rejected ~5 % of the time,
    the planted ones nearly always; without the ESS, the calibrated one mostly."""
    rng = np.random.default_rng(11)
    rejected = {"calibrated": 0, "over": 0, "under": 0, "white": 0, "old_over": 0}
    runs = 200
    for _ in range(runs):
        sums = [
            metrics.manoeuvre_uncertainty(d["beta"], d["beta_hat"], d["sigma"])
            for d in planted(rng, n_manoeuvres=3, n=5000)
        ]
        anees = float(np.mean([s["nees_sum"] / s["n_std"] for s in sums]))
        bounds = metrics.nees_bounds(
            consistency.anees_dof(np.array([s["nees_n_eff"] for s in sums]))
        )
        rejected["calibrated"] += consistency.nees_verdict(anees, bounds) != "consistent"
        rejected["over"] += consistency.nees_verdict(anees / OVER**2, bounds) == "overconfident"
        rejected["under"] += consistency.nees_verdict(anees / UNDER**2, bounds) == "underconfident"
        white = metrics.nees_bounds(sum(s["n_std"] for s in sums))
        rejected["white"] += consistency.nees_verdict(anees, white) != "consistent"
        old_over = consistency.nees_verdict(anees / OVER**2, metrics.nees_bounds(3))
        rejected["old_over"] += old_over != "consistent"
    rate = {k: v / runs for k, v in rejected.items()}
    assert 0.01 <= rate["calibrated"] <= 0.10  # nominal 5 %
    assert rate["over"] >= 0.99 and rate["under"] >= 0.99
    assert rate["white"] >= 0.6
    assert rate["old_over"] <= 0.3  # 0.175 at this seed


def test_at_the_test_sets_size_old_bounds_pass_a_std_off_by_20_to_30_percent():
    """23 manoeuvres of ~3300 samples, the shape of the test set: the old bounds [0.51, 1.66]
    pass a std 0.8 or 1.3 times the true one, the effective-dof test rejects both."""
    manoeuvres = planted(np.random.default_rng(5), n_manoeuvres=23, n=3300)
    rows = []
    for m, d in enumerate(manoeuvres):
        for name, scale in (("calibrated", 1.0), ("x0.8", 0.8), ("x1.3", 1.3)):
            sums = metrics.manoeuvre_uncertainty(d["beta"], d["beta_hat"], scale * d["sigma"])
            rows.append({"estimator": name, "manoeuvre_id": f"m{m}", **sums})
    out = consistency.summarise_uncertainty(pd.DataFrame(rows), n_resamples=200, seed=0)
    assert [out[k]["consistency"] for k in ("calibrated", "x0.8", "x1.3")] == [
        "consistent",
        "overconfident",
        "underconfident",
    ]
    old = metrics.nees_bounds(23)
    assert all(
        consistency.nees_verdict(out[k]["anees"]["value"], old) == "consistent"
        for k in ("calibrated", "x0.8", "x1.3")
    )
    lo, hi = out["calibrated"]["anees_bounds"]
    assert old[0] < lo < 0.95 and 1.05 < hi < old[1]
