"""The compiled filters against filterpy (the oracle users trust), and their API."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
from filterpy.kalman import ExtendedKalmanFilter, MerweScaledSigmaPoints, UnscentedKalmanFilter

from pipeline.estimators._kernels.layout import E_NEES, E_NIS, E_SSI
from pipeline.estimators._kernels.step import adapted_sigma
from pipeline.estimators.filter_batch import candidate_errors, candidate_kpis, pack
from pipeline.estimators.filter_config import KINDS, FilterConfig
from pipeline.estimators.filters import SideslipFilter, load_filter, save_filter
from pipeline.schema import axle_lateral_forces
from pipeline.tuning.tune_problem import sensor_noise
from pipeline.vehicle import (
    Vehicle,
    measurement,
    measurement_jacobian,
    synthetic_frame,
    transition,
    transition_jacobian,
)

AY_NL = 4.0  # m/s^2, the paper's non-linear range (params.yaml evaluate.ay_nl)
MODEL = Vehicle(c_front=1.2e5, c_rear=1.6e5, mu=1.0)
# the data come from a lower-grip car, so the tyre model is wrong in the non-linear region
# and the Eq. 6 adaptation has something to react to
TRUTH = Vehicle(c_front=1.05e5, c_rear=1.45e5, mu=0.8)


@pytest.fixture(scope="module")
def harsh() -> pd.DataFrame:
    return synthetic_frame(TRUTH, seed=3, duration_s=25.0, delta_amplitude=0.07)


def _config(name: str) -> FilterConfig:
    return FilterConfig(
        name,
        vehicle=MODEL,
        sigma_vy=0.03,
        sigma_r=0.004,
        sigma_ay=0.2,
        sigma_yaw_rate=0.005,
        sigma_fy_front=200.0,
        sigma_fy_rear=220.0,
        tr=300.0,
        tr_low=150.0,
        r_max=150.0,
        slope=400.0,
    )


def _oracle_sigma(nom, dforce, flag, c: FilterConfig):
    """Eq. 6 with hysteresis, written independently of the kernel."""
    if flag and dforce < c.tr_low:
        flag = False
    elif not flag and dforce > c.tr:
        flag = True
    if not flag:
        return nom, flag
    excess = max(dforce - c.tr, 0.0) if c.eq6_band == "clipped" else dforce - c.tr
    sigma = nom - c.r_max * (1 - math.exp(-0.05 * (excess / c.slope) ** 2))
    return max(sigma, 1e-3 * nom), flag


def filterpy_oracle(
    c: FilterConfig,
    frame: pd.DataFrame,
    beta_pseudo: np.ndarray | None = None,
    beta_pseudo_std: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """The same model, noise, inputs and adaptation run through filterpy: beta, its std, the
    adaptation flags and filterpy's `.y` after each update; with a pseudo-measurement, that is
    a second, scalar filterpy update of the same filter object."""
    kind = c.kind
    nz = kind.nz
    p = c.vehicle.packed()
    dt = c.dt
    n = len(frame)
    delta = frame["delta"].to_numpy()
    vx = frame["vx"].to_numpy()
    fyf, fyr = axle_lateral_forces(frame)
    zs = np.column_stack([frame["ay"], frame["yaw_rate"], fyf, fyr])[:, :nz]
    if beta_pseudo is None:
        beta_pseudo = beta_pseudo_std = np.full(n, np.nan)

    def fx(x, dt_, d, v):
        return np.array(transition(x[0], x[1], d, v, p, dt_))

    def hx(x, d, v):
        out = np.empty(4)
        measurement(x[0], x[1], d, v, p, out, nz)
        return out[:nz]

    def hjac(x, d, v):
        out = np.empty((4, 2))
        measurement_jacobian(x[0], x[1], d, v, p, out, nz)
        return out[:nz]

    def h_beta(x, v):
        return np.array([math.atan2(x[0], v)])

    def h_beta_jac(x, v):
        return np.array([[v / (v * v + x[0] * x[0]), 0.0]])

    r_nom = np.array([c.sigma_ay, c.sigma_yaw_rate, c.sigma_fy_front, c.sigma_fy_rear])[:nz]
    if kind.is_ukf:
        points = MerweScaledSigmaPoints(2, alpha=c.ukf_alpha, beta=c.ukf_beta, kappa=c.ukf_kappa)
        kf = UnscentedKalmanFilter(2, nz, dt, hx=hx, fx=fx, points=points)
    else:
        kf = ExtendedKalmanFilter(2, nz)
    kf.x = np.array([0.0, zs[0, 1]])
    kf.P = np.diag([c.p0_vy**2, c.p0_r**2])
    kf.Q = np.diag([c.sigma_vy**2, c.sigma_r**2])
    flags = [False, False]
    out = {
        "beta": np.empty(n),
        "beta_std": np.empty(n),
        "innov": np.full((n, 4), np.nan),
        "innov_beta": np.full(n, np.nan),
        "flags": np.zeros((n, 2)),
        "nis": np.empty(n),
    }
    for k in range(n):
        if k == 0:
            if kind.is_ukf:
                kf.sigmas_f = points.sigma_points(kf.x, kf.P)
        elif kind.is_ukf:
            kf.predict(d=delta[k - 1], v=vx[k - 1])
        else:
            A = np.empty((2, 2))
            transition_jacobian(kf.x[0], kf.x[1], delta[k - 1], vx[k - 1], p, dt, A)
            kf.F = A
            x_next = fx(kf.x, dt, delta[k - 1], vx[k - 1])
            kf.predict_x = lambda u=0, _x=x_next: setattr(kf, "x", _x)
            kf.predict()
        sig = r_nom.copy()
        if kind.tyre:
            h_prior = hx(kf.x, delta[k], vx[k])
            for j in range(2):
                sig[2 + j], flags[j] = _oracle_sigma(
                    r_nom[2 + j], abs(zs[k, 2 + j] - h_prior[2 + j]), flags[j], c
                )
        R = np.diag(sig**2)
        if kind.is_ukf:
            kf.update(zs[k], R=R, d=delta[k], v=vx[k])
        else:
            kf.update(zs[k], hjac, hx, R=R, args=(delta[k], vx[k]), hx_args=(delta[k], vx[k]))
        out["innov"][k, :nz] = kf.y
        out["nis"][k] = float(kf.y @ kf.SI @ kf.y)
        b, s = beta_pseudo[k], beta_pseudo_std[k]
        if np.isfinite(b) and s > 0:
            z_beta = np.array([b])
            # a matrix R: a scalar would be expanded to the filter's dim_z (nz) by filterpy
            R_beta = np.array([[(c.pseudo_beta_scale * s) ** 2]])
            if kind.is_ukf:
                # sigma points of the posterior of the first update (its own update used the
                # prior's)
                kf.sigmas_f = points.sigma_points(kf.x, kf.P)
                kf.update(z_beta, R=R_beta, hx=h_beta, v=vx[k])
            else:
                kf.update(z_beta, h_beta_jac, h_beta, R=R_beta, args=(vx[k],), hx_args=(vx[k],))
            out["innov_beta"][k] = kf.y[0]
        out["flags"][k] = flags
        out["beta"][k] = math.atan2(kf.x[0], vx[k])
        out["beta_std"][k] = abs(vx[k] / (vx[k] ** 2 + kf.x[0] ** 2)) * math.sqrt(kf.P[0, 0])
    return out


def _filterpy_run(c: FilterConfig, frame: pd.DataFrame):
    """beta and the adaptation flags of the filterpy oracle."""
    out = filterpy_oracle(c, frame)
    return out["beta"], out["flags"]


@pytest.mark.parametrize(
    ("name", "band"),
    [(n, "literal") for n in KINDS] + [("ekf_tyre", "clipped"), ("ukf_tyre", "clipped")],
)
def test_matches_filterpy_over_a_whole_manoeuvre(name: str, band: str, harsh: pd.DataFrame) -> None:
    c = replace(_config(name), eq6_band=band)
    ours = SideslipFilter(c).predict(harsh)
    oracle = filterpy_oracle(c, harsh)
    beta_ref, flags_ref = oracle["beta"], oracle["flags"]
    assert np.isfinite(ours["beta_hat"]).all()
    assert np.max(np.abs(ours["beta_hat"].to_numpy() - beta_ref)) <= 1e-8
    np.testing.assert_array_equal(ours[["adapt_front", "adapt_rear"]].to_numpy(), flags_ref)
    # the batch kernel's consistency and innovation sums against filterpy's S^-1 and y
    err = candidate_errors(name, MODEL, c.theta()[None], pack({"h": harsh}, AY_NL))[0, 0]
    assert err[E_NIS] == pytest.approx(oracle["nis"].sum(), rel=1e-7)
    nees = ((beta_ref - harsh["beta"].to_numpy()) / oracle["beta_std"]) ** 2
    assert err[E_NEES] == pytest.approx(nees.sum(), rel=1e-7)
    innov = np.nan_to_num(oracle["innov"])
    np.testing.assert_allclose(err[E_SSI : E_SSI + 4], (innov**2).sum(axis=0), rtol=1e-7)
    if c.kind.tyre:
        # the comparison covers the adaptation: it switches on and off during the manoeuvre
        switches = np.abs(np.diff(flags_ref, axis=0)).sum()
        assert switches >= 4, switches
        assert flags_ref.mean() > 0.02
    else:
        assert not ours[["adapt_front", "adapt_rear"]].to_numpy().any()


def test_estimates_track_the_reference(harsh: pd.DataFrame) -> None:
    """Sanity beyond the oracle: every filter beats the trivial estimate beta = 0."""
    zero_rmse = np.sqrt(np.mean(harsh["beta"] ** 2))
    for name in KINDS:
        est = SideslipFilter(_config(name)).predict(harsh)
        rmse = np.sqrt(np.mean((est["beta_hat"] - harsh["beta"]) ** 2))
        assert rmse < 0.5 * zero_rmse, (name, rmse, zero_rmse)
        assert (est["beta_std"] > 0).all()


def test_causal_step_equals_batch(harsh: pd.DataFrame) -> None:
    c = _config("ukf_tyre")
    batch = SideslipFilter(c).predict(harsh)
    stepper = SideslipFilter(c).stepper()
    fyf, fyr = axle_lateral_forces(harsh)
    beta = [
        stepper.step(d, v, a, r, f, g)[0]
        for d, v, a, r, f, g in zip(
            harsh["delta"], harsh["vx"], harsh["ay"], harsh["yaw_rate"], fyf, fyr, strict=True
        )
    ]
    np.testing.assert_allclose(beta, batch["beta_hat"], rtol=0, atol=1e-14)


def test_beta_std_is_the_propagated_covariance(harsh: pd.DataFrame) -> None:
    c = _config("ekf")
    stepper = SideslipFilter(c).stepper()
    row = harsh.iloc[0]
    _, std = stepper.step(row.delta, row.vx, row.ay, row.yaw_rate)
    vy, vx = stepper.x[0], row.vx
    expected = vx / (vx**2 + vy**2) * math.sqrt(stepper.P[0, 0])
    assert std == pytest.approx(expected, rel=1e-12)


def test_json_round_trip(tmp_path, harsh: pd.DataFrame) -> None:
    c = _config("ekf_tyre")
    path = tmp_path / "filters" / "ekf_tyre.json"
    save_filter(c, path, {"tuned_on": "unit test"})
    loaded = load_filter(path)
    assert loaded.name == "ekf_tyre" and loaded.needs_tyre_forces
    assert loaded.config == c
    np.testing.assert_array_equal(
        loaded.predict(harsh)["beta_hat"], SideslipFilter(c).predict(harsh)["beta_hat"]
    )
    assert not load_filter_for("ukf", tmp_path).needs_tyre_forces


def load_filter_for(name: str, tmp_path):
    path = tmp_path / f"{name}.json"
    save_filter(_config(name), path)
    return load_filter(path)


def test_batch_evaluation_equals_one_by_one() -> None:
    frames = {
        f"m{i}": synthetic_frame(TRUTH, seed=10 + i, duration_s=5.0 + 3 * i, delta_amplitude=0.05)
        for i in range(4)
    }
    data = pack(frames, AY_NL)
    base = _config("ukf_tyre")
    thetas = np.stack([base.theta(), base.with_tuned({"sigma_vy": 0.2}).theta()])
    errors = candidate_errors("ukf_tyre", MODEL, thetas, data)
    for s, theta_cfg in enumerate([base, base.with_tuned({"sigma_vy": 0.2})]):
        flt = SideslipFilter(theta_cfg)
        for m, frame in enumerate(frames.values()):
            e = flt.predict(frame)["beta_hat"] - frame["beta"]
            assert errors[s, m, 0] == pytest.approx(float((e**2).sum()), rel=1e-12)
            assert errors[s, m, 4] == pytest.approx(float(np.abs(e).max()), rel=1e-12)
    k = candidate_kpis(errors)
    assert k["rmse"][0] != k["rmse"][1]
    assert np.all(k["pooled_me"] >= k["rmse"])


def test_candidate_kpis_are_pipeline_kpis_mean_and_pooled_aggregates() -> None:
    """rmse and rmse_nl are kpi's mean over manoeuvres, pooled_me(_nl) its pooled maximum."""
    from pipeline import kpi, metrics

    frames = {
        f"m{i}": synthetic_frame(
            TRUTH, seed=30 + i, duration_s=6.0, delta_amplitude=0.02 + 0.03 * i
        )
        for i in range(3)
    }
    config = _config("ekf")
    k = candidate_kpis(candidate_errors("ekf", MODEL, config.theta()[None], pack(frames, AY_NL)))
    rows = [
        metrics.manoeuvre_kpis(
            f["beta"].to_numpy(),
            SideslipFilter(config).predict(f)["beta_hat"].to_numpy(),
            f["ay"].to_numpy(),
            AY_NL,
        )
        for f in frames.values()
    ]
    assert sum(r["n_nl"] > 0 for r in rows) in (1, 2)  # some manoeuvres have no _nl KPIs
    table = pd.DataFrame(
        [{"estimator": "ekf", "manoeuvre_id": m, **r} for m, r in zip(frames, rows, strict=True)]
    )
    summary = kpi.summarise(table, n_resamples=1, seed=0).aggregates["ekf"]
    assert k["rmse"][0] == pytest.approx(summary["mean"]["rmse"].value, rel=1e-12)
    assert k["rmse_nl"][0] == pytest.approx(summary["mean"]["rmse_nl"].value, rel=1e-12)
    assert k["pooled_me"][0] == pytest.approx(summary["pooled"]["me"].value, rel=1e-12)
    assert k["pooled_me_nl"][0] == pytest.approx(summary["pooled"]["me_nl"].value, rel=1e-12)


def test_divergence_is_reported_as_nan() -> None:
    frame = synthetic_frame(TRUTH, seed=1, duration_s=5.0)
    data = pack({"a": frame}, AY_NL)
    bad = _config("ekf").theta()
    bad[0] = np.nan  # a NaN process noise makes the covariance non-finite at the first predict
    errors = candidate_errors("ekf", MODEL, np.stack([_config("ekf").theta(), bad]), data)
    assert np.isfinite(errors[0]).all() and np.isnan(errors[1]).all()
    assert np.isnan(candidate_kpis(errors)["rmse"][1])


def test_tyre_filter_refuses_data_without_forces() -> None:
    frame = synthetic_frame(TRUTH, seed=1, duration_s=2.0).drop(columns=["fy_fl"])
    with pytest.raises(ValueError, match="tyre forces"):
        SideslipFilter(_config("ukf_tyre")).predict(frame)
    assert np.isfinite(SideslipFilter(_config("ukf")).predict(frame)["beta_hat"]).all()


def test_sensor_noise_recovers_the_simulated_noise() -> None:
    frames = [
        synthetic_frame(
            TRUTH, seed=s, duration_s=30.0, noise={"ay": 0.15, "yaw_rate": 0.004, "fy": 100.0}
        )
        for s in range(3)
    ]
    sig = sensor_noise(frames)
    # a 5 Hz low-pass of white noise at 100 Hz keeps ~10 % of its power: the residual holds ~95 %
    assert sig["sigma_ay"] == pytest.approx(0.15, rel=0.1)
    assert sig["sigma_yaw_rate"] == pytest.approx(0.004, rel=0.1)
    assert sig["sigma_fy_front"] == pytest.approx(100.0, rel=0.1)


def test_pack_takes_the_non_linear_threshold() -> None:
    """The _nl errors are over |ay| >= the given threshold (params.yaml evaluate.ay_nl)."""
    frame = synthetic_frame(TRUTH, seed=2, duration_s=4.0, delta_amplitude=0.06)
    ay = np.abs(frame["ay"].to_numpy())
    assert (pack({"a": frame}, 4.0).nonlinear == (ay >= 4.0)).all()
    assert (pack({"a": frame}, 2.5).nonlinear == (ay >= 2.5)).all()


def test_eq6_band_reading_against_a_hand_computed_case() -> None:
    """Inside the band (flag on, tr_low <= dF < tr) the literal Eq. 6 reduces sigma by
    r_max (1 - exp(-0.05 ((dF - tr) / slope)^2)); the clipped reading does not reduce it."""
    nom, tr, tr_low, r_max, slope = 100.0, 700.0, 300.0, 50.0, 200.0
    # dF = 500: (500 - 700) / 200 = -1, so the literal reduction is 50 (1 - e^-0.05) = 2.4385
    literal, flag = adapted_sigma(nom, 500.0, 1.0, tr, tr_low, r_max, slope, False)
    assert flag == 1.0 and literal == pytest.approx(100.0 - 50.0 * (1 - math.exp(-0.05)), rel=1e-12)
    assert literal == pytest.approx(97.5615, abs=1e-4)
    clipped, flag = adapted_sigma(nom, 500.0, 1.0, tr, tr_low, r_max, slope, True)
    assert flag == 1.0 and clipped == nom
    # above tr both readings agree: dF = 1100 gives (1100 - 700) / 200 = 2, 50 (1 - e^-0.2)
    for clip in (False, True):
        sigma, _ = adapted_sigma(nom, 1100.0, 0.0, tr, tr_low, r_max, slope, clip)
        assert sigma == pytest.approx(100.0 - 50.0 * (1 - math.exp(-0.2)), rel=1e-12)
    with pytest.raises(ValueError, match="eq6_band"):
        replace(_config("ekf_tyre"), eq6_band="squared")


def test_beta_std_calibration_is_applied_everywhere(tmp_path, harsh: pd.DataFrame) -> None:
    raw = _config("ekf")
    cal = raw.with_tuned({"std_scale": 3.0, "std_floor": 0.002})
    std_raw = SideslipFilter(raw).predict(harsh)["beta_std"].to_numpy()
    std_cal = SideslipFilter(cal).predict(harsh)["beta_std"].to_numpy()
    np.testing.assert_allclose(std_cal, np.sqrt(9.0 * std_raw**2 + 0.002**2), rtol=1e-12)
    row = harsh.iloc[0]
    _, s = SideslipFilter(cal).stepper().step(row.delta, row.vx, row.ay, row.yaw_rate)
    assert s == pytest.approx(std_cal[0], rel=1e-12)
    path = tmp_path / "ekf.json"
    save_filter(cal, path)
    assert load_filter(path).config == cal


def test_the_accelerometer_gain_scales_ay_and_its_jacobian(harsh: pd.DataFrame) -> None:
    from pipeline.vehicle import measurement, measurement_jacobian

    # the compiled filters use it as filterpy does with the same measurement function
    c = replace(_config("ekf"), vehicle=replace(MODEL, ay_gain=1.06))
    ours = SideslipFilter(c).predict(harsh)["beta_hat"].to_numpy()
    assert np.max(np.abs(ours - filterpy_oracle(c, harsh)["beta"])) <= 1e-8
    assert np.max(np.abs(ours - SideslipFilter(_config("ekf")).predict(harsh)["beta_hat"])) > 1e-4

    rolled = replace(MODEL, ay_gain=1.06).packed()
    plain = MODEL.packed()
    state = (0.4, 0.3, 0.05, 18.0)  # vy, r, delta, vx: the front axle in its non-linear range
    h_rolled, h_plain, hi, lo = (np.empty(4) for _ in range(4))
    measurement(*state, rolled, h_rolled, 4)
    measurement(*state, plain, h_plain, 4)
    np.testing.assert_allclose(h_rolled, h_plain * [1.06, 1, 1, 1], rtol=1e-14)
    H = np.empty((4, 2))
    measurement_jacobian(*state, rolled, H, 4)
    vy, r, delta, vx = state
    for j, (dvy, dr) in enumerate([(1e-6, 0.0), (0.0, 1e-7)]):
        measurement(vy + dvy, r + dr, delta, vx, rolled, hi, 4)
        measurement(vy - dvy, r - dr, delta, vx, rolled, lo, 4)
        np.testing.assert_allclose(H[:, j], (hi - lo) / (2 * (dvy + dr)), rtol=1e-6, atol=1e-6)


def test_balanced_order_gives_each_thread_a_contiguous_block_of_equal_work() -> None:
    from pipeline.estimators.filter_batch import balanced_order

    # bench_filters' problem: 8 candidates x 24 manoeuvres of 2000/3500/5000/6500 samples
    lengths = np.tile(np.array([2000, 3500, 5000, 6500] * 6), 8)
    for threads in (1, 2, 3):
        order = balanced_order(lengths, threads)
        assert sorted(order) == list(range(len(lengths)))
        # numba's split: contiguous blocks of (nearly) equal count, one per thread
        blocks = np.array_split(lengths[order], threads)
        work = [b.sum() for b in blocks]
        assert max(work) - min(work) <= lengths.max()
    # the longest-first order it replaces put all the long tasks in the first block
    by_length = np.argsort(-lengths, kind="stable")
    halves = np.array_split(lengths[by_length], 2)
    assert halves[0].sum() > 2 * halves[1].sum()


def test_candidate_errors_do_not_depend_on_the_thread_count() -> None:
    import numba

    frames = {
        f"m{i}": synthetic_frame(TRUTH, seed=60 + i, duration_s=3.0 + 2 * i, delta_amplitude=0.05)
        for i in range(5)
    }
    data = pack(frames, AY_NL)
    thetas = np.stack([_config("ukf").with_tuned({"sigma_vy": s}).theta() for s in (0.01, 0.05)])
    before = numba.get_num_threads()
    try:
        runs = []
        for threads in (1, numba.config.NUMBA_NUM_THREADS):
            numba.set_num_threads(threads)
            runs.append(candidate_errors("ukf", MODEL, thetas, data))
    finally:
        numba.set_num_threads(before)
    np.testing.assert_array_equal(runs[0], runs[1])
