"""Innovations and the sideslip pseudo-measurement (network-informed EKF/UKF) against filterpy."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest

from pipeline.estimators.filter_batch import candidate_errors, pack
from pipeline.estimators.filter_config import KINDS
from pipeline.estimators.filters import (
    INNOVATION_COLUMNS,
    SideslipFilter,
    load_filter,
    save_filter,
)
from pipeline.schema import DataError, axle_lateral_forces
from pipeline.vehicle import (
    synthetic_frame,
)
from tests.test_filters import MODEL, TRUTH, _config, filterpy_oracle

AY_NL = 4.0  # m/s^2, the paper's non-linear range (params.yaml evaluate.ay_nl)
MEASURED = ("innov_ay", "innov_yaw_rate", "innov_fy_front", "innov_fy_rear")


@pytest.fixture(scope="module")
def frame() -> pd.DataFrame:
    # the harsh manoeuvre of test_filters: the adaptation switches, the tyres saturate
    return synthetic_frame(TRUTH, seed=3, duration_s=25.0, delta_amplitude=0.07)


def _network_like(frame: pd.DataFrame, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A stand-in for a network's beta and its std: the reference with a bias and noise, some
    samples without an estimate (NaN), a few with a zero std (unusable)."""
    rng = np.random.default_rng(seed)
    n = len(frame)
    beta = frame["beta"].to_numpy() + 0.004 + rng.normal(0.0, 0.003, n)
    std = np.full(n, 0.003) * rng.uniform(0.5, 2.0, n)
    beta[rng.random(n) < 0.1] = np.nan
    std[rng.random(n) < 0.05] = np.nan
    std[rng.random(n) < 0.02] = 0.0
    return beta, std


def _assert_innovations(ours: pd.DataFrame, ref: dict[str, np.ndarray], nz: int) -> None:
    for j, col in enumerate(MEASURED):
        got = ours[col].to_numpy()
        if j >= nz:
            assert np.isnan(got).all(), col
            continue
        # the forces are kN-sized: the tolerance is relative to each channel's scale
        scale = np.max(np.abs(ref["innov"][:, j]))
        np.testing.assert_allclose(got, ref["innov"][:, j], rtol=0, atol=1e-9 * scale, err_msg=col)


@pytest.mark.parametrize("name", list(KINDS))
def test_innovations_equal_filterpy_y(name: str, frame: pd.DataFrame) -> None:
    c = _config(name)
    ours = SideslipFilter(c).predict(frame)
    ref = filterpy_oracle(c, frame)
    assert list(ours.columns[-5:]) == list(INNOVATION_COLUMNS)
    _assert_innovations(ours, ref, c.kind.nz)
    assert np.isnan(ours["innov_beta"]).all()
    # not all zeros: the innovation carries the model mismatch the hybrids learn from
    assert ours["innov_ay"].abs().max() > 0.1


@pytest.mark.parametrize("name", list(KINDS))
def test_pseudo_update_matches_filterpy_sequential_update(name: str, frame: pd.DataFrame) -> None:
    c = _config(name).with_tuned({"pseudo_beta_scale": 1.5})
    bp, bps = _network_like(frame)
    ours = SideslipFilter(c).predict(frame, bp, bps)
    ref = filterpy_oracle(c, frame, bp, bps)
    assert np.isfinite(ours["beta_hat"]).all()
    assert np.max(np.abs(ours["beta_hat"].to_numpy() - ref["beta"])) <= 1e-10
    np.testing.assert_allclose(ours["beta_std"], ref["beta_std"], rtol=1e-8, atol=0)
    _assert_innovations(ours, ref, c.kind.nz)
    fused = np.isfinite(ref["innov_beta"])
    np.testing.assert_array_equal(np.isfinite(ours["innov_beta"].to_numpy()), fused)
    np.testing.assert_allclose(ours["innov_beta"][fused], ref["innov_beta"][fused], atol=1e-10)
    # the comparison is not vacuous: the pseudo-measurement moves the estimate
    plain = SideslipFilter(c).predict(frame)["beta_hat"].to_numpy()
    assert np.max(np.abs(ours["beta_hat"].to_numpy() - plain)) > 1e-3


@pytest.mark.parametrize("name", list(KINDS))
def test_huge_pseudo_std_is_the_plain_filter(name: str, frame: pd.DataFrame) -> None:
    c = _config(name)
    bp, _ = _network_like(frame)
    plain = SideslipFilter(c).predict(frame)
    vague = SideslipFilter(c).predict(frame, bp, np.full(len(frame), 1e6))
    np.testing.assert_allclose(vague["beta_hat"], plain["beta_hat"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(vague["beta_std"], plain["beta_std"], rtol=1e-9, atol=0)


@pytest.mark.parametrize("name", list(KINDS))
def test_tiny_pseudo_std_follows_the_pseudo_measurement(name: str, frame: pd.DataFrame) -> None:
    c = _config(name)
    # far from what the plain filter estimates: a biased, wobbling "network"
    t = frame["t"].to_numpy()
    bp = frame["beta"].to_numpy() + 0.02 + 0.01 * np.sin(2.0 * t)
    est = SideslipFilter(c).predict(frame, bp, np.full(len(frame), 1e-6))
    plain = SideslipFilter(c).predict(frame)
    assert np.max(np.abs(plain["beta_hat"] - bp)) > 0.01
    # what is left is the linearisation error of one update through atan (~1e-5 rad where
    # the filter's own prior is 0.02 rad off), not the pseudo-measurement's noise
    err = np.abs(est["beta_hat"] - bp)
    assert err.max() < 1e-4 and err.median() < 1e-5
    assert (est["beta_std"] < 2e-6).all()


def test_nan_pseudo_samples_are_skipped(frame: pd.DataFrame) -> None:
    n = len(frame)
    c = _config("ukf_tyre")
    plain = SideslipFilter(c).predict(frame)
    # nothing usable at all: a NaN value, a NaN std, a zero or a negative std in turn
    k = np.arange(n) % 4
    bp = np.where(k == 0, np.nan, frame["beta"].to_numpy())
    bps = np.select([k == 1, k == 2, k == 3], [np.nan, 0.0, -0.01], 0.01)
    pd.testing.assert_frame_equal(SideslipFilter(c).predict(frame, bp, bps), plain)
    # usable from sample 500 on: identical before, fused from there
    bp2 = frame["beta"].to_numpy() + 0.01
    bps2 = np.full(n, 0.002)
    bp2[:500] = np.nan
    bp2[800:850] = np.nan
    est = SideslipFilter(c).predict(frame, bp2, bps2)
    pd.testing.assert_frame_equal(est.iloc[:500], plain.iloc[:500])
    np.testing.assert_array_equal(est["innov_beta"].isna().to_numpy(), np.isnan(bp2))
    assert np.abs(est["beta_hat"].iloc[500:] - plain["beta_hat"].iloc[500:]).max() > 1e-3


def test_pseudo_arguments_are_checked(frame: pd.DataFrame) -> None:
    flt = SideslipFilter(_config("ekf"))
    bp, bps = _network_like(frame)
    with pytest.raises(ValueError, match="go together"):
        flt.predict(frame, bp)
    with pytest.raises(DataError, match="beta_pseudo_std"):
        flt.predict(frame, bp, bps[:-1])
    with pytest.raises(ValueError, match="pseudo_beta_scale"):
        _config("ekf").with_tuned({"pseudo_beta_scale": 0.0})
    # a Series (e.g. a network's output column) is taken as well
    pd.testing.assert_frame_equal(
        flt.predict(frame, pd.Series(bp), pd.Series(bps)), flt.predict(frame, bp, bps)
    )


@pytest.mark.parametrize("name", ["ekf", "ukf_tyre"])
def test_batch_evaluate_with_pseudo_equals_one_by_one(name: str) -> None:
    frames = {
        f"m{i}": synthetic_frame(TRUTH, seed=10 + i, duration_s=5.0 + 3 * i, delta_amplitude=0.05)
        for i in range(4)
    }
    pseudo = {mid: _network_like(f, seed=i) for i, (mid, f) in enumerate(frames.items())}
    base = _config(name)
    configs = [base, base.with_tuned({"pseudo_beta_scale": 4.0})]
    thetas = np.stack([cfg.theta() for cfg in configs])
    for max_samples in (None, 300):
        data = pack(frames, AY_NL, max_samples=max_samples, pseudo=pseudo)
        assert data.has_pseudo
        errors = candidate_errors(name, MODEL, thetas, data)
        for s, cfg in enumerate(configs):
            flt = SideslipFilter(cfg)
            for m, (mid, frame) in enumerate(frames.items()):
                cut = slice(None, max_samples)
                bp, bps = pseudo[mid]
                e = flt.predict(frame.iloc[cut], bp[cut], bps[cut])["beta_hat"] - frame["beta"][cut]
                assert errors[s, m, 0] == pytest.approx(float((e**2).sum()), rel=1e-12)
                assert errors[s, m, 4] == pytest.approx(float(np.abs(e).max()), rel=1e-12)
        # the scale is each theta's own: a weaker pseudo-measurement gives other errors
        assert not np.allclose(errors[0, :, 0], errors[1, :, 0])
    plain = pack(frames, AY_NL)
    assert not plain.has_pseudo and np.isnan(plain.beta_pseudo).all()
    np.testing.assert_array_equal(
        candidate_errors(name, MODEL, thetas, plain),
        candidate_errors(name, MODEL, thetas[:1].repeat(2, 0), plain),
    )


def test_pack_refuses_incomplete_pseudo() -> None:
    frames = {f"m{i}": synthetic_frame(TRUTH, seed=i, duration_s=2.0) for i in range(2)}
    one = {"m0": _network_like(frames["m0"])}
    with pytest.raises(DataError, match="m1"):
        pack(frames, AY_NL, pseudo=one)
    short = {
        mid: (bp[:-1], bps[:-1])
        for mid, (bp, bps) in ((m, _network_like(f)) for m, f in frames.items())
    }
    with pytest.raises(DataError, match="samples"):
        pack(frames, AY_NL, pseudo=short)


def test_json_round_trip_with_pseudo_scale(tmp_path, frame: pd.DataFrame) -> None:
    c = _config("ukf").with_tuned({"pseudo_beta_scale": 2.5})
    path = tmp_path / "ukf.json"
    save_filter(c, path)
    blob = json.loads(path.read_text())
    assert blob["pseudo_measurement"] == {"beta_std_scale": 2.5}
    loaded = load_filter(path)
    assert loaded.config == c
    bp, bps = _network_like(frame)
    pd.testing.assert_frame_equal(
        loaded.predict(frame, bp, bps), SideslipFilter(c).predict(frame, bp, bps)
    )
    # a file written before the pseudo-measurement existed
    del blob["pseudo_measurement"]
    path.write_text(json.dumps(blob))
    old = load_filter(path)
    assert old.config.pseudo_beta_scale == 1.0
    assert old.config == c.with_tuned({"pseudo_beta_scale": 1.0})


@pytest.mark.parametrize("name", list(KINDS))
def test_causal_step_with_pseudo_equals_batch(name: str, frame: pd.DataFrame) -> None:
    c = _config(name)
    bp, bps = _network_like(frame)
    batch = SideslipFilter(c).predict(frame, bp, bps)
    stepper = SideslipFilter(c).stepper()
    assert all(math.isnan(v) for v in stepper.innovations.values())
    fyf, fyr = axle_lateral_forces(frame)
    beta, std, innov = [], [], []
    for k, row in enumerate(frame.itertuples()):
        b, s = stepper.step(row.delta, row.vx, row.ay, row.yaw_rate, fyf[k], fyr[k], bp[k], bps[k])
        beta.append(b)
        std.append(s)
        innov.append(list(stepper.innovations.values()))
    np.testing.assert_allclose(beta, batch["beta_hat"], rtol=0, atol=1e-14)
    np.testing.assert_allclose(std, batch["beta_std"], rtol=1e-13, atol=0)
    np.testing.assert_allclose(
        np.array(innov), batch[list(INNOVATION_COLUMNS)].to_numpy(), rtol=1e-12, atol=1e-12
    )
