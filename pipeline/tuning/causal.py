"""The deployable protocol: the estimators as they would run in a car.

The paper low-passes the networks' inputs with a zero-phase (forward-backward) filter, which
reads the future; a car can only filter causally, which delays the signal by the FIR's group
delay. The filters read the cleaned log and are causal already. The networks are retrained
here with the champion configuration their search chose (not a new search: the question is
what the protocol costs, not which architecture suits it) on inputs low-passed causally, and
their MC-dropout std recalibrated on val the same way. A hybrid keeps its chosen candidate
and its tuned UKF: the UKF-informed network is retrained like the networks on causally
low-passed inputs and UKF features; the network-informed UKF takes the causal network of its
pseudo-measurement, with the fusion noise and std calibration it was tuned with on the
zero-phase network (not re-tuned: stated in its report).

Library code: no params.yaml, no MLflow; stages/causal.py wires it.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import pandas as pd

from pipeline.estimators.hybrids import (
    NetworkInformedFilter,
    UKFInformedNetwork,
    with_ukf_features,
)
from pipeline.estimators.networks import TrainedNetwork, configure_torch, save_network
from pipeline.estimators.uncertainty import calibrate_uncertainty
from pipeline.signal import LowPass, lowpass_frame
from pipeline.tuning.search import (
    SEEDS_DIR,
    VALIDATION_KPIS,
    WALL_CLOCK_CAPPED,
    SearchSettings,
    SeedRun,
    prepare_samples,
    train_champion,
    wall_clock_caps,
)

log = logging.getLogger(__name__)


def causal_lowpass(lowpass: LowPass) -> LowPass:
    """The same FIR run forward only: what a car can compute."""
    return replace(lowpass, mode="causal")


@dataclass
class CausalNetwork:
    """A champion configuration retrained on causally low-passed inputs."""

    name: str
    params: dict[str, Any]
    network: TrainedNetwork
    seeds: list[SeedRun]
    shipped: int
    seconds: float

    def save(self, folder: str | Path) -> Path:
        """The shipped network at `folder`, every seed's under seeds/<index>/ (uncalibrated,
        as the search stage keeps them: evaluate resamples them in its intervals)."""
        folder = Path(folder)
        save_network(self.network, folder)
        for run in self.seeds:
            save_network(run.network, folder / SEEDS_DIR / str(run.index))
        return folder

    def report(self) -> dict[str, Any]:
        calibration = self.network.spec.uncertainty
        lowpass = LowPass.from_dict(self.network.spec.lowpass)
        return {
            "estimator": self.name,
            "protocol": "causal",
            "lowpass": lowpass.to_dict(),
            "group_delay_s": lowpass.group_delay_s,
            "champion_params": self.params,
            "seeds": [run.summary() for run in self.seeds],
            "shipped": self.shipped,
            "val_kpis_deg": self.network.spec.training.get(VALIDATION_KPIS),
            "uncertainty": calibration,
            "seconds": self.seconds,
        }

    def metrics(self) -> dict[str, float]:
        kpis = self.network.spec.training.get(VALIDATION_KPIS) or {}
        return {
            **{f"val_{k}": float(v) for k, v in kpis.items() if v == v},
            "val_coverage": self.network.spec.uncertainty["fit_interval"]["coverage"],
            "seconds": self.seconds,
        }


def causal_frames(frames: Sequence[pd.DataFrame], lowpass: LowPass) -> list[pd.DataFrame]:
    """Cleaned frames with the networks' inputs low-passed by `lowpass`, as the filter stage
    low-passes them (beta never)."""
    return [lowpass_frame(f, lowpass) for f in frames]


def ukf_informed_frames(
    clean: Sequence[pd.DataFrame],
    hybrid: UKFInformedNetwork,
    lowpass: LowPass,
    sources: Sequence[str],
) -> list[pd.DataFrame]:
    """The UKF-informed network's training frames: the low-passed inputs and the hybrid's UKF
    features (the UKF run on the cleaned log, as in a car, its outputs low-passed too), as
    the hybrid stage builds them."""
    return [
        with_ukf_features(lowpass_frame(f, lowpass), hybrid.ukf, lowpass, clean=f, source=s)
        for f, s in zip(clean, sources, strict=True)
    ]


def retrain_causal(
    name: str,
    params: Mapping[str, Any],
    train: Sequence[pd.DataFrame],
    val: Sequence[pd.DataFrame],
    lowpass: LowPass,
    settings: SearchSettings,
    seed: int,
    seeds: int,
    ay_nl: float,
    progress: bool = True,
) -> CausalNetwork:
    """Network `name`'s champion configuration `params` (its search's best trial) trained
    `seeds` times to convergence on `train` frames low-passed causally with `lowpass`
    (causal_frames, ukf_informed_frames), the best on val shipped and its std calibrated on
    `val`: the search stage's recipe after its search, with the causal filter."""
    if lowpass.mode != "causal":
        raise ValueError(f"{name}: the causal protocol needs a causal low-pass, got {lowpass.mode}")
    start = time.perf_counter()
    configure_torch()  # the process's threads: a stage sets them from params.yaml `threads`
    device = settings.torch_device()
    budget = replace(settings.budget_for(name), seeds=seeds)
    space = settings.space_for(name)
    samples = prepare_samples(name, train, val, lowpass, budget, space, device)
    runs = train_champion(dict(params), samples, val, budget, seed, ay_nl, device, progress)
    shipped = min(runs, key=lambda run: (run.val_loss, run.index))
    network = calibrate_uncertainty(
        shipped.network,
        val,
        prefiltered=True,
        passes=settings.uncertainty.passes(shipped.network.spec.kind),
        seed=int(settings.uncertainty.seed),
        stride=int(settings.uncertainty.stride),
        fitted_on="validation",
    )
    caps = wall_clock_caps(False, budget, runs)
    for cap in caps:
        log.warning("%s (causal): %s: not reproducible on another machine", name, cap)
    network.spec.training = {
        **network.spec.training,
        VALIDATION_KPIS: shipped.val_kpis,
        WALL_CLOCK_CAPPED: caps,
    }
    seconds = time.perf_counter() - start
    log.info(
        "%s (causal): val rmse %.3f deg with seed %d, %.0f s",
        name,
        shipped.val_kpis["rmse"],
        shipped.seed,
        seconds,
    )
    return CausalNetwork(name, dict(params), network, runs, shipped.index, seconds)


def causal_hybrid(
    hybrid: UKFInformedNetwork | NetworkInformedFilter,
    network: TrainedNetwork,
) -> UKFInformedNetwork | NetworkInformedFilter:
    """The chosen hybrid candidate with its network replaced by the causal one."""
    if isinstance(hybrid, UKFInformedNetwork):
        return UKFInformedNetwork(hybrid.name, hybrid.ukf, network)
    return NetworkInformedFilter(hybrid.name, hybrid.ukf, network, hybrid.std_calibration)
