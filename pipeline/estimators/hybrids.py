"""Hybrid sideslip estimators: a tuned UKF and a trained network, each informing the other.

The paper's closing remark: the networks make large maximum errors because their estimate
"is not validated by a vehicle model", while the filters are robust but biased near the limit.
Two ways to combine them, both built for every hybrid and chosen between on the validation set
(stages/hybrid.py):

``ukf_informed_network``
    A feed-forward network whose inputs are the measured channels plus the tuned UKF's beta,
    its standard deviation and its innovations (measurement minus the prior's prediction), all
    computed causally on the cleaned log by the UKF that was tuned on the training set. The
    network learns where the model is biased and by how much. Uncertainty: the network's
    calibrated MC dropout.
``network_informed_ukf``
    The UKF with the network's beta as a pseudo-measurement of h(x) = atan(vy / vx), whose
    noise is the network's own calibrated standard deviation times a tuned scale. The vehicle
    model keeps the estimate consistent with the measured ay and yaw rate; the network pulls it
    off the model's bias. Uncertainty: the filter's posterior covariance, recalibrated on the
    validation set (scale and floor, as the networks' MC dropout).

``hybrid`` uses the IMU channels and the ``ukf``; ``hybrid_tyre`` adds the wheel forces and uses
the ``ukf_tyre``. A trained hybrid is a folder ``models/hybrids/<name>/`` with ``hybrid.json``
(which candidate was chosen and why) and one sub-folder per candidate holding ``filter.json``
and ``network/``, so that either can be loaded.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pipeline.estimators.catalogue import NOT_APPLICABLE_FILE, NotApplicableError
from pipeline.estimators.filters import SideslipFilter, load_filter, save_filter
from pipeline.estimators.networks import (
    UKF_FEATURES_Y1,
    UKF_FEATURES_Y2,
    TrainedNetwork,
    load_network,
    save_network,
)
from pipeline.schema import DataError
from pipeline.signal import LowPass, lowpass_frame

HYBRID_FILE = "hybrid.json"
FILTER_FILE = "filter.json"
NETWORK_DIR = "network"
CALIBRATION_FILE = "std_calibration.json"
CANDIDATES = ("ukf_informed_network", "network_informed_ukf")

# feature column -> the filter output column it comes from
_FEATURE_SOURCE = {
    "ukf_beta": "beta_hat",
    "ukf_beta_std": "beta_std",
    "ukf_innov_ay": "innov_ay",
    "ukf_innov_yaw_rate": "innov_yaw_rate",
    "ukf_innov_fy_front": "innov_fy_front",
    "ukf_innov_fy_rear": "innov_fy_rear",
}


@dataclass(frozen=True)
class HybridVariant:
    """What a hybrid combines: the tuned filter and the data-driven networks it may use."""

    name: str
    filter_name: str
    networks: tuple[str, ...]  # candidates for the network-informed UKF's pseudo-measurement

    @property
    def tyre(self) -> bool:
        return self.filter_name.endswith("_tyre")

    @property
    def features(self) -> tuple[str, ...]:
        return UKF_FEATURES_Y2 if self.tyre else UKF_FEATURES_Y1


COMBINATIONS: dict[str, HybridVariant] = {
    "hybrid": HybridVariant("hybrid", "ukf", ("ffnn", "rnn")),
    "hybrid_tyre": HybridVariant("hybrid_tyre", "ukf_tyre", ("ffnn_tyre", "rnn_tyre")),
}


def hybrid_variant(name: str) -> HybridVariant:
    if name not in COMBINATIONS:
        raise ValueError(f"unknown hybrid '{name}'; known: {tuple(COMBINATIONS)}")
    return COMBINATIONS[name]


def ukf_features(ukf: SideslipFilter, frame: pd.DataFrame, source: str = "frame") -> pd.DataFrame:
    """The UKF's causal outputs a hybrid network reads, one row per sample of `frame`.

    A diverged filter leaves NaN, which the network must not see as data: that is an error
    naming the manoeuvre."""
    out = ukf.predict(frame)
    columns = UKF_FEATURES_Y2 if ukf.needs_tyre_forces else UKF_FEATURES_Y1
    features = pd.DataFrame(
        {c: out[_FEATURE_SOURCE[c]].to_numpy(dtype=float) for c in columns}, index=frame.index
    )
    bad = ~np.isfinite(features.to_numpy()).all(axis=1)
    if bad.any():
        first = int(np.argmax(bad))
        raise DataError(
            source, "ukf_beta", f"the {ukf.name} diverged at sample {first}: no hybrid features"
        )
    return features


def with_ukf_features(
    frame: pd.DataFrame,
    ukf: SideslipFilter,
    lowpass: LowPass | None = None,
    clean: pd.DataFrame | None = None,
    source: str = "frame",
) -> pd.DataFrame:
    """`frame` with the UKF feature columns added.

    The UKF runs on `clean` (the cleaned, unfiltered log; `frame` itself when None), as it
    runs in a car; the features are low-passed with `lowpass` when given, so that a training
    frame from the filter stage carries them exactly as `TrainedNetwork.predict` will see them
    (it low-passes every input it reads)."""
    features = ukf_features(ukf, frame if clean is None else clean, source)
    if lowpass is not None:
        features = lowpass_frame(features, lowpass, columns=list(features.columns))
    merged = frame.copy()
    for column in features.columns:
        merged[column] = features[column].to_numpy()
    return merged


class UKFInformedNetwork:
    """A network over the measured channels and a tuned UKF's causal outputs."""

    candidate = "ukf_informed_network"

    def __init__(self, name: str, ukf: SideslipFilter, network: TrainedNetwork) -> None:
        self.name = name
        self.ukf = ukf
        self.network = network
        self.needs_tyre_forces = network.needs_tyre_forces or ukf.needs_tyre_forces

    def predict(self, frame: pd.DataFrame, source: str = "frame") -> pd.DataFrame:
        """beta_hat and beta_std (the network's calibrated MC dropout), plus the UKF's beta."""
        merged = with_ukf_features(frame, self.ukf, source=source)
        out = self.network.predict(merged, source)
        out["ukf_beta"] = merged["ukf_beta"].to_numpy()
        return out


class NetworkInformedFilter:
    """A tuned UKF that fuses a network's beta as a pseudo-measurement.

    Tuned for accuracy, the pseudo-noise scale is a weight rather than a noise (it settles
    well below 1: the filter follows the network more than the network's std says it
    should), so the fused covariance understates the error by orders of magnitude. The
    stated std is therefore recalibrated like the networks': beta_std = sqrt(scale^2 P_beta +
    floor^2), scale and floor fitted by Gaussian NLL on the validation residuals
    (`std_calibration`; None: the raw covariance)."""

    candidate = "network_informed_ukf"

    def __init__(
        self,
        name: str,
        ukf: SideslipFilter,
        network: TrainedNetwork,
        std_calibration: dict[str, float] | None = None,
    ) -> None:
        self.name = name
        self.ukf = ukf
        self.network = network
        self.std_calibration = dict(std_calibration) if std_calibration else None
        self.needs_tyre_forces = network.needs_tyre_forces or ukf.needs_tyre_forces

    def with_std_calibration(self, residual: np.ndarray, std: np.ndarray) -> NetworkInformedFilter:
        """A copy whose std is calibrated on these residuals (rad) and raw filter stds."""
        from pipeline.estimators.uncertainty import fit_calibration

        residual, std = np.asarray(residual, dtype=float), np.asarray(std, dtype=float)
        ok = np.isfinite(residual) & np.isfinite(std)  # a diverged stretch is not evidence
        scale, floor, nll = fit_calibration(residual[ok], std[ok] ** 2)
        calibration = {"scale": scale, "floor": floor, "nll": nll, "n_samples": int(ok.sum())}
        return NetworkInformedFilter(self.name, self.ukf, self.network, calibration)

    def fused(self, frame: pd.DataFrame, source: str = "frame") -> pd.DataFrame:
        """The fused filter's output with its raw covariance std."""
        pseudo = self.pseudo_measurement(frame, source)
        out = self.ukf.predict(
            frame,
            beta_pseudo=pseudo["beta_hat"].to_numpy(dtype=float),
            beta_pseudo_std=pseudo["beta_std"].to_numpy(dtype=float),
        )
        out["network_beta"] = pseudo["beta_hat"].to_numpy()
        out["network_beta_std"] = pseudo["beta_std"].to_numpy()
        out["filter_beta_std"] = out["beta_std"].to_numpy()
        return out

    def pseudo_measurement(self, frame: pd.DataFrame, source: str = "frame") -> pd.DataFrame:
        out = self.network.predict(frame, source)
        std = out["beta_std"].to_numpy(dtype=float)
        if not np.isfinite(std).any():
            raise ValueError(
                f"network '{self.network.name}' has no uncertainty: a pseudo-measurement needs "
                "one (calibrate it: pipeline.estimators.uncertainty)"
            )
        return out

    def predict(self, frame: pd.DataFrame, source: str = "frame") -> pd.DataFrame:
        """beta_hat from the fused filter and beta_std (calibrated when a calibration is
        stored), plus the network's beta and std and the filter's raw std."""
        out = self.fused(frame, source)
        if self.std_calibration is not None:
            scale, floor = self.std_calibration["scale"], self.std_calibration["floor"]
            raw = out["filter_beta_std"].to_numpy()
            out["beta_std"] = np.sqrt(scale**2 * raw**2 + floor**2)
        return out


Hybrid = UKFInformedNetwork | NetworkInformedFilter
_CLASSES: dict[str, type] = {
    "ukf_informed_network": UKFInformedNetwork,
    "network_informed_ukf": NetworkInformedFilter,
}


def save_candidate(estimator: Hybrid, folder: str | Path) -> Path:
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    save_filter(estimator.ukf.config, folder / FILTER_FILE, estimator.ukf.extras)
    save_network(estimator.network, folder / NETWORK_DIR)
    calibration = getattr(estimator, "std_calibration", None)
    if calibration is not None:
        (folder / CALIBRATION_FILE).write_text(json.dumps(calibration, indent=2) + "\n")
    return folder


def load_candidate(name: str, candidate: str, folder: str | Path) -> Hybrid:
    if candidate not in _CLASSES:
        raise ValueError(f"unknown hybrid candidate '{candidate}'; known: {CANDIDATES}")
    folder = Path(folder)
    ukf = load_filter(folder / FILTER_FILE)
    network = load_network(folder / NETWORK_DIR)
    if candidate == "network_informed_ukf" and (folder / CALIBRATION_FILE).exists():
        calibration = json.loads((folder / CALIBRATION_FILE).read_text())
        return NetworkInformedFilter(name, ukf, network, calibration)
    return _CLASSES[candidate](name, ukf, network)


def save_hybrid(
    name: str,
    candidates: dict[str, Hybrid],
    choice: str,
    path: str | Path,
    selection: dict[str, Any],
) -> Path:
    """models/hybrids/<name>/: every candidate, and hybrid.json naming the chosen one."""
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    if choice not in candidates:
        raise ValueError(f"chosen candidate '{choice}' is not among {tuple(candidates)}")
    for candidate, estimator in candidates.items():
        save_candidate(estimator, path / candidate)
    blob = {"estimator": name, "choice": choice, "candidates": list(candidates), **selection}
    (path / HYBRID_FILE).write_text(json.dumps(blob, indent=2, default=float) + "\n")
    return path


def load_hybrid(path: str | Path, candidate: str | None = None) -> Hybrid:
    """The chosen (or the named) candidate of a trained hybrid (the registry's entry point)."""
    path = Path(path)
    spec_path = path / HYBRID_FILE
    marker = path / NOT_APPLICABLE_FILE
    if marker.exists() and not spec_path.exists():
        reason = json.loads(marker.read_text()).get("not_applicable")
        raise NotApplicableError(f"{path}: this hybrid was not built: {reason}")
    if not spec_path.exists():
        raise FileNotFoundError(f"{spec_path}: not a trained hybrid folder")
    blob = json.loads(spec_path.read_text())
    candidate = candidate or blob["choice"]
    if candidate not in blob["candidates"]:
        raise ValueError(f"{path}: no candidate '{candidate}' (has {blob['candidates']})")
    return load_candidate(blob["estimator"], candidate, path / candidate)


def selection_score(kpis: dict[str, float], names: Sequence[str]) -> float:
    """The geometric mean of the four validation KPIs: scale-free, so the maximum errors
    (three times the RMSEs) do not decide alone; NaN KPIs (no non-linear samples) are left
    out."""
    values = [kpis[k] for k in names if math.isfinite(kpis.get(k, math.nan))]
    if not values:
        return math.nan
    return float(math.exp(sum(math.log(max(v, 1e-12)) for v in values) / len(values)))


__all__ = [
    "CANDIDATES",
    "COMBINATIONS",
    "HybridVariant",
    "NetworkInformedFilter",
    "UKFInformedNetwork",
    "hybrid_variant",
    "load_candidate",
    "load_hybrid",
    "save_hybrid",
    "selection_score",
    "ukf_features",
    "with_ukf_features",
]
