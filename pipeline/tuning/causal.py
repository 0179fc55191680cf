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

Library code: no params.yaml, no MLflow; stages/causal.py wires it (build_causal, then
CausalBuild.save).
"""

from __future__ import annotations

import logging
import shutil
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import pandas as pd

from pipeline.estimators.hybrids import (
    NetworkInformedFilter,
    UKFInformedNetwork,
    save_hybrid,
    with_ukf_features,
)
from pipeline.estimators.networks import TrainedNetwork, configure_torch, save_network
from pipeline.estimators.uncertainty import calibrate_uncertainty
from pipeline.reproducibility import split_wall_clock
from pipeline.schema import Manoeuvre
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


@dataclass(frozen=True)
class CausalSettings:
    """params.yaml `causal:`."""

    # seeds of each champion configuration retrained; None: as many as its search trained
    seeds: int | None

    def seeds_for(self, search: SearchSettings, name: str) -> int:
        """The seeds estimator `name` is retrained with."""
        return int(self.seeds or search.budget_for(name).seeds)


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


def champion_params(report: Mapping[str, Any], hybrid: bool) -> dict[str, Any]:
    """The champion configuration to retrain: a search report's best trial, or the one of a
    hybrid report's UKF-informed network."""
    return dict(report["ukf_informed_network"]["params"] if hybrid else report["best"]["params"])


@dataclass
class CausalBuild:
    """One estimator rebuilt for the causal protocol: what the causal stage saves, reports and
    logs. `retrained` is None for a network-informed UKF, which only swaps its network."""

    name: str
    estimator: TrainedNetwork | UKFInformedNetwork | NetworkInformedFilter
    report: dict[str, Any]
    metrics: dict[str, float]
    retrained: CausalNetwork | None

    @property
    def hybrid(self) -> bool:
        return not isinstance(self.estimator, TrainedNetwork)

    def save(self, folder: str | Path) -> Path:
        """The causal estimator at `folder`, replacing what a former run left there. A hybrid's
        selection is saved without its wall-clock figures: the folder is DVC-tracked."""
        folder = Path(folder)
        if folder.exists():
            shutil.rmtree(folder)
        if self.hybrid:
            selection, _ = split_wall_clock(self.report)
            candidate = self.estimator.candidate
            save_hybrid(self.name, {candidate: self.estimator}, candidate, folder, selection)
        else:
            self.retrained.save(folder)
        return folder


def build_causal(
    name: str,
    zero_phase: TrainedNetwork | UKFInformedNetwork | NetworkInformedFilter,
    clean_train: Sequence[Manoeuvre],
    clean_val: Sequence[Manoeuvre],
    lowpass: LowPass,
    settings: SearchSettings,
    seed: int,
    seeds: int,
    ay_nl: float,
    champion: Mapping[str, Any] | None = None,
    pseudo_network: TrainedNetwork | None = None,
) -> CausalBuild:
    """Estimator `name` (its zero-phase build `zero_phase`) for the causal protocol, `lowpass`
    causal: a network or a UKF-informed network retrains its `champion` configuration
    (champion_params) with `seeds` seeds on the cleaned train and val manoeuvres
    (retrain_causal); a network-informed UKF takes `pseudo_network`, the causal network of its
    pseudo-measurement, and keeps its tuned fusion (stated in its report)."""
    if isinstance(zero_phase, NetworkInformedFilter):
        if pseudo_network is None:
            raise ValueError(f"{name}: a network-informed UKF needs its causal pseudo network")
        report = {
            "estimator": name,
            "protocol": "causal",
            "candidate": zero_phase.candidate,
            "pseudo_network": zero_phase.network.spec.name,
            "fusion": "the zero-phase hybrid's tuned noise and std calibration (not re-tuned)",
        }
        return CausalBuild(name, causal_hybrid(zero_phase, pseudo_network), report, {}, None)
    if champion is None:
        raise ValueError(f"{name}: retraining needs the champion configuration of its search")
    subsets = (clean_train, clean_val)
    if isinstance(zero_phase, UKFInformedNetwork):
        train, val = (
            ukf_informed_frames(
                [m.data for m in ms], zero_phase, lowpass, [m.manoeuvre_id for m in ms]
            )
            for ms in subsets
        )
    else:
        train, val = (causal_frames([m.data for m in ms], lowpass) for ms in subsets)
    retrained = retrain_causal(name, champion, train, val, lowpass, settings, seed, seeds, ay_nl)
    estimator = (
        retrained.network
        if isinstance(zero_phase, TrainedNetwork)
        else causal_hybrid(zero_phase, retrained.network)
    )
    return CausalBuild(name, estimator, retrained.report(), retrained.metrics(), retrained)
