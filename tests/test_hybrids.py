"""The hybrid estimators: UKF features, the two candidates, their folder, the selection."""

import math

import numpy as np
import pandas as pd
import pytest

from pipeline.estimators import hybrids
from pipeline.estimators.filters import FilterConfig, SideslipFilter
from pipeline.estimators.networks import UKF_FEATURES_Y1, UKF_FEATURES_Y2, paper_spec
from pipeline.estimators.registry import load_estimator
from pipeline.estimators.training import (
    TrainConfig,
    build_samples,
    fit_spec,
    toy_manoeuvres,
    train_network,
)
from pipeline.schema import DataError
from pipeline.signal import LowPass, lowpass_frame


@pytest.fixture(scope="module")
def frames() -> list[pd.DataFrame]:
    return toy_manoeuvres(6, 600, seed=4)


def _ukf(name: str = "ukf") -> SideslipFilter:
    return SideslipFilter(FilterConfig(name=name))


def test_ukf_features_are_the_filters_causal_outputs(frames):
    frame = frames[0]
    ukf = _ukf("ukf_tyre")
    full = hybrids.ukf_features(ukf, frame)
    assert tuple(full.columns) == UKF_FEATURES_Y2
    plain = ukf.predict(frame)
    np.testing.assert_array_equal(full["ukf_beta"], plain["beta_hat"])
    np.testing.assert_array_equal(full["ukf_innov_fy_rear"], plain["innov_fy_rear"])
    # causal: the first 300 samples do not depend on what follows them
    prefix = hybrids.ukf_features(ukf, frame.iloc[:300])
    np.testing.assert_array_equal(prefix.to_numpy(), full.iloc[:300].to_numpy())
    assert tuple(hybrids.ukf_features(_ukf("ukf"), frame).columns) == UKF_FEATURES_Y1


def test_a_diverged_filter_gives_no_features_but_an_error(frames):
    frame = frames[1].copy()
    frame.loc[100:, "ay"] = np.nan
    with pytest.raises(DataError, match="m7.*ukf_beta.*diverged"):
        hybrids.ukf_features(_ukf(), frame, source="m7")


def test_training_features_are_low_passed_as_predict_will_see_them(frames):
    ukf, lp = _ukf(), LowPass()
    clean = frames[2]
    filtered = lowpass_frame(clean, lp)
    merged = hybrids.with_ukf_features(filtered, ukf, lp, clean=clean)
    # what TrainedNetwork.predict does with the raw features of the clean log
    raw = hybrids.with_ukf_features(clean, ukf)
    again = lowpass_frame(raw, lp, columns=UKF_FEATURES_Y1)
    for column in UKF_FEATURES_Y1:
        np.testing.assert_allclose(merged[column], again[column], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(merged["ay"], filtered["ay"])


class FakeNetwork:
    """Duck-typed network: the true beta plus a fixed offset, with a stated std."""

    def __init__(self, std: float, offset: float = 0.0) -> None:
        self.name = "fake"
        self.needs_tyre_forces = False
        self.std = std
        self.offset = offset

    def predict(self, frame: pd.DataFrame, source: str = "frame") -> pd.DataFrame:
        n = len(frame)
        return pd.DataFrame(
            {"beta_hat": frame["beta"].to_numpy() + self.offset, "beta_std": np.full(n, self.std)},
            index=frame.index,
        )


def _rms(a, b) -> float:
    return float(np.sqrt(np.mean((np.asarray(a) - np.asarray(b)) ** 2)))


def test_the_fused_filter_weighs_the_network_by_its_stated_std(frames):
    frame = frames[3]
    ukf = _ukf()
    plain = ukf.predict(frame)["beta_hat"].to_numpy()
    confident = hybrids.NetworkInformedFilter("hybrid", ukf, FakeNetwork(1e-4)).predict(frame)
    vague = hybrids.NetworkInformedFilter("hybrid", ukf, FakeNetwork(10.0)).predict(frame)
    beta = frame["beta"].to_numpy()
    # a confident, correct network pulls the filter onto the truth; a vague one changes nothing
    assert _rms(confident["beta_hat"], beta) < 0.1 * _rms(plain, beta)
    np.testing.assert_allclose(vague["beta_hat"], plain, rtol=0, atol=1e-6)
    # its std is the posterior's: smaller than the prior filter's once the network is fused
    assert np.median(confident["beta_std"]) < np.median(ukf.predict(frame)["beta_std"])
    assert {"network_beta", "network_beta_std"} <= set(confident.columns)


def test_the_fused_filters_std_is_recalibrated_to_its_errors(tmp_path, frames, trained):
    # a confident network with a bias: the fused covariance claims far too little
    fused = hybrids.NetworkInformedFilter("hybrid", _ukf(), FakeNetwork(1e-4, offset=0.003))
    raw = pd.concat([fused.predict(f) for f in frames[:3]])
    error = np.concatenate([fused.predict(f)["beta_hat"] - f["beta"] for f in frames[:3]])
    assert np.mean(np.abs(error) <= 1.96 * raw["beta_std"]) < 0.2
    calibrated = fused.with_std_calibration(error, raw["filter_beta_std"].to_numpy())
    out = pd.concat([calibrated.predict(f) for f in frames[3:]])
    held_out = np.concatenate([calibrated.predict(f)["beta_hat"] - f["beta"] for f in frames[3:]])
    np.testing.assert_array_equal(
        out["filter_beta_std"], pd.concat([fused.predict(f) for f in frames[3:]])["beta_std"]
    )
    assert 0.9 <= np.mean(np.abs(held_out) <= 1.96 * out["beta_std"]) <= 1.0
    # the calibration travels with the saved candidate
    hybrids.save_candidate(
        hybrids.NetworkInformedFilter("hybrid", _ukf(), trained[2], calibrated.std_calibration),
        tmp_path,
    )
    loaded = hybrids.load_candidate("hybrid", "network_informed_ukf", tmp_path)
    assert loaded.std_calibration == calibrated.std_calibration


def test_a_network_without_uncertainty_cannot_inform_the_filter(frames):
    with pytest.raises(ValueError, match="no uncertainty"):
        hybrids.NetworkInformedFilter("hybrid", _ukf(), FakeNetwork(np.nan)).predict(frames[0])


@pytest.fixture(scope="module")
def trained(frames):
    """A tiny UKF-informed network trained on merged toy frames, its MC dropout calibrated."""
    from pipeline.estimators.uncertainty import calibrate_uncertainty

    ukf, lp = _ukf(), LowPass()
    merged = [hybrids.with_ukf_features(lowpass_frame(f, lp), ukf, lp, clean=f) for f in frames]

    def train(name: str, data: list[pd.DataFrame]):
        spec = fit_spec(paper_spec(name, lp), data[:4])
        spec.hidden, spec.dropout = [16], 0.2
        config = TrainConfig(max_epochs=3, patience=3, batch_size=256, seed=0)
        samples = build_samples(data[:4], spec), build_samples(data[4:], spec)
        network = train_network(spec, *samples, config, progress=False).network
        return calibrate_uncertainty(network, data[4:], prefiltered=True, passes=8, seed=0)

    plain = train("ffnn", [lowpass_frame(f, lp) for f in frames])
    return ukf, train("hybrid", merged), plain


def test_the_ukf_informed_network_reads_the_features_itself(frames, trained):
    ukf, network, _ = trained
    hybrid = hybrids.UKFInformedNetwork("hybrid", ukf, network)
    assert not hybrid.needs_tyre_forces
    out = hybrid.predict(frames[5])
    assert len(out) == len(frames[5])
    assert np.isfinite(out["beta_hat"]).all() and (out["beta_std"] > 0).all()
    np.testing.assert_array_equal(out["ukf_beta"], ukf.predict(frames[5])["beta_hat"])
    # the same numbers as the network on a log that carries the features already
    direct = network.predict(hybrids.with_ukf_features(frames[5], ukf))
    np.testing.assert_array_equal(out["beta_hat"], direct["beta_hat"])


def test_hybrid_folder_round_trip_and_the_chosen_candidate(tmp_path, frames, trained):
    ukf, network, plain = trained
    fused_ukf = SideslipFilter(FilterConfig(name="ukf", pseudo_beta_scale=2.0))
    candidates = {
        "ukf_informed_network": hybrids.UKFInformedNetwork("hybrid", ukf, network),
        "network_informed_ukf": hybrids.NetworkInformedFilter("hybrid", fused_ukf, plain),
    }
    path = tmp_path / "hybrids" / "hybrid"
    hybrids.save_hybrid("hybrid", candidates, "network_informed_ukf", path, {"val_scores": {}})
    loaded = load_estimator("hybrid", tmp_path)
    assert isinstance(loaded, hybrids.NetworkInformedFilter)
    assert loaded.ukf.config.pseudo_beta_scale == 2.0
    frame = frames[5]
    for name, before in candidates.items():
        after = hybrids.load_hybrid(path, name)
        pd.testing.assert_frame_equal(after.predict(frame), before.predict(frame))
    with pytest.raises(ValueError, match="no candidate"):
        hybrids.load_hybrid(path, "both")
    with pytest.raises(ValueError, match="not among"):
        hybrids.save_hybrid("hybrid", candidates, "both", tmp_path / "x", {})


def test_a_hybrid_not_applicable_here_says_why(tmp_path):
    from pipeline.estimators.registry import NOT_APPLICABLE_FILE, NotApplicableError

    path = tmp_path / "hybrid_tyre"
    path.mkdir()
    blob = '{"estimator": "hybrid_tyre", "not_applicable": "no forces"}'
    (path / NOT_APPLICABLE_FILE).write_text(blob)
    with pytest.raises(NotApplicableError, match="not built: no forces"):
        hybrids.load_hybrid(path)


def test_selection_score_is_the_geometric_mean_of_the_finite_kpis():
    names = ("rmse", "rmse_nl", "me", "me_nl")
    score = hybrids.selection_score({"rmse": 1.0, "rmse_nl": 4.0, "me": 2.0, "me_nl": 8.0}, names)
    assert score == pytest.approx(64**0.25)
    partial = {"rmse": 1.0, "rmse_nl": math.nan, "me": 4.0, "me_nl": math.nan}
    assert hybrids.selection_score(partial, names) == pytest.approx(2.0)
    assert math.isnan(hybrids.selection_score({}, names))
