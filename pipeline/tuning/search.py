"""Bayesian hyper-parameter search of the sideslip networks (paper section 3: "the training
procedures' user-defined parameters are optimised through a Bayesian optimisation").

Optuna TPE (or GP) over architecture (depth, widths, dropout, LSTM window) and training
(learning rate, batch size). The paper's configuration is the first trial, so the search can
only improve on it. Every epoch reports the validation loss and a median pruner stops trials
that fall behind. The study lives in a persistent storage (a journal file by default, any RDB
URL such as PostgreSQL for many workers); a killed search resumes where it stopped: finished
trials are kept, the one that was running is failed and queued again with the same
parameters. Every finished trial's network is saved next to the study, so the best one can be
taken without retraining.

Library code: no params.yaml, no MLflow. A stage passes a TrialTracker to log trials.
"""

from __future__ import annotations

import contextlib
import logging
import math
import time
import warnings
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import optuna
import pandas as pd
import torch

from pipeline.estimators.networks import (
    PAPER_DROPOUT,
    PAPER_HIDDEN,
    PAPER_WINDOW,
    NetworkSpec,
    TrainedNetwork,
    build_module,
    load_network,
    n_parameters,
    paper_spec,
    save_network,
    variant,
)
from pipeline.estimators.training import (
    PAPER_FFNN,
    PAPER_LSTM,
    TrainConfig,
    build_samples,
    fit_spec,
    train_network,
)
from pipeline.kpi import KPIS, manoeuvre_kpis
from pipeline.signal import LowPass
from pipeline.tuning.storage import is_shared, make_storage

log = logging.getLogger(__name__)

SAMPLERS = ("tpe", "gp")


@dataclass(frozen=True)
class SearchBudget:
    """How much search: trials, epochs per trial, training windows per epoch."""

    n_trials: int = 50
    max_epochs: int = 200
    epoch_samples: int | None = None  # random training windows per epoch; None: all
    val_stride: int = 1  # every k-th validation sample in the per-epoch loss
    patience: int | None = None  # None: the paper's (20 FFNN, 4 LSTM)
    n_startup_trials: int = 10  # random trials before the sampler models the objective
    pruner_startup_trials: int = 5
    pruner_warmup_epochs: int = 5

    def __post_init__(self) -> None:
        if self.n_trials < 1 or self.max_epochs < 1 or self.val_stride < 1:
            raise ValueError(f"invalid search budget {self}")


@dataclass(frozen=True)
class SearchSpace:
    """Ranges searched; each contains the paper's configuration (it is the first trial)."""

    max_layers: int = 3
    units: tuple[int, int] = (16, 512)
    dropout: tuple[float, float] = (0.0, 0.5)
    lr: tuple[float, float] = (1e-4, 3e-3)
    batch_sizes: tuple[int, ...] = (256, 512, 1024, 2048)
    windows: tuple[int, ...] = (10, 15, 20, 25, 30, 40)  # LSTM only, samples at 100 Hz


FFNN_SPACE = SearchSpace()
LSTM_SPACE = SearchSpace(max_layers=2, units=(16, 256), batch_sizes=(128, 256, 512, 1024))


def default_space(name: str) -> SearchSpace:
    return FFNN_SPACE if variant(name).kind == "ffnn" else LSTM_SPACE


def paper_params(name: str) -> dict[str, Any]:
    """The paper's configuration of `name` in the search's parameter names."""
    hidden = PAPER_HIDDEN[name]
    base = PAPER_FFNN if variant(name).kind == "ffnn" else PAPER_LSTM
    params: dict[str, Any] = {"n_layers": len(hidden)}
    params.update({f"units_l{i}": units for i, units in enumerate(hidden)})
    params.update({"dropout": PAPER_DROPOUT, "lr": base.lr, "batch_size": base.batch_size})
    if variant(name).kind == "lstm":
        params["window"] = PAPER_WINDOW
    return params


def check_space(name: str, space: SearchSpace) -> None:
    """The paper's trial must be inside the space, or enqueueing it would sample elsewhere."""
    p = paper_params(name)
    inside = (
        1 <= p["n_layers"] <= space.max_layers
        and all(space.units[0] <= p[f"units_l{i}"] <= space.units[1] for i in range(p["n_layers"]))
        and space.dropout[0] <= p["dropout"] <= space.dropout[1]
        and space.lr[0] <= p["lr"] <= space.lr[1]
        and p["batch_size"] in space.batch_sizes
        and ("window" not in p or p["window"] in space.windows)
    )
    if not inside:
        raise ValueError(f"search space for '{name}' excludes the paper's configuration {p}")


def suggest(trial: optuna.Trial, name: str, space: SearchSpace) -> dict[str, Any]:
    params: dict[str, Any] = {"n_layers": trial.suggest_int("n_layers", 1, space.max_layers)}
    for i in range(params["n_layers"]):
        params[f"units_l{i}"] = trial.suggest_int(f"units_l{i}", *space.units, log=True)
    params["dropout"] = trial.suggest_float("dropout", *space.dropout)
    params["lr"] = trial.suggest_float("lr", *space.lr, log=True)
    params["batch_size"] = trial.suggest_categorical("batch_size", list(space.batch_sizes))
    if variant(name).kind == "lstm":
        params["window"] = trial.suggest_categorical("window", list(space.windows))
    return params


def trial_config(
    base: NetworkSpec, params: dict[str, Any], budget: SearchBudget, seed: int
) -> tuple[NetworkSpec, TrainConfig]:
    """The network spec and training config of one trial's parameters."""
    hidden = [int(params[f"units_l{i}"]) for i in range(int(params["n_layers"]))]
    spec = replace(
        base,
        hidden=hidden,
        dropout=float(params["dropout"]),
        window=int(params.get("window", 1)),
        training={},
    )
    paper = PAPER_FFNN if base.kind == "ffnn" else PAPER_LSTM
    config = replace(
        paper,
        lr=float(params["lr"]),
        batch_size=int(params["batch_size"]),
        patience=budget.patience or paper.patience,
        max_epochs=budget.max_epochs,
        epoch_samples=budget.epoch_samples,
        seed=seed,
    )
    return spec, config


class TrialTracker(Protocol):
    """Where a search reports its trials (MLflow nested runs in the stage)."""

    def trial(self, number: int, params: dict[str, Any]) -> contextlib.AbstractContextManager:
        """Context around one trial."""
        ...

    def epoch(self, epoch: int, train_loss: float, val_loss: float) -> None: ...

    def end(self, state: str, value: float | None, attrs: dict[str, Any]) -> None: ...


class NullTracker:
    @contextlib.contextmanager
    def trial(self, number: int, params: dict[str, Any]) -> Iterator[None]:
        yield

    def epoch(self, epoch: int, train_loss: float, val_loss: float) -> None:
        pass

    def end(self, state: str, value: float | None, attrs: dict[str, Any]) -> None:
        pass


def open_storage(url: str) -> optuna.storages.BaseStorage:
    """A journal file for a path (``studies/x.journal`` or ``journal:///abs/path``), an RDB
    storage with heartbeats for a database URL (pipeline.tuning.storage)."""
    return make_storage(url, url)


def make_sampler(kind: str, seed: int, n_startup_trials: int) -> optuna.samplers.BaseSampler:
    if kind not in SAMPLERS:
        raise ValueError(f"sampler '{kind}' is not one of {SAMPLERS}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        if kind == "gp":
            return optuna.samplers.GPSampler(seed=seed, n_startup_trials=n_startup_trials)
        # group=True models the conditional widths (units_l2 exists only with 3 layers)
        return optuna.samplers.TPESampler(
            seed=seed, n_startup_trials=n_startup_trials, multivariate=True, group=True
        )


def recover_interrupted(study: optuna.Study) -> int:
    """Fail the trials a killed process left RUNNING and queue their parameters again.

    With an RDB storage the heartbeat does this for crashed workers of a live study; a
    journal file has no heartbeat, and a search restarted on it is the only writer."""
    storage = study._storage
    if is_shared(storage):  # the study's storage is a cached wrapper around the RDB one
        return 0
    stale = study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,))
    for trial in stale:
        storage.set_trial_state_values(trial._trial_id, optuna.trial.TrialState.FAIL)
        study.enqueue_trial(trial.params, user_attrs={"retry_of": trial.number})
        log.info("trial %d was interrupted; queued again with the same parameters", trial.number)
    return len(stale)


@dataclass
class SearchResult:
    name: str
    study_name: str
    best_number: int
    best_value: float
    best_params: dict[str, Any]
    best_model_dir: Path
    trials: list[dict[str, Any]] = field(default_factory=list)
    seconds: float = 0.0
    resumed_trials: int = 0

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["best_model_dir"] = str(self.best_model_dir)
        return out


def _trial_rows(study: optuna.Study) -> list[dict[str, Any]]:
    rows = []
    for t in study.get_trials(deepcopy=False):
        value = t.value if t.value is not None else None
        if t.state == optuna.trial.TrialState.PRUNED and t.intermediate_values:
            value = min(t.intermediate_values.values())
        rows.append(
            {
                "number": t.number,
                "state": t.state.name,
                "value": value,
                "params": dict(t.params),
                "epochs": len(t.intermediate_values),
                "paper": bool(t.user_attrs.get("paper", False)),
                **{k: v for k, v in t.user_attrs.items() if k in ("seconds", "n_parameters")},
            }
        )
    return rows


def run_search(
    name: str,
    train_frames: Sequence[pd.DataFrame],
    val_frames: Sequence[pd.DataFrame],
    lowpass: LowPass,
    budget: SearchBudget,
    storage_url: str,
    trials_dir: str | Path,
    fingerprint: str,
    seed: int = 0,
    space: SearchSpace | None = None,
    sampler: str = "tpe",
    tracker: TrialTracker | None = None,
    device: torch.device | str = "cpu",
    progress: bool = True,
) -> SearchResult:
    """Search `name`'s hyper-parameters: train on `train_frames` (low-passed inputs), select
    on `val_frames`. `fingerprint` identifies the data and settings: a different one starts a
    new study, the same one resumes."""
    start = time.perf_counter()
    space = space or default_space(name)
    check_space(name, space)
    tracker = tracker or NullTracker()
    study_name = f"{name}-{fingerprint[:12]}"
    trials_dir = Path(trials_dir) / study_name
    base = fit_spec(paper_spec(name, lowpass), train_frames)
    max_window = max(space.windows) if base.kind == "lstm" else 1
    train = build_samples(train_frames, base, max_window).to(device)
    val = build_samples(val_frames, base, max_window).strided(budget.val_stride).to(device)
    log.info(
        "%s: %d training samples (%d per epoch), %d validation samples",
        name,
        len(train),
        min(len(train), budget.epoch_samples or len(train)),
        len(val),
    )

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(
        storage=open_storage(storage_url),
        study_name=study_name,
        direction="minimize",
        sampler=make_sampler(sampler, seed, budget.n_startup_trials),
        pruner=optuna.pruners.MedianPruner(
            n_startup_trials=budget.pruner_startup_trials,
            n_warmup_steps=budget.pruner_warmup_epochs,
        ),
        load_if_exists=True,
    )
    resumed = recover_interrupted(study)
    if not study.get_trials(deepcopy=False):
        study.enqueue_trial(paper_params(name), user_attrs={"paper": True})

    def objective(trial: optuna.Trial) -> float:
        params = suggest(trial, name, space)
        spec, config = trial_config(base, params, budget, seed)
        pruned: optuna.TrialPruned | None = None
        result = None
        seen: list[float] = []
        with tracker.trial(trial.number, params):

            def on_epoch(epoch: int, train_loss: float, val_loss: float) -> None:
                seen.append(val_loss)
                tracker.epoch(epoch, train_loss, val_loss)
                trial.report(val_loss, epoch)
                if trial.should_prune():
                    raise optuna.TrialPruned(f"epoch {epoch}: val loss {val_loss:.4g}")

            try:
                result = train_network(spec, train, val, config, on_epoch, device, progress)
            except optuna.TrialPruned as exc:
                pruned = exc
            attrs: dict[str, Any] = {"n_parameters": n_parameters(build_module(spec))}
            if result is not None:
                folder = save_network(result.network, trials_dir / f"{trial.number:04d}")
                attrs.update(
                    model_dir=str(folder),
                    seconds=result.seconds,
                    best_epoch=result.best_epoch,
                    samples_per_s=result.samples_per_s,
                )
            for key, value in attrs.items():
                trial.set_user_attr(key, value)
            value = result.best_val_loss if result is not None else min(seen, default=None)
            tracker.end("PRUNED" if pruned else "COMPLETE", value, attrs)
        if pruned is not None:
            raise pruned
        assert result is not None
        return result.best_val_loss if math.isfinite(result.best_val_loss) else float("nan")

    done = (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED)
    remaining = budget.n_trials - len(study.get_trials(deepcopy=False, states=done))
    if remaining > 0:
        log.info("%s: study %s, %d trials to run", name, study_name, remaining)
        # other processes may share the study: stop when it holds the budget, not when this
        # process has run `remaining` (Optuna's way for distributed optimisation)
        stop = optuna.study.MaxTrialsCallback(budget.n_trials, states=done)
        study.optimize(objective, n_trials=remaining, callbacks=[stop], show_progress_bar=progress)
    else:
        log.info("%s: study %s already has its %d trials", name, study_name, budget.n_trials)
    best = study.best_trial
    model_dir = Path(best.user_attrs["model_dir"])
    if not (model_dir / "spec.json").exists():
        raise FileNotFoundError(f"{model_dir}: the best trial's network is missing")
    return SearchResult(
        name=name,
        study_name=study_name,
        best_number=best.number,
        best_value=float(best.value),
        best_params=dict(best.params),
        best_model_dir=model_dir,
        trials=_trial_rows(study),
        seconds=time.perf_counter() - start,
        resumed_trials=resumed,
    )


def network_kpis(
    network: TrainedNetwork, frames: Sequence[pd.DataFrame], prefiltered: bool = True
) -> dict[str, float]:
    """The four KPIs (deg), mean over manoeuvres, on frames whose inputs are low-passed
    (``prefiltered``) or clean. The non-linear region is |ay| >= 4 m/s^2 of the frame's ay."""
    rows = []
    for frame in frames:
        out = network.predict_filtered(frame) if prefiltered else network.predict(frame)
        rows.append(
            manoeuvre_kpis(
                frame["beta"].to_numpy(), out["beta_hat"].to_numpy(), frame["ay"].to_numpy()
            )
        )
    table = pd.DataFrame(rows)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # no non-linear samples at all: NaN
        return {kpi: float(np.nanmean(table[kpi])) for kpi in KPIS}


def load_best(result: SearchResult, device: torch.device | str = "cpu") -> TrainedNetwork:
    return load_network(result.best_model_dir, device)
