"""The causal steppers equal the batch `predict` of every estimator family where it is causal.

Tolerance: 1e-8 rad (6e-7 deg) on beta_hat and beta_std. The networks run in float32 and the
step's FIR is a dot product where the batch's is scipy's lfilter, so the two differ by rounding
(measured: at most 1.4e-9 rad); the filters' step is the batch kernel's, bit for bit.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd
import pytest
import torch

from pipeline.estimators.filter_config import FilterConfig
from pipeline.estimators.filters import SideslipFilter
from pipeline.estimators.hybrids import NetworkInformedFilter, UKFInformedNetwork, with_ukf_features
from pipeline.estimators.networks import (
    NetworkStep,
    TrainedNetwork,
    build_module,
    fit_normalisation,
    paper_spec,
)
from pipeline.estimators.steppers import HybridStep, predict_causal, stepper_for
from pipeline.signal import LowPass
from pipeline.vehicle import Vehicle, synthetic_frame

TOLERANCE = 1e-8  # rad
TRUTH = Vehicle(c_front=1.05e5, c_rear=1.45e5, mu=0.8)
CAUSAL = LowPass(mode="causal")


@pytest.fixture(scope="module")
def frames() -> list[pd.DataFrame]:
    return [synthetic_frame(TRUTH, seed=i, duration_s=2.0, delta_amplitude=0.05) for i in range(3)]


def network(name: str, frames, seed: int, lowpass: LowPass = CAUSAL, **changes) -> TrainedNetwork:
    """An untrained network of the paper's architecture with a calibrated MC-dropout std."""
    torch.manual_seed(seed)
    spec = dataclasses.replace(paper_spec(name, lowpass), **changes)
    spec.x_min, spec.x_max, spec.y_mean, spec.y_std = fit_normalisation(frames, spec.inputs)
    spec.uncertainty = {"scale": 1.3, "floor": 1e-3, "passes": 6, "seed": 5, "stride": 1}
    return TrainedNetwork(spec, build_module(spec))


def assert_steps_equal_batch(estimator, frame: pd.DataFrame) -> None:
    batch = estimator.predict(frame)
    causal = predict_causal(estimator, frame)
    for column in ("beta_hat", "beta_std"):
        np.testing.assert_allclose(causal[column], batch[column], rtol=0, atol=TOLERANCE)
    assert np.isfinite(causal.to_numpy()).all()


@pytest.mark.parametrize("name", ["ffnn", "ffnn_tyre", "rnn", "rnn_tyre"])
def test_network_step_equals_predict(frames, name: str) -> None:
    trained = network(name, frames, seed=1)
    assert isinstance(stepper_for(trained), NetworkStep)
    assert_steps_equal_batch(trained, frames[0])


@pytest.mark.parametrize(
    ("name", "changes"),
    [
        ("rnn", {"lstm_mode": "window"}),
        ("rnn_tyre", {"antisymmetric": True}),
        ("rnn", {"lstm_activation": "sigmoid", "antisymmetric": True}),
    ],
)
def test_lstm_steps_equal_predict_in_every_mode(frames, name: str, changes: dict) -> None:
    """The sequence LSTM's step is a float64 numpy cell carrying (h, c), predict torch's
    float32 nn.LSTM over the manoeuvre: the same function (and the same thinned networks)."""
    trained = network(name, frames, seed=7, **changes)
    assert trained.spec.is_sequence == (changes.get("lstm_mode") != "window")
    # 1 s: the window mode reruns its window per sample, in torch
    assert_steps_equal_batch(trained, frames[1].iloc[:100])


def test_hybrid_steps_equal_predict(frames) -> None:
    ukf = SideslipFilter(FilterConfig("ukf_tyre", vehicle=TRUTH))
    merged = [with_ukf_features(f, ukf) for f in frames]
    informed = UKFInformedNetwork("hybrid_tyre", ukf, network("hybrid_tyre", merged, seed=2))
    calibration = {"scale": 2.0, "floor": 1e-3}
    fused = NetworkInformedFilter("hybrid_tyre", ukf, network("ffnn_tyre", frames, 3), calibration)
    for hybrid in (informed, fused):
        assert isinstance(stepper_for(hybrid), HybridStep)
        assert_steps_equal_batch(hybrid, frames[1])


@pytest.mark.parametrize("name", ["ekf", "ukf_tyre"])
def test_filter_steps_equal_predict(frames, name: str) -> None:
    assert_steps_equal_batch(SideslipFilter(FilterConfig(name, vehicle=TRUTH)), frames[2])


def test_a_zero_phase_network_steps_with_its_fir_forward(frames) -> None:
    """A car cannot run a zero-phase filter: the step runs the same FIR forward, i.e. it is
    the network's causal form, not its batch prediction."""
    zero_phase = network("ffnn", frames, seed=4, lowpass=LowPass(mode="zero_phase"))
    causal = network("ffnn", frames, seed=4)
    steps = predict_causal(zero_phase, frames[0])
    np.testing.assert_allclose(steps, causal.predict(frames[0]), rtol=0, atol=TOLERANCE)
    assert np.abs(steps["beta_hat"] - zero_phase.predict(frames[0])["beta_hat"]).max() > 1e-6
