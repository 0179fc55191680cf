"""The search stage's whole recipe (search_network: the study, the champion's seeds, the
shipped seed's MC-dropout calibration) and what it returns (NetworkSearch: the shipped
network, its metrics and report, saved with every seed's network); model_example, the
shipped module's input example for a model registry."""

from __future__ import annotations

import logging
import shutil
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch

from pipeline.estimators.networks import (
    TrainedNetwork,
    configure_torch,
    frame_inputs,
    n_parameters,
    normalise,
    padded_windows,
    save_network,
)
from pipeline.estimators.uncertainty import calibrate_uncertainty
from pipeline.metrics import SEEDS_DIR, seed_spread
from pipeline.signal import LowPass
from pipeline.tuning.search.artifacts import make_artifact_store
from pipeline.tuning.search.champion import (
    VALIDATION_KPIS,
    WALL_CLOCK_CAPPED,
    SeedRun,
    train_champion,
    wall_clock_caps,
)
from pipeline.tuning.search.run import run_search
from pipeline.tuning.search.samples import prepare_samples
from pipeline.tuning.search.settings import SearchBudget, SearchSettings
from pipeline.tuning.search.study import SearchResult
from pipeline.tuning.storage import make_storage, storage_kind
from pipeline.tuning.storage import study_name as make_study_name
from pipeline.tuning.trials import TrialTracker

log = logging.getLogger(__name__)


def model_example(
    network: TrainedNetwork, frame: pd.DataFrame, n: int = 64
) -> tuple[np.ndarray, np.ndarray]:
    """An input example of the bare module (normalised inputs, windows for an LSTM) from the
    first `n` samples of a low-passed frame, and the module's output on it (standardised
    beta): what a model registry needs for a signature."""
    x = normalise(frame_inputs(frame.iloc[:n], network.spec.inputs), network.spec)
    example = padded_windows(torch.from_numpy(x), network.spec.window).numpy()
    if network.spec.kind == "ffnn":
        example = example[:, 0]
    with torch.no_grad():
        output = network.module(torch.from_numpy(example)).numpy()
    return example, output


@dataclass
class NetworkSearch:
    """A searched network: the study, the champion trained with several seeds, the shipped
    one (the best on the validation loss) with its MC-dropout calibration and its validation
    KPIs (also in its spec.training, under VALIDATION_KPIS)."""

    name: str
    settings: SearchSettings
    budget: SearchBudget
    study: SearchResult
    network: TrainedNetwork
    val_kpis: dict[str, float]
    calibration_s: float
    device: torch.device
    threads: int
    n_train: int
    n_val: int
    seconds: float
    seeds: list[SeedRun] = field(default_factory=list)
    shipped: int = 0  # the index of the shipped seed
    champion_s: float = 0.0

    def save(self, folder: str | Path) -> Path:
        """The network folder (the shipped seed's weights, the calibrated spec) with every
        seed's network under seeds/<index>/ (uncalibrated: evaluate reads their KPIs only),
        replacing any."""
        folder = Path(folder)
        if folder.exists():
            shutil.rmtree(folder)
        save_network(self.network, folder)
        for run in self.seeds:
            save_network(run.network, folder / SEEDS_DIR / str(run.index))
        return folder

    def seed_spread(self) -> dict[str, dict[str, float]]:
        return seed_spread([run.val_kpis for run in self.seeds])

    def wall_clock_capped(self) -> list[str]:
        """What a wall-clock safety cap stopped (empty: the counts alone decided, so the
        same commit and params give the same network on any machine)."""
        return wall_clock_caps(self.study.timed_out, self.budget, self.seeds)

    def metrics(self) -> dict[str, float]:
        calibration = self.network.spec.uncertainty
        counts = self.study.counts()
        seeds: dict[str, float] = {}
        for run in self.seeds:
            seeds[f"seed{run.index}_val_loss"] = run.val_loss
            seeds |= {
                f"seed{run.index}_val_{k}": v for k, v in run.val_kpis.items() if np.isfinite(v)
            }
        for kpi_name, stats in self.seed_spread().items():
            for stat in ("median", "spread"):
                if np.isfinite(stats[stat]):
                    seeds[f"seeds_val_{kpi_name}_{stat}"] = stats[stat]
        return {
            **{f"val_{k}": v for k, v in self.val_kpis.items() if np.isfinite(v)},
            "best_val_loss": self.study.best_value,
            "best_trial": self.study.best_number,
            **counts,
            "timed_out": float(self.study.timed_out),
            "search_seconds": self.seconds,
            "trials_seconds": self.study.seconds,
            "champion_seconds": self.champion_s,
            "shipped_seed": self.shipped,
            **seeds,
            "uncertainty_scale": calibration["scale"],
            "uncertainty_floor_deg": float(np.degrees(calibration["floor"])),
            "val_coverage": calibration["fit_interval"]["coverage"],
            "val_mean_width_deg": calibration["fit_interval"]["mean_width_deg"],
            "val_anees": calibration["fit_interval"]["anees"],
            "uncertainty_seconds": self.calibration_s,
        }

    def report(self) -> dict[str, Any]:
        return {
            "estimator": self.name,
            "budget_name": self.settings.budget,
            "study": self.study.study_name,
            "storage": storage_kind(self.settings.storage),
            "artifacts": self.settings.artifacts or "file system (the study folder)",
            "device": str(self.device),
            "threads": self.threads,
            "budget": asdict(self.budget),
            **self.study.counts(),
            "timed_out": self.study.timed_out,
            WALL_CLOCK_CAPPED: self.wall_clock_capped(),
            "trials_s": self.study.seconds,
            "best": {
                "trial": self.study.best_number,
                "val_loss": self.study.best_value,
                "params": self.study.best_params,
                "n_parameters": n_parameters(self.network.module),
                "model_artifacts": self.study.best_artifacts,
            },
            "champion": {
                "seeds": [run.summary() for run in self.seeds],
                "shipped": self.shipped,
                "selected_by": "lowest validation loss",
                "val_kpis_deg": self.seed_spread(),
                "seconds": self.champion_s,
            },
            "val_kpis_deg": self.val_kpis,
            "uncertainty": {**self.network.spec.uncertainty, "seconds": self.calibration_s},
            "n_train_manoeuvres": self.n_train,
            "n_val_manoeuvres": self.n_val,
            "resumed_trials": self.study.resumed_trials,
            "seconds": self.seconds,
            "trials": self.study.trials,
        }


def search_network(
    name: str,
    train: Sequence[pd.DataFrame],
    val: Sequence[pd.DataFrame],
    lowpass: LowPass,
    settings: SearchSettings,
    seed: int,
    study_dir: str | Path,
    ay_nl: float,
    tracker: TrialTracker | None = None,
    worker: bool = False,
    progress: bool = True,
) -> NetworkSearch | None:
    """Search network `name` on low-passed `train` frames, select on `val`; then train the
    best trial's configuration to convergence with the budget's seeds, ship the best of them
    on the validation loss, and calibrate its MC-dropout uncertainty on `val`. The seeds'
    validation KPIs (which the hybrids choose a network by) count |ay| >= `ay_nl` as non-linear.

    The study lives in `settings.storage`, or (None) in `study_dir`/study.journal; every
    trial's network in `settings.artifacts`, or (None) under `study_dir`/artifacts. It is
    named by what its trials depend on (the trials' budget, sampler, seed, low-pass, device
    type and the frames themselves; not the thread count, which changes the last bits only,
    nor the champion's training or the calibration), so a rerun resumes it. A `worker` runs
    trials until the study holds its budget and returns None."""
    start = time.perf_counter()
    # the process's torch threads: a stage sets them from params.yaml `threads`
    threads = configure_torch()
    device = settings.torch_device()
    budget = settings.budget_for(name)
    study_dir = Path(study_dir)
    trial_budget = {
        k: v for k, v in asdict(budget).items() if not k.startswith("final_") and k != "seeds"
    }
    identity = {
        "budget": trial_budget,
        "sampler": settings.sampler,
        "seed": seed,
        "lowpass": lowpass.to_dict(),
        "device": device.type,
        "train": list(train),
        "val": list(val),
    }
    storage = make_storage(
        settings.storage,
        study_dir / "study.journal",
        heartbeat_interval=int(settings.heartbeat_interval_s),
        grace_period=int(settings.grace_period_s),
    )
    log.info(
        "%s: budget %s, %d trials or %s s, %d threads on %s, storage %s",
        name,
        settings.budget,
        budget.n_trials,
        budget.timeout_s,
        threads,
        device,
        storage_kind(settings.storage),
    )
    space = settings.space_for(name)
    samples = prepare_samples(name, train, val, lowpass, budget, space, device)
    result = run_search(
        name,
        train,
        val,
        lowpass,
        budget,
        storage,
        make_study_name(name, identity),
        make_artifact_store(settings.artifacts, study_dir / "artifacts"),
        seed=seed,
        sampler=settings.sampler,
        space=space,
        tracker=tracker,
        device=device,
        progress=progress,
        samples=samples,
    )
    if worker:
        log.info("%s: worker done, the study %s holds its budget", name, result.study_name)
        return None
    log.info(
        "%s: best trial %d of %d (%d pruned), training it with %d seeds to convergence",
        name,
        result.best_number,
        len(result.trials),
        result.counts()["n_pruned"],
        budget.seeds,
    )
    champion_start = time.perf_counter()
    runs = train_champion(result.best_params, samples, val, budget, seed, ay_nl, device, progress)
    champion_s = time.perf_counter() - champion_start
    shipped = min(runs, key=lambda run: (run.val_loss, run.index))
    kpis = shipped.val_kpis
    passes = settings.uncertainty.passes(shipped.network.spec.kind)
    log.info("%s: calibrating beta_std, MC dropout with %d passes", name, passes)
    calibration_start = time.perf_counter()
    network = calibrate_uncertainty(
        shipped.network,
        val,
        prefiltered=True,
        passes=passes,
        seed=int(settings.uncertainty.seed),
        stride=int(settings.uncertainty.stride),
        fitted_on="validation",
    )
    calibration_s = time.perf_counter() - calibration_start
    caps = wall_clock_caps(result.timed_out, budget, runs)
    for cap in caps:
        log.warning("%s: %s: this network is not reproducible on another machine", name, cap)
    network.spec.training = {
        **network.spec.training,
        VALIDATION_KPIS: kpis,
        WALL_CLOCK_CAPPED: caps,
    }
    search = NetworkSearch(
        name,
        settings,
        budget,
        result,
        network,
        kpis,
        calibration_s,
        device,
        threads,
        len(train),
        len(val),
        time.perf_counter() - start,
        seeds=runs,
        shipped=shipped.index,
        champion_s=champion_s,
    )
    calibration = network.spec.uncertainty
    log.info(
        "%s: val 95 %% interval coverage %.3f, mean width %.3f deg (scale %.3f, floor %.3f deg)",
        name,
        calibration["fit_interval"]["coverage"],
        calibration["fit_interval"]["mean_width_deg"],
        calibration["scale"],
        np.degrees(calibration["floor"]),
    )
    spread = search.seed_spread()["rmse"]
    log.info(
        "%s: shipped seed %d (val loss %.4f), val rmse %.3f deg (seeds: median %.3f, "
        "range %.3f-%.3f), rmse_nl %.3f deg, %.0f s",
        name,
        shipped.seed,
        shipped.val_loss,
        kpis["rmse"],
        spread["median"],
        spread["min"],
        spread["max"],
        kpis["rmse_nl"],
        search.seconds,
    )
    return search
