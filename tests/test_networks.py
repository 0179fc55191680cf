"""The sideslip networks: modules, windows, normalisation, training, save/load, predict."""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from pipeline.estimators import networks as nets
from pipeline.estimators import sample_sets, toy_data, training
from pipeline.estimators.registry import load_estimator
from pipeline.schema import WHEEL_FORCES, DataError
from pipeline.signal import LowPass, lowpass_frame

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module", autouse=True)
def _torch() -> None:
    # one thread: on a shared 2-core machine two threads contend and run many times slower
    nets.configure_torch(1)


@pytest.fixture(scope="module")
def frames() -> list[pd.DataFrame]:
    return toy_data.toy_manoeuvres(10, 400, seed=3)


def _quick(name: str, frames: list[pd.DataFrame], epochs: int = 3, seed: int = 0):
    spec = sample_sets.fit_spec(nets.paper_spec(name), frames[:7])
    train = sample_sets.build_samples(frames[:7], spec)
    val = sample_sets.build_samples(frames[7:], spec)
    base = training.PAPER_FFNN if spec.kind == "ffnn" else training.PAPER_LSTM
    config = dataclasses.replace(base, max_epochs=epochs, seed=seed)
    return training.train_network(spec, train, val, config, progress=False)


def test_activation_lstm_with_tanh_equals_the_fused_lstm() -> None:
    torch.manual_seed(0)
    fused = torch.nn.LSTM(5, 12, batch_first=True)
    cell = nets.ActivationLSTM(5, 12, "tanh")
    cell.load_state_dict(fused.state_dict())
    x = torch.rand(7, 20, 5)
    np.testing.assert_allclose(cell(x)[0].detach(), fused(x)[0].detach(), atol=1e-6)
    # the sigmoid cell is a different function, not a renamed tanh one
    sig = nets.ActivationLSTM(5, 12, "sigmoid")
    sig.load_state_dict(fused.state_dict())
    assert (sig(x)[0] - fused(x)[0]).abs().max() > 1e-2


def test_paper_architectures() -> None:
    for name, hidden in nets.PAPER_HIDDEN.items():
        spec = nets.paper_spec(name)
        module = nets.build_module(spec)
        assert spec.hidden == list(hidden)
        # the hybrids' networks read the UKF's 4 (IMU) or 6 (tyre) features as well
        n_in = (17 if name.endswith("_tyre") else 5) + (
            (6 if name.endswith("_tyre") else 4) if name.startswith("hybrid") else 0
        )
        if spec.kind == "ffnn":
            linears = [m for m in module.modules() if isinstance(m, torch.nn.Linear)]
            assert [(m.in_features, m.out_features) for m in linears] == [
                (n_in, hidden[0]),
                (hidden[0], hidden[1]),
                (hidden[1], 1),
            ]
            assert spec.window == 1
        else:
            assert spec.window == 20
            assert [layer.hidden_size for layer in module.layers] == list(hidden)
        dropouts = [m.p for m in module.modules() if isinstance(m, torch.nn.Dropout)]
        assert dropouts and all(p == 0.2 for p in dropouts)


def test_xavier_initialisation_bounds() -> None:
    torch.manual_seed(0)
    module = nets.FFNN(5, [250, 100], 0.2)
    first = module.net[0]
    bound = np.sqrt(6.0 / (5 + 250))
    assert first.weight.abs().max() <= bound
    assert first.weight.abs().max() > 0.9 * bound  # uniform over the whole Xavier range
    assert torch.all(first.bias == 0)


def test_windows_repeat_the_first_sample_and_never_cross_manoeuvres(
    frames: list[pd.DataFrame],
) -> None:
    spec = sample_sets.fit_spec(nets.paper_spec("rnn"), frames[:3])
    samples = sample_sets.build_samples(frames[:3], spec, max_window=30)
    window = 20
    samples = samples.with_window(window)
    # oracle: windows built sample by sample from each manoeuvre on its own
    expected = []
    for frame in frames[:3]:
        x = nets.normalise(nets.frame_inputs(frame, spec.inputs), spec)
        for k in range(len(x)):
            rows = [max(j, 0) for j in range(k - window + 1, k + 1)]
            expected.append(x[rows])
    got = samples.inputs(torch.arange(len(samples))).numpy()
    np.testing.assert_array_equal(got, np.stack(expected))
    # and predict's own windows agree with training's for one manoeuvre
    x1 = torch.from_numpy(nets.normalise(nets.frame_inputs(frames[1], spec.inputs), spec))
    n0 = len(frames[0])
    np.testing.assert_array_equal(
        nets.padded_windows(x1, window).numpy(), got[n0 : n0 + len(frames[1])]
    )


def test_normalisation_uses_the_training_set_only(frames: list[pd.DataFrame]) -> None:
    spec = sample_sets.fit_spec(nets.paper_spec("ffnn_tyre"), frames[:4])
    x_train = np.concatenate([f[list(spec.inputs)].to_numpy() for f in frames[:4]])
    np.testing.assert_allclose(spec.x_min, x_train.min(axis=0))
    np.testing.assert_allclose(spec.x_max, x_train.max(axis=0))
    x_all = np.concatenate([f[list(spec.inputs)].to_numpy() for f in frames])
    assert not np.allclose(spec.x_min, x_all.min(axis=0))  # the others were not used
    scaled = nets.normalise(x_train, spec)
    assert scaled.min() == pytest.approx(0.0) and scaled.max() == pytest.approx(1.0, abs=1e-6)
    beta = np.concatenate([f["beta"].to_numpy() for f in frames[:4]])
    assert spec.y_mean == pytest.approx(beta.mean()) and spec.y_std == pytest.approx(beta.std())


def test_training_learns_and_early_stopping_keeps_the_best_epoch(
    frames: list[pd.DataFrame],
) -> None:
    result = _quick("ffnn", frames, epochs=6)
    # standardised target: a constant predictor scores about 1
    assert result.best_val_loss < 0.6
    assert result.best_val_loss == min(result.val_loss)
    assert result.best_epoch == int(np.argmin(result.val_loss))
    # the restored weights are the best epoch's: re-evaluating gives the best loss
    spec = result.network.spec
    val = sample_sets.build_samples(frames[7:], spec)
    assert training.evaluate_loss(result.network.module, val) == pytest.approx(
        result.best_val_loss, rel=1e-5
    )


# a learning rate this large diverges or stalls: patience 1 must stop well before 30
DIVERGING = training.TrainConfig(lr=0.5, batch_size=64, patience=1, max_epochs=30)


def _ffnn_sets(frames: list[pd.DataFrame]):
    """The paper FFNN's spec fitted on the first 7 frames, their samples and the rest's."""
    spec = sample_sets.fit_spec(nets.paper_spec("ffnn"), frames[:7])
    return (
        spec,
        sample_sets.build_samples(frames[:7], spec),
        sample_sets.build_samples(frames[7:], spec),
    )


def test_early_stopping_stops_after_patience(frames: list[pd.DataFrame]) -> None:
    spec, train, val = _ffnn_sets(frames)
    result = training.train_network(spec, train, val, DIVERGING, progress=False)
    assert result.stopped_early and result.epochs < 30
    assert result.epochs == result.best_epoch + 2


def test_early_stopping_waits_for_min_epochs_and_the_rate_halves_on_a_plateau(
    frames: list[pd.DataFrame],
) -> None:
    """min_epochs: patience may stop the run only from that epoch on; lr_patience: the
    optimiser's rate halves after lr_patience + 1 epochs without a better val loss."""
    spec, train, val = _ffnn_sets(frames)
    early = training.train_network(spec, train, val, DIVERGING, progress=False)
    assert early.stopped_early and early.epochs < 12
    held = training.train_network(
        spec, train, val, dataclasses.replace(DIVERGING, min_epochs=12), progress=False
    )
    assert held.epochs >= 12 and held.train_loss[: early.epochs] == early.train_loss

    rates: list[float] = []
    make = training.make_optimiser

    def recording(module, config):
        optimiser = make(module, config)
        step = optimiser.step

        def logged(*args, **kwargs):
            rates.append(optimiser.param_groups[0]["lr"])
            return step(*args, **kwargs)

        optimiser.step = logged
        return optimiser

    config = dataclasses.replace(DIVERGING, patience=100, max_epochs=16, lr_patience=0)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(training, "make_optimiser", recording)
        result = training.train_network(spec, train, val, config, progress=False)
    per_epoch = len(rates) // result.epochs
    epoch_rates = rates[::per_epoch]
    expected, best = [0.5], math.inf
    for loss in result.val_loss[:-1]:  # torch's rule: better by a relative 1e-4
        better = loss < best * (1 - 1e-4)
        best = loss if better else best
        expected.append(expected[-1] * (1.0 if better else 0.5))
    assert epoch_rates == pytest.approx(expected) and min(expected) < 0.5


def test_training_is_deterministic(frames: list[pd.DataFrame]) -> None:
    a = _quick("rnn", frames, epochs=2, seed=5)
    b = _quick("rnn", frames, epochs=2, seed=5)
    c = _quick("rnn", frames, epochs=2, seed=6)
    assert a.val_loss == b.val_loss
    for (ka, va), (_, vb) in zip(
        a.network.module.state_dict().items(), b.network.module.state_dict().items(), strict=True
    ):
        assert torch.equal(va, vb), ka
    assert a.val_loss != c.val_loss


def test_predict_applies_the_stored_lowpass(frames: list[pd.DataFrame]) -> None:
    result = _quick("rnn_tyre", frames, epochs=1)
    network = result.network
    clean = frames[8].copy()
    clean.index = pd.RangeIndex(100, 100 + len(clean))
    out = network.predict(clean)
    assert list(out.columns) == ["beta_hat", "beta_std"]
    assert out.index.equals(clean.index)
    assert out["beta_std"].isna().all() and np.isfinite(out["beta_hat"]).all()
    filtered = lowpass_frame(
        clean, LowPass.from_dict(network.spec.lowpass), columns=network.spec.inputs
    )
    np.testing.assert_array_equal(out["beta_hat"], network.predict_filtered(filtered)["beta_hat"])
    # and the filter made a difference, so the test could have failed
    assert not np.array_equal(out["beta_hat"], network.predict_filtered(clean)["beta_hat"])
    assert network.needs_tyre_forces and network.name == "rnn_tyre"


def test_predict_names_a_missing_channel(frames: list[pd.DataFrame]) -> None:
    network = _quick("ffnn_tyre", frames, epochs=1).network
    with pytest.raises(DataError, match="fy_rl"):
        network.predict(frames[8].drop(columns=["fy_rl"]), source="log.mf4")
    no_forces = frames[8].drop(columns=list(WHEEL_FORCES))
    imu_only = _quick("ffnn", frames, epochs=1).network
    assert not imu_only.needs_tyre_forces
    assert len(imu_only.predict(no_forces)) == len(no_forces)


def test_saved_network_reproduces_predictions_in_a_fresh_process(
    frames: list[pd.DataFrame], tmp_path: Path
) -> None:
    for name in ("ffnn", "rnn"):
        network = _quick(name, frames, epochs=1).network
        folder = nets.save_network(network, tmp_path / "models" / "networks" / name)
        spec = json.loads((folder / nets.SPEC_FILE).read_text())
        assert spec["lowpass"] == LowPass().to_dict() and spec["input_set"] == "I1"
        log = tmp_path / f"{name}_log.parquet"
        frames[9].to_parquet(log)
        expected = network.predict(frames[9])["beta_hat"].to_numpy()
        script = (
            "import sys, numpy as np, pandas as pd\n"
            "from pipeline.estimators.registry import load_estimator\n"
            "est = load_estimator(sys.argv[1], sys.argv[2])\n"
            "out = est.predict(pd.read_parquet(sys.argv[3]))\n"
            "np.save(sys.argv[4], out['beta_hat'].to_numpy())\n"
        )
        target = tmp_path / f"{name}.npy"
        subprocess.run(
            [sys.executable, "-c", script, name, str(tmp_path / "models"), str(log), str(target)],
            check=True,
            cwd=REPO,
            timeout=120,
        )
        np.testing.assert_array_equal(np.load(target), expected)
    # the registry in this process finds the same folder layout
    assert load_estimator("rnn", tmp_path / "models").name == "rnn"


def test_spec_rejects_inconsistent_configurations() -> None:
    with pytest.raises(ValueError, match="window must be 1"):
        nets.NetworkSpec(name="x", kind="ffnn", input_set="I1", hidden=[8], window=5)
    with pytest.raises(ValueError, match="input set"):
        nets.NetworkSpec(name="x", kind="lstm", input_set="I3", hidden=[8], window=5)
    with pytest.raises(ValueError, match="unknown network"):
        nets.variant("cnn")


# --------------------------------------------------------------------------------------------
# LSTM sequence mode, mirror symmetry, dropout


def test_a_spec_written_before_the_lstm_modes_loads_as_a_window_model(
    frames: list[pd.DataFrame], tmp_path: Path
) -> None:
    spec = dataclasses.replace(
        sample_sets.fit_spec(nets.paper_spec("rnn"), frames[:7]), lstm_mode="window"
    )
    torch.manual_seed(0)
    network = nets.TrainedNetwork(spec, nets.build_module(spec))
    folder = nets.save_network(network, tmp_path / "rnn")
    old = json.loads((folder / nets.SPEC_FILE).read_text())
    for key in ("lstm_mode", "chunk_len", "warmup", "antisymmetric"):
        del old[key]
    (folder / nets.SPEC_FILE).write_text(json.dumps(old))
    loaded = nets.load_network(folder)
    assert loaded.spec.lstm_mode == "window" and not loaded.spec.antisymmetric
    np.testing.assert_array_equal(
        loaded.predict(frames[8])["beta_hat"], network.predict(frames[8])["beta_hat"]
    )
    # a new spec defaults to sequence mode, which is a different prediction
    sequence = dataclasses.replace(spec, lstm_mode="sequence")
    other = nets.TrainedNetwork(sequence, network.module).predict(frames[8])["beta_hat"]
    assert np.abs(other - network.predict(frames[8])["beta_hat"]).max() > 1e-6


@pytest.mark.parametrize("activation", ["tanh", "sigmoid"])
def test_sequence_in_chunks_equals_the_whole_and_its_last_step_the_window(activation: str) -> None:
    torch.manual_seed(1)
    module = nets.LSTMNet(5, [12, 7], 0.2, activation).eval()
    x = torch.rand(3, 50, 5)
    with torch.no_grad():
        whole, _ = module.sequence(x)
        first, state = module.sequence(x[:, :17])
        rest, _ = module.sequence(x[:, 17:], state)
        np.testing.assert_allclose(torch.cat([first, rest], 1), whole, rtol=0, atol=1e-6)
        np.testing.assert_allclose(module(x), whole[:, -1], rtol=0, atol=1e-6)


def test_chunk_plans_never_cross_manoeuvres_and_skip_the_warmup(
    frames: list[pd.DataFrame],
) -> None:
    spec = sample_sets.fit_spec(nets.paper_spec("rnn"), frames[:7])
    samples = sample_sets.build_samples(frames[:7], spec)
    segments = samples.segments.numpy()
    lengths = [len(f) for f in frames[:7]]
    assert (segments[:, 1] - segments[:, 0]).tolist() == lengths
    plan = sample_sets.plan_chunks(samples.segments, 64, 10, 3, torch.Generator().manual_seed(0))
    seg_of = np.full(len(samples.x), -1)
    for k, (a, b) in enumerate(segments):
        seg_of[a:b] = k
    rows, mask, fresh = plan.rows.numpy(), plan.mask.numpy(), plan.fresh.numpy()
    seen = np.zeros(len(samples.x), dtype=int)
    for t in range(rows.shape[0]):
        for lane in range(rows.shape[1]):
            r, m = rows[t, lane], mask[t, lane]
            if not m.any():
                continue
            assert len(set(seg_of[r[m]])) == 1 and seg_of[r[m][0]] >= 0  # one manoeuvre
            start = segments[seg_of[r[m][0]], 0]
            assert fresh[t, lane] == (r[0] == start)
            assert (r[m] - start >= 10).all()  # no loss in the warm-up after a reset
            if t > 0 and not fresh[t, lane]:  # a continued chunk follows its predecessor
                assert r[0] == rows[t - 1, lane, -1] + 1
            seen[r[m]] += 1
    # every sample past the warm-up of its manoeuvre carries a loss exactly once
    expected = np.zeros(len(samples.x), dtype=int)
    for a, b in segments:
        expected[a + 10 : b] = 1
    np.testing.assert_array_equal(seen, expected)


def test_sequence_training_learns_and_scores_whole_manoeuvres(frames: list[pd.DataFrame]) -> None:
    spec = sample_sets.fit_spec(nets.paper_spec("rnn"), frames[:7])
    assert spec.is_sequence
    spec = dataclasses.replace(spec, chunk_len=50, warmup=10, dropout=0.0)
    train = sample_sets.build_samples(frames[:7], spec)
    val = sample_sets.build_samples(frames[7:], spec)
    config = dataclasses.replace(training.PAPER_LSTM, max_epochs=8, batch_size=100, lr=1e-3)
    torch.manual_seed(config.seed)
    untrained = training.evaluate_loss(nets.build_module(spec), train, sequence=True)
    # selected on the training manoeuvres: the test is whether it fits them
    result = training.train_network(spec, train, train, config, progress=False)
    assert result.best_val_loss < 0.5 * untrained
    # each forward step past the warm-up yields a target: 7 x (400 - 10) per epoch
    assert result.samples_seen == 8 * 7 * (400 - spec.warmup)
    # the validation loss is predict's error on the whole manoeuvres
    network = result.network
    errors = [
        network.predict_filtered(f)["beta_hat"].to_numpy() - f["beta"].to_numpy()
        for f in frames[7:]
    ]
    mse = np.mean(np.concatenate(errors) ** 2) / spec.y_std**2
    loss = training.evaluate_loss(network.module, val, sequence=True)
    assert loss == pytest.approx(mse, rel=1e-4)


def _random_frame(inputs, n: int, seed: int) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    return pd.DataFrame(rng.normal(size=(n, len(inputs))) * 3.0 + 0.5, columns=list(inputs))


@pytest.mark.parametrize(
    ("name", "mode"), [("ffnn_tyre", "window"), ("rnn_tyre", "sequence"), ("rnn", "window")]
)
def test_the_antisymmetric_network_is_odd_under_the_mirror(
    frames: list[pd.DataFrame], name: str, mode: str
) -> None:
    spec = dataclasses.replace(
        nets.paper_spec(name), antisymmetric=True, lstm_mode=mode, hidden=[16, 8]
    )
    # normalisation fitted without the mirror: the identity must not depend on it
    spec = dataclasses.replace(sample_sets.fit_spec(spec, frames[:7]), y_mean=0.013)
    torch.manual_seed(2)
    network = nets.TrainedNetwork(spec, nets.build_module(spec))
    x = _random_frame(spec.inputs, 60, seed=4)
    mirrored = pd.DataFrame(nets.mirror_raw(x.to_numpy(), spec.inputs), columns=x.columns)
    beta = network.predict_filtered(x)["beta_hat"].to_numpy()
    beta_mirror = network.predict_filtered(mirrored)["beta_hat"].to_numpy()
    # float32 precision of the standardised output: f(x) and f(Sx) are each rounded at ~1e-7
    # of their size (up to ~10 here) and the mirror's affine rounds in float32 too, so the
    # odd part holds to a few 1e-6; 1e-5 stays far below the plain network's 1e-3 below
    np.testing.assert_allclose(beta_mirror, -beta, rtol=0, atol=1e-5 * spec.y_std)
    assert np.abs(beta).min() > 0  # not trivially zero
    # the plain network is not odd, so the test could fail
    plain = nets.TrainedNetwork(
        dataclasses.replace(spec, antisymmetric=False), network.module.inner
    )
    b, bm = (plain.predict_filtered(f)["beta_hat"].to_numpy() for f in (x, mirrored))
    assert np.abs(b + bm).max() > 1e-3 * np.abs(b).max()


def test_the_mirror_swaps_wheels_and_negates_the_lateral_channels() -> None:
    inputs = nets.INPUT_SETS["I2"]
    perm, sign = nets.mirror_map(inputs)
    names = [inputs[p] for p in perm]
    assert names[inputs.index("fy_fl")] == "fy_fr" and names[inputs.index("fz_rr")] == "fz_rl"
    assert names[inputs.index("vx")] == "vx"
    odd = {c for c, s in zip(inputs, sign, strict=True) if s < 0}
    assert odd == {"ay", "yaw_rate", "delta", "fy_fl", "fy_fr", "fy_rl", "fy_rr"}
    x = np.random.default_rng(0).normal(size=(4, len(inputs)))
    np.testing.assert_array_equal(nets.mirror_raw(nets.mirror_raw(x, inputs), inputs), x)


def test_mirror_consistent_normalisation(frames: list[pd.DataFrame]) -> None:
    spec = dataclasses.replace(nets.paper_spec("ffnn_tyre"), antisymmetric=True)
    spec = sample_sets.fit_spec(spec, frames[:7])
    assert spec.y_mean == 0.0
    x = np.concatenate([nets.frame_inputs(f, spec.inputs) for f in frames[:7]])
    z, z_mirror = nets.normalise(x, spec), nets.normalise(nets.mirror_raw(x, spec.inputs), spec)
    # odd channels centred on 0.5, partners share a range: mirrored inputs stay in [0, 1]
    assert z_mirror.min() >= -1e-6 and z_mirror.max() <= 1 + 1e-6
    module = nets.build_module(spec)
    np.testing.assert_allclose(module.mirror(torch.from_numpy(z)), z_mirror, atol=1e-5)
    perm, sign = nets.mirror_map(spec.inputs)
    expected = np.where(sign < 0, 1.0 - z[:, perm], z[:, perm])
    np.testing.assert_allclose(z_mirror, expected, atol=1e-5)


def test_fast_dropout_keeps_one_minus_p_scaled_and_is_off_in_eval() -> None:
    layer = nets.FastDropout(0.3)
    x = torch.ones(200, 500)
    torch.manual_seed(0)
    out = layer.train()(x)
    kept = (out != 0).float().mean().item()
    assert kept == pytest.approx(0.7, abs=0.005)
    assert torch.allclose(out[out != 0], torch.tensor(1 / 0.7))
    torch.manual_seed(0)
    assert torch.equal(layer(x), out)  # seeded: deterministic
    assert torch.equal(layer.eval()(x), x)


@pytest.mark.parametrize(
    ("name", "mode"), [("ffnn", "window"), ("rnn_tyre", "sequence"), ("rnn", "window")]
)
def test_an_antisymmetric_network_exports_with_a_dynamic_batch(
    frames: list[pd.DataFrame], name: str, mode: str
) -> None:
    """torch.export with a symbolic batch (what MLflow's log_model does): the halves f(z) and
    f(Sz) are split at the input's own batch size, not at the example's (issue 14 found the
    export specialised to the example's 64 rows)."""
    spec = dataclasses.replace(
        nets.paper_spec(name), antisymmetric=True, lstm_mode=mode, hidden=[16, 8]
    )
    spec = dataclasses.replace(sample_sets.fit_spec(spec, frames[:7]), y_mean=0.013)
    torch.manual_seed(3)
    module = nets.build_module(spec).eval()
    shape = (spec.window if spec.kind == "lstm" else None, len(spec.inputs))
    example = torch.rand(64, *(s for s in shape if s is not None))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # nn.LSTM's flat weights notice
        exported = torch.export.export(
            module, (example,), dynamic_shapes=({0: torch.export.Dim("batch")},)
        ).module()
    for rows in (1, 7, 200):
        z = torch.rand(rows, *example.shape[1:])
        out, out_mirror = exported(z), exported(module.mirror(z))
        torch.testing.assert_close(out, module(z), rtol=1e-5, atol=1e-6)
        # odd in beta: o(Sz) + y_mean / y_std == -(o(z) + y_mean / y_std)
        torch.testing.assert_close(out_mirror + module.y_shift, -(out + module.y_shift))
        assert out.shape == (rows,) and float((out + module.y_shift).abs().min()) > 0


def test_sequence_validation_in_pieces_approximates_the_whole_manoeuvres(
    frames: list[pd.DataFrame],
) -> None:
    """The search's cheaper sequence validation (SampleSet.pieces): every row is written once,
    each manoeuvre's first piece exactly as the whole run, the others within the state's
    memory of `burn_in` rows."""
    spec = sample_sets.fit_spec(nets.paper_spec("rnn"), frames[:7])
    assert spec.is_sequence
    val = sample_sets.build_samples(frames[7:], spec)
    torch.manual_seed(1)
    module = nets.build_module(spec).eval()
    whole = training.sequence_outputs(module, val)
    pieces = val.pieces(length=90, burn_in=60)
    assert pieces.segments.shape[1] == 3 and len(pieces.segments) == 3 * 5  # 400 rows each
    cut = training.sequence_outputs(module, pieces)
    first, end = val.segments[0].tolist()
    torch.testing.assert_close(cut[first : first + 90], whole[first : first + 90])
    torch.testing.assert_close(cut[val.ends], whole[val.ends], rtol=0, atol=1e-3)
    assert training.evaluate_loss(module, pieces, sequence=True) == pytest.approx(
        training.evaluate_loss(module, val, sequence=True), rel=1e-3
    )
