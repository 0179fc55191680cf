"""Causal, one-sample-at-a-time forms of every estimator, as they would run in a car at 100 Hz.

A filter steps with `filters.FilterStep`, a network with `networks.NetworkStep`; a hybrid
(pipeline.estimators.hybrids) with `HybridStep`, both chained in the order its candidate
chains them. `stepper_for` gives any trained estimator's stepper and `predict_causal` runs one
over a whole manoeuvre, sample by sample: the output of `predict`, computed causally. It equals
`predict` where every part of the estimator is causal (the filters always; a network or a
hybrid whose network low-passes causally), within float32 rounding (tests/test_steppers.py).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pandas as pd

from pipeline.estimators.filters import FilterStep
from pipeline.estimators.networks import UKF_FEATURES_Y2, NetworkStep
from pipeline.schema import axle_lateral_forces

FILTER_INPUTS = ("delta", "vx", "ay", "yaw_rate")
# a hybrid network's UKF feature -> the key of FilterStep's outputs it is
_UKF_FEATURE_KEYS = {
    "ukf_beta": "beta",
    "ukf_beta_std": "beta_std",
    **{f"ukf_{k}": k for k in ("innov_ay", "innov_yaw_rate", "innov_fy_front", "innov_fy_rear")},
}


class HybridStep:
    """The causal form of a hybrid: the UKF's step and the network's step (with its MC-dropout
    std). The UKF-informed network feeds the UKF's beta, std and innovations of this sample to
    the network; the network-informed UKF fuses the network's beta and std of this sample as
    its pseudo-measurement, and recalibrates its std as the batch `predict` does."""

    def __init__(self, hybrid: Any) -> None:
        self.filter = hybrid.ukf.stepper()
        self.network = NetworkStep(hybrid.network)
        self.informed = hybrid.candidate == "ukf_informed_network"
        self.calibration = getattr(hybrid, "std_calibration", None)
        inputs = hybrid.network.spec.inputs
        # the network's inputs in spec order: the measured channels, then (UKF-informed) the
        # UKF's features of this sample
        self.measured = [c for c in inputs if c not in UKF_FEATURES_Y2]
        self.features = [c for c in inputs if c in UKF_FEATURES_Y2]
        self._measured_at = np.array([inputs.index(c) for c in self.measured], dtype=int)
        self._features_at = np.array([inputs.index(c) for c in self.features], dtype=int)
        self._x = np.empty(len(inputs))

    def reset(self) -> None:
        self.filter.reset()
        self.network.reset()

    def step(
        self,
        delta: float,
        vx: float,
        ay: float,
        yaw_rate: float,
        fy_front: float,
        fy_rear: float,
        measured: np.ndarray,
    ) -> tuple[float, float]:
        """One sample: the filter's inputs and the network's measured inputs (in the order of
        `self.measured`) -> (beta_hat, beta_std) [rad]."""
        if self.informed:
            beta, std = self.filter.step(delta, vx, ay, yaw_rate, fy_front, fy_rear)
            values = {"beta": beta, "beta_std": std, **self.filter.innovations}
            x = self._x.copy()
            x[self._measured_at] = measured
            x[self._features_at] = [values[_UKF_FEATURE_KEYS[c]] for c in self.features]
            return self.network.step_with_std(x)
        beta_net, std_net = self.network.step_with_std(measured)
        beta, std = self.filter.step(
            delta,
            vx,
            ay,
            yaw_rate,
            fy_front,
            fy_rear,
            beta_pseudo=beta_net,
            beta_pseudo_std=std_net,
        )
        if self.calibration is not None:
            # as hybrids.NetworkInformedFilter.predict recalibrates the fused covariance's std
            scale, floor = self.calibration["scale"], self.calibration["floor"]
            std = math.sqrt(scale**2 * std**2 + floor**2)
        return beta, std


def stepper_for(estimator: Any) -> FilterStep | NetworkStep | HybridStep:
    """A fresh causal stepper of a trained estimator (registry.load_estimator's objects)."""
    if hasattr(estimator, "candidate"):
        return HybridStep(estimator)
    if hasattr(estimator, "stepper"):
        return estimator.stepper()
    return NetworkStep(estimator)


def predict_causal(estimator: Any, frame: pd.DataFrame) -> pd.DataFrame:
    """beta_hat and beta_std [rad] of `estimator` on a cleaned, unfiltered manoeuvre, one
    sample at a time (the batch `predict`'s main columns, computed causally)."""
    n = len(frame)
    stepper = stepper_for(estimator)
    out = np.empty((n, 2))
    if isinstance(stepper, NetworkStep):
        x = frame.loc[:, list(estimator.spec.inputs)].to_numpy(dtype=float)
        for k in range(n):
            out[k] = stepper.step_with_std(x[k])
        return pd.DataFrame(out, columns=["beta_hat", "beta_std"], index=frame.index)
    columns = [frame[c].to_numpy(dtype=float) for c in FILTER_INPUTS]
    if estimator.needs_tyre_forces:
        columns += list(axle_lateral_forces(frame))
    else:
        columns += [np.zeros(n), np.zeros(n)]
    if isinstance(stepper, HybridStep):
        measured = frame.loc[:, stepper.measured].to_numpy(dtype=float)
        for k in range(n):
            out[k] = stepper.step(*(c[k] for c in columns), measured[k])
    else:
        for k in range(n):
            out[k] = stepper.step(*(c[k] for c in columns))
    return pd.DataFrame(out, columns=["beta_hat", "beta_std"], index=frame.index)
