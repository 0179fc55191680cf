"""The networks' beta_std: MC-dropout passes, their calibration on held-out manoeuvres, the
interval statistics, the spec round trip and the search stage's calibration step."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from pipeline.estimators import networks as nets
from pipeline.estimators import sample_sets, toy_data, training
from pipeline.estimators import uncertainty as unc
from pipeline.schema import REFERENCE
from stages.common import read_timings

STRIDE = 10  # params.yaml search.uncertainty.stride


@pytest.fixture(scope="module", autouse=True)
def _torch() -> None:
    # one thread: on a shared 2-core machine two threads contend and run many times slower
    nets.configure_torch(1)


@pytest.fixture(scope="module")
def frames() -> list[pd.DataFrame]:
    return toy_data.toy_manoeuvres(10, 400, seed=5)


def _train(
    name: str,
    frames: list[pd.DataFrame],
    hidden: list[int],
    dropout: float,
    epochs: int = 3,
    **spec_changes,
) -> nets.TrainedNetwork:
    spec = dataclasses.replace(
        nets.paper_spec(name), hidden=hidden, dropout=dropout, **spec_changes
    )
    spec = sample_sets.fit_spec(spec, frames[:6])
    train = sample_sets.build_samples(frames[:6], spec)
    val = sample_sets.build_samples(frames[6:8], spec)
    base = training.PAPER_FFNN if spec.kind == "ffnn" else training.PAPER_LSTM
    config = dataclasses.replace(base, max_epochs=epochs, batch_size=256, seed=1)
    return training.train_network(spec, train, val, config, progress=False).network


@pytest.fixture(scope="module")
def ffnn(frames) -> nets.TrainedNetwork:
    return _train("ffnn", frames, [32, 16], 0.2)


@pytest.fixture(scope="module")
def rnn(frames) -> nets.TrainedNetwork:
    return _train("rnn", frames, [12, 8], 0.2, window=6)


def _with_beta(frames: list[pd.DataFrame], beta: list[np.ndarray]) -> list[pd.DataFrame]:
    out = []
    for frame, values in zip(frames, beta, strict=True):
        frame = frame.copy()
        frame[REFERENCE] = values
        out.append(frame)
    return out


def test_calibrated_std_is_finite_and_positive(ffnn, rnn, frames) -> None:
    for network in (ffnn, rnn):
        calibrated = unc.calibrate_uncertainty(
            network, frames[6:8], passes=10, seed=3, stride=STRIDE
        )
        u = calibrated.spec.uncertainty
        assert u["method"] == "mc_dropout" and u["fitted_on"] == "validation"
        assert u["passes"] == 10 and u["seed"] == 3 and u["stride"] == STRIDE
        assert u["scale"] > 0 and u["floor"] > 0
        std = calibrated.predict_filtered(frames[9])["beta_std"].to_numpy()
        assert np.all(np.isfinite(std)) and np.all(std > 0)
        # heteroscedastic: the MC spread makes the std vary over the manoeuvre
        assert std.max() > std.min()
        # the original network is left alone
        assert network.spec.uncertainty == {}


def test_mc_passes_are_deterministic_whatever_ran_before(ffnn, rnn, frames) -> None:
    for network in (ffnn, rnn):
        calibrated = unc.calibrate_uncertainty(
            network, frames[6:8], passes=6, seed=7, stride=STRIDE
        )
        first = calibrated.predict_filtered(frames[9])["beta_std"].to_numpy()
        # other torch RNG use and a train-mode dropout forward in between
        torch.manual_seed(12345)
        torch.rand(1000)
        calibrated.module.train()
        calibrated.module(torch.rand(4, *([6] if network.spec.kind == "lstm" else []), 5))
        calibrated.module.eval()
        state = torch.get_rng_state()
        again = calibrated.predict_filtered(frames[9])["beta_std"].to_numpy()
        np.testing.assert_array_equal(first, again)
        # and the process's RNG is not advanced by the passes
        assert torch.equal(state, torch.get_rng_state())
        # another seed draws other masks
        x = calibrated.normalised_inputs(frames[9])
        assert not np.array_equal(
            calibrated.mc_variance(x, 6, 7, 1), calibrated.mc_variance(x, 6, 8, 1)
        )


def test_the_passes_leave_beta_hat_and_eval_mode_unchanged(ffnn, rnn, frames) -> None:
    for network in (ffnn, rnn):
        before = network.predict_filtered(frames[9])["beta_hat"].to_numpy()
        calibrated = unc.calibrate_uncertainty(
            network, frames[6:8], passes=5, seed=0, stride=STRIDE
        )
        out = calibrated.predict_filtered(frames[9])
        np.testing.assert_array_equal(out["beta_hat"].to_numpy(), before)
        for module in (network.module, calibrated.module):
            assert not any(m.training for m in module.modules())
            assert not any(m._forward_hooks for m in module.modules())
        # unfiltered frames: predict applies the stored low-pass, as without uncertainty
        raw = calibrated.predict(frames[9])
        np.testing.assert_array_equal(
            raw["beta_hat"].to_numpy(), network.predict(frames[9])["beta_hat"].to_numpy()
        )
        assert np.all(np.isfinite(raw["beta_std"]))


def test_the_passes_have_nn_dropout_s_variance() -> None:
    # one hidden layer: beta = w . (m * h) / (1 - p) + b, so over the masks
    # Var = p / (1 - p) * sum(w^2 h^2), whatever the batch holds
    torch.manual_seed(0)
    spec = nets.NetworkSpec(
        "ffnn", "ffnn", "I1", [24], dropout=0.3, x_min=[0.0] * 5, x_max=[1.0] * 5
    )
    network = nets.TrainedNetwork(spec, nets.build_module(spec))
    x = torch.rand(7, 5)
    hidden = network.module.net[1](network.module.net[0](x))
    w = network.module.net[3].weight[0]
    expected = (0.3 / 0.7 * (w**2 * hidden**2).sum(dim=1)).detach().numpy()
    variance = network.mc_variance(x, 4000, seed=0)
    np.testing.assert_allclose(variance, expected, rtol=0.1)
    # the same sample gets the same variance alone or in a batch of others
    alone = network.mc_variance(x[3:4], 4000, seed=0)
    np.testing.assert_allclose(alone, variance[3:4], rtol=1e-5)


def test_known_gaussian_noise_gives_its_sigma_as_floor_and_95_percent_coverage(frames) -> None:
    # dropout 0: no MC spread, so the floor alone must carry the noise. Targets are the
    # network's own prediction plus i.i.d. noise of known sigma, so the residuals are exactly
    # that noise: the maximum-likelihood floor is their RMS and the intervals must cover 95 %.
    network = _train("ffnn", frames, [16], 0.0, epochs=1)
    sigma = 0.01
    rng = np.random.default_rng(0)
    data = toy_data.toy_manoeuvres(20, 400, seed=9)
    hats = [network.predict_filtered(f)["beta_hat"].to_numpy() for f in data]
    noisy = _with_beta(data, [h + rng.normal(0.0, sigma, len(h)) for h in hats])
    calibrated = unc.calibrate_uncertainty(network, noisy[:10], passes=4, seed=0, stride=STRIDE)
    u = calibrated.spec.uncertainty
    assert u["scale"] == 0.0
    residual = np.concatenate(
        [f[REFERENCE].to_numpy() - h for f, h in zip(noisy[:10], hats[:10], strict=True)]
    )
    assert u["floor"] == pytest.approx(np.sqrt(np.mean(residual**2)), rel=1e-9)
    assert u["floor"] == pytest.approx(sigma, rel=0.04)  # 4000 samples: 1.1 % std error
    held_out = [calibrated.predict_filtered(f) for f in noisy[10:]]
    stats = unc.interval_stats(
        np.concatenate([f[REFERENCE].to_numpy() for f in noisy[10:]]),
        np.concatenate([p["beta_hat"].to_numpy() for p in held_out]),
        np.concatenate([p["beta_std"].to_numpy() for p in held_out]),
    )
    assert stats["n"] == 4000
    assert stats["coverage"] == pytest.approx(0.95, abs=0.015)  # binomial std 0.34 %
    assert stats["mean_width_deg"] == pytest.approx(np.degrees(2 * 1.959964 * u["floor"]))


def test_a_network_trained_on_noisy_targets_calibrates_to_the_noise() -> None:
    # the same with training in the loop: targets with i.i.d. noise far above what the
    # network misses of the noiseless beta, so the residual RMS, and the floor, is ~sigma
    sigma = 0.01
    rng = np.random.default_rng(1)
    data = toy_data.toy_manoeuvres(16, 400, seed=21)
    noisy = _with_beta(data, [f[REFERENCE].to_numpy() + rng.normal(0, sigma, len(f)) for f in data])
    network = _train("ffnn", noisy, [32, 16], 0.0, epochs=8)
    calibrated = unc.calibrate_uncertainty(network, noisy[8:12], passes=4, seed=0, stride=STRIDE)
    assert calibrated.spec.uncertainty["floor"] == pytest.approx(sigma, rel=0.15)
    held_out = [calibrated.predict_filtered(f) for f in noisy[12:]]
    stats = unc.interval_stats(
        np.concatenate([f[REFERENCE].to_numpy() for f in noisy[12:]]),
        np.concatenate([p["beta_hat"].to_numpy() for p in held_out]),
        np.concatenate([p["beta_std"].to_numpy() for p in held_out]),
    )
    assert stats["coverage"] == pytest.approx(0.95, abs=0.03)


def test_the_scale_is_recovered_when_errors_follow_the_mc_spread(ffnn) -> None:
    data = toy_data.toy_manoeuvres(8, 400, seed=13)
    rng = np.random.default_rng(2)
    beta = []
    for frame in data:
        out = ffnn.predict_filtered(frame)
        var = ffnn.mc_variance(ffnn.normalised_inputs(frame), 10, 0, STRIDE)
        beta.append(out["beta_hat"].to_numpy() + 3.0 * np.sqrt(var) * rng.normal(size=len(var)))
    calibrated = unc.calibrate_uncertainty(
        ffnn, _with_beta(data, beta), passes=10, seed=0, stride=STRIDE
    )
    u = calibrated.spec.uncertainty
    assert u["scale"] == pytest.approx(3.0, rel=0.05)
    assert u["floor"] < 0.1 * 3.0 * np.sqrt(np.median(var))
    assert u["fit_interval"]["coverage"] == pytest.approx(0.95, abs=0.02)


def test_the_interpolated_stride_stays_close_to_every_sample(ffnn, rnn, frames) -> None:
    for network in (ffnn, rnn):
        x = network.normalised_inputs(frames[9])
        full = network.mc_variance(x, 8, 0, 1)
        strided = network.mc_variance(x, 8, 0, 5)
        # the same thinned networks, so only the interpolation differs; exact where computed
        np.testing.assert_array_equal(strided[::5], full[::5])
        assert strided[-1] == full[-1]
        rel = np.abs(np.sqrt(strided) / np.sqrt(full) - 1)
        assert np.median(rel) < 0.02


def test_a_network_without_calibration_still_returns_nan(ffnn, frames) -> None:
    out = ffnn.predict_filtered(frames[9])
    assert out["beta_std"].isna().all() and np.isfinite(out["beta_hat"]).all()
    assert ffnn.predict(frames[9])["beta_std"].isna().all()


def test_the_calibration_survives_the_spec_json_round_trip(rnn, frames, tmp_path: Path) -> None:
    calibrated = unc.calibrate_uncertainty(rnn, frames[6:8], passes=5, seed=2, stride=STRIDE)
    nets.save_network(calibrated, tmp_path / "rnn")
    loaded = nets.load_network(tmp_path / "rnn")
    assert loaded.spec.uncertainty == calibrated.spec.uncertainty
    assert loaded.spec == calibrated.spec
    pd.testing.assert_frame_equal(
        loaded.predict_filtered(frames[9]), calibrated.predict_filtered(frames[9])
    )
    # a spec.json written before the field existed loads with no uncertainty
    data = json.loads((tmp_path / "rnn" / nets.SPEC_FILE).read_text())
    del data["uncertainty"]
    (tmp_path / "rnn" / nets.SPEC_FILE).write_text(json.dumps(data))
    old = nets.load_network(tmp_path / "rnn")
    assert old.spec.uncertainty == {}
    assert old.predict_filtered(frames[9])["beta_std"].isna().all()


def test_a_hybrid_network_fed_ukf_columns_calibrates(frames) -> None:
    rng = np.random.default_rng(4)
    fed = []
    for frame in frames:
        frame = frame.copy()
        n = len(frame)
        frame["ukf_beta"] = frame[REFERENCE] + rng.normal(0, 0.002, n)
        frame["ukf_beta_std"] = 0.003 + 0.001 * rng.random(n)
        frame["ukf_innov_ay"] = rng.normal(0, 0.1, n)
        frame["ukf_innov_yaw_rate"] = rng.normal(0, 0.01, n)
        fed.append(frame)
    network = _train("hybrid", fed, [16], 0.2)
    assert network.spec.input_set == "I1U"
    calibrated = unc.calibrate_uncertainty(network, fed[6:8], passes=5, seed=0, stride=STRIDE)
    std = calibrated.predict_filtered(fed[9])["beta_std"].to_numpy()
    assert np.all(np.isfinite(std)) and np.all(std > 0)
    # clean (not low-passed) frames: the stored low-pass is applied to the inputs first
    raw = unc.calibrate_uncertainty(
        network, fed[6:8], prefiltered=False, passes=5, seed=0, stride=STRIDE
    )
    assert raw.spec.uncertainty["scale"] > 0
    with pytest.raises(Exception, match="ukf_beta"):
        calibrated.predict_filtered(frames[9])


def test_interval_stats_counts_and_widths() -> None:
    beta = np.zeros(4)
    beta_hat = np.array([0.0, 0.01, 0.03, np.nan])
    std = np.full(4, 0.01)
    stats = unc.interval_stats(beta, beta_hat, std, confidence=0.95)
    assert stats["n"] == 3
    assert stats["coverage"] == pytest.approx(2 / 3)
    assert stats["mean_width_deg"] == pytest.approx(np.degrees(2 * 1.959964 * 0.01))
    assert unc.interval_stats(beta, beta, np.full(4, np.nan))["n"] == 0


def test_fit_calibration_maximises_the_likelihood() -> None:
    rng = np.random.default_rng(3)
    var_mc = rng.uniform(0.5, 4.0, 20000) * 1e-6
    residual = np.sqrt(2.0**2 * var_mc + 0.001**2) * rng.normal(size=var_mc.size)
    scale, floor, nll = unc.fit_calibration(residual, var_mc)
    assert scale == pytest.approx(2.0, rel=0.05) and floor == pytest.approx(0.001, rel=0.1)
    for a, b in ((scale * 1.1, floor), (scale, floor * 0.9)):
        s2 = a**2 * var_mc + b**2
        assert nll < 0.5 * np.mean(np.log(2 * np.pi * s2) + residual**2 / s2)
    with pytest.raises(ValueError, match="finite"):
        unc.fit_calibration(np.array([np.nan]), np.array([1.0]))


def test_the_search_stage_calibrates_the_best_network(tmp_path, monkeypatch) -> None:
    import mlflow
    import yaml

    from stages import search as stage
    from tests.repo_params import repo_section
    from tests.test_search import _dataset

    _dataset(tmp_path, tyre_forces=False)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path / 'mlflow.db'}")
    assert stage.main(["ffnn"]) == 0
    report = json.loads((tmp_path / "reports" / "search" / "ffnn.json").read_text())
    block = report["uncertainty"]
    assert block["method"] == "mc_dropout" and block["fitted_on"] == "validation"
    assert block["passes"] == repo_section("search")["uncertainty"]["passes_ffnn"]
    assert 0 < block["fit_interval"]["coverage"] <= 1
    # the calibration's wall-clock time is set aside, out of the DVC-tracked report
    assert "seconds" not in block
    assert read_timings(tmp_path / "reports/search/ffnn.json")["uncertainty"]["seconds"] > 0
    network = nets.load_network(tmp_path / "models" / "networks" / "ffnn")
    assert network.spec.uncertainty == block
    runs = mlflow.search_runs(experiment_names=["sideslip-pipeline"])
    parent = runs[runs["tags.mlflow.parentRunId"].isna()].iloc[0]
    assert parent["metrics.uncertainty_scale"] == pytest.approx(block["scale"])
    assert parent["metrics.val_coverage"] == pytest.approx(block["fit_interval"]["coverage"])

    # other passes: the same study goes on (no new trials), only the calibration changes
    params = yaml.safe_load((tmp_path / "params.yaml").read_text())
    params["search"]["uncertainty"]["passes_ffnn"] = 4
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
    assert stage.main(["ffnn"]) == 0
    again = json.loads((tmp_path / "reports" / "search" / "ffnn.json").read_text())
    assert again["study"] == report["study"]
    assert again["trials"] == report["trials"]
    assert again["uncertainty"]["passes"] == 4
