"""The champion: the best trial's configuration trained to convergence with several seeds
(SeedRun each, in seed worker processes), the validation KPIs each seed's network is judged
by, and the wall-clock caps that stopped a search's trials or seeds."""

from __future__ import annotations

import logging
import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import pandas as pd
import torch

from pipeline.estimators.networks import NetworkSpec, TrainedNetwork
from pipeline.estimators.sample_sets import SampleSet
from pipeline.estimators.training import TrainConfig, TrainResult, train_network
from pipeline.metrics import KPIS, manoeuvre_kpis
from pipeline.tuning.search.samples import Samples
from pipeline.tuning.search.settings import SearchBudget
from pipeline.tuning.search.space import trial_config

log = logging.getLogger(__name__)

# the key of a searched network's spec.training that holds its validation KPIs (deg): what
# the hybrids choose their pseudo-measurement network by
VALIDATION_KPIS = "validation_kpis_deg"


def network_kpis(
    network: TrainedNetwork,
    frames: Sequence[pd.DataFrame],
    ay_nl: float,
    prefiltered: bool = True,
) -> dict[str, float]:
    """The four KPIs (deg), mean over manoeuvres, on frames whose inputs are low-passed
    (``prefiltered``) or clean. The non-linear region is |ay| >= `ay_nl` [m/s^2] of the
    frame's ay (params.yaml evaluate.ay_nl)."""
    rows = []
    for frame in frames:
        out = network.predict_filtered(frame) if prefiltered else network.predict(frame)
        rows.append(
            manoeuvre_kpis(
                frame["beta"].to_numpy(),
                out["beta_hat"].to_numpy(),
                frame["ay"].to_numpy(),
                ay_nl,
            )
        )
    table = pd.DataFrame(rows)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # no non-linear samples at all: NaN
        return {kpi: float(np.nanmean(table[kpi])) for kpi in KPIS}


def validation_kpis(network: TrainedNetwork) -> dict[str, float] | None:
    """The validation KPIs (deg) the search recorded in a network's spec, or None."""
    return network.spec.training.get(VALIDATION_KPIS)


@dataclass
class SeedRun:
    """The champion configuration trained with one seed until early stopping on val."""

    index: int
    seed: int
    network: TrainedNetwork
    val_loss: float
    best_epoch: int
    epochs: int
    stopped_early: bool
    seconds: float
    val_kpis: dict[str, float]
    timed_out: bool = False  # the budget's final_max_s (a safety cap) ended it

    def summary(self) -> dict[str, Any]:
        return {
            "index": self.index,
            "seed": self.seed,
            "val_loss": self.val_loss,
            "best_epoch": self.best_epoch,
            "epochs": self.epochs,
            "stopped_early": self.stopped_early,
            "timed_out": self.timed_out,
            "seconds": self.seconds,
            "val_kpis_deg": self.val_kpis,
        }


# the champion's seeds each train on one torch thread, in as many processes as the
# budget's seed_workers: a seed's bits then depend on neither the process count nor the
# machine's cores or load, and two one-thread trainings side by side gave 1.3-1.6x the
# throughput of one two-thread training on this 2-core machine (issue 14, measured)
SEED_THREADS = 1
_SEED_DATA: dict[str, Any] = {}


def _seed_worker_init(
    train: SampleSet, val: SampleSet, val_frames: Sequence[pd.DataFrame], ay_nl: float
) -> None:
    torch.set_num_threads(SEED_THREADS)
    _SEED_DATA.update(train=train, val=val, val_frames=val_frames, ay_nl=ay_nl)


def _train_seed(spec: NetworkSpec, config: TrainConfig) -> tuple[TrainResult, dict[str, float]]:
    """One seed's training in a seed worker, on the data its initialiser received."""
    result = train_network(spec, _SEED_DATA["train"], _SEED_DATA["val"], config, None, "cpu", False)
    return result, network_kpis(result.network, _SEED_DATA["val_frames"], _SEED_DATA["ay_nl"])


def _train_seeds(
    jobs: Sequence[tuple[NetworkSpec, TrainConfig]],
    train: SampleSet,
    val: SampleSet,
    val_frames: Sequence[pd.DataFrame],
    ay_nl: float,
    workers: int,
    device: torch.device | str,
    progress: bool,
) -> list[tuple[TrainResult, dict[str, float]]]:
    """Every job trained on SEED_THREADS torch threads: in `workers` spawned processes on the
    CPU, in this process (threads restored after) with one worker or on a GPU."""
    if workers > 1 and torch.device(device).type == "cpu" and len(jobs) > 1:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        # spawn, not fork: a forked child of a process whose OpenMP pool has run can hang
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(
            min(workers, len(jobs)),
            mp_context=context,
            initializer=_seed_worker_init,
            initargs=(train, val, list(val_frames), ay_nl),
        ) as pool:
            return list(pool.map(_train_seed, *zip(*jobs, strict=True)))
    threads = torch.get_num_threads()
    if torch.device(device).type == "cpu":
        torch.set_num_threads(SEED_THREADS)
    try:
        out = []
        for spec, config in jobs:
            result = train_network(spec, train, val, config, None, device, progress)
            out.append((result, network_kpis(result.network, val_frames, ay_nl)))
        return out
    finally:
        torch.set_num_threads(threads)


def train_champion(
    params: Mapping[str, Any],
    samples: Samples,
    val_frames: Sequence[pd.DataFrame],
    budget: SearchBudget,
    seed: int,
    ay_nl: float,
    device: torch.device | str = "cpu",
    progress: bool = True,
) -> list[SeedRun]:
    """The best trial's configuration trained `budget.seeds` times (seeds seed, seed + 1, ...)
    to convergence: epochs of final_epoch_samples, the learning rate halved on a plateau of
    final_lr_patience epochs, early stopping on the validation loss with the budget's patience
    once it has seen as many samples as a trial's max_epochs, at most final_max_epochs (and
    final_max_s, a wall-clock safety cap: a seed it stops says so, `timed_out`), in
    `budget.seed_workers` processes. Each run's validation KPIs (_nl over |ay| >= `ay_nl`) are
    in its spec.training too."""
    base, train, val = samples.get(bool(params.get("antisymmetric", False)))
    final_samples = budget.final_epoch_samples or budget.epoch_samples
    per_epoch = min(len(train), final_samples or len(train))
    trial_samples = budget.max_epochs * min(len(train), budget.epoch_samples or len(train))
    min_epochs = math.ceil(trial_samples / per_epoch)
    jobs = []
    for k in range(budget.seeds):
        spec, config = trial_config(base, dict(params), budget, seed + k)
        config = replace(
            config,
            max_epochs=budget.final_max_epochs,
            max_seconds=budget.final_max_s,
            epoch_samples=final_samples,
            # at least the winning trial's samples before patience may stop it
            min_epochs=min_epochs,
            lr_patience=budget.final_lr_patience,
        )
        jobs.append((spec, config))
    log.info(
        "%s: %d seeds, %d at a time, %d torch thread each",
        base.name,
        budget.seeds,
        min(budget.seed_workers, budget.seeds),
        SEED_THREADS,
    )
    runs = []
    trained = _train_seeds(
        jobs, train, val, val_frames, ay_nl, budget.seed_workers, device, progress
    )
    for k, ((spec, _), (result, kpis)) in enumerate(zip(jobs, trained, strict=True)):
        result.network.spec.training = {**result.network.spec.training, VALIDATION_KPIS: kpis}
        runs.append(
            SeedRun(
                k,
                seed + k,
                result.network,
                result.best_val_loss,
                result.best_epoch,
                result.epochs,
                result.stopped_early,
                result.seconds,
                kpis,
                timed_out=result.timed_out,
            )
        )
        log.info(
            "%s seed %d: val loss %.4f at epoch %d of %d%s, val rmse %.3f deg, %.1f s",
            spec.name,
            seed + k,
            result.best_val_loss,
            result.best_epoch,
            result.epochs,
            " (stopped early)"
            if result.stopped_early
            else " (stopped by final_max_s)"
            if result.timed_out
            else "",
            kpis["rmse"],
            result.seconds,
        )
    return runs


# spec.training's record of the wall-clock caps that fired (evaluate reports them)
WALL_CLOCK_CAPPED = "wall_clock_capped"


def wall_clock_caps(
    trials_timed_out: bool, budget: SearchBudget, seeds: Sequence[SeedRun]
) -> list[str]:
    """The wall-clock caps that ended a search's trials or its champion's seeds, in words."""
    out = []
    if trials_timed_out:
        out.append(f"the trials stopped at timeout_s = {budget.timeout_s:g} s before n_trials")
    capped = [run.seed for run in seeds if run.timed_out]
    if capped:
        out.append(
            f"final_max_s = {budget.final_max_s:g} s stopped the champion's seeds "
            + ", ".join(str(s) for s in capped)
        )
    return out
