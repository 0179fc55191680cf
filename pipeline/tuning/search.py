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

`search_network` is the search stage's whole recipe (the study, then the best network's
validation KPIs and its MC-dropout calibration on the validation set); `SearchSettings` is
params.yaml's `search:` section, whose `budgets` hold every budget and `budget` names the one
in use. Library code: no params.yaml, no MLflow. A stage passes a TrialTracker to log trials.
"""

from __future__ import annotations

import contextlib
import logging
import math
import shutil
import sys
import time
import warnings
from collections.abc import Iterator, Mapping, Sequence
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
    configure_torch,
    default_device,
    frame_inputs,
    load_network,
    n_parameters,
    normalise,
    padded_windows,
    paper_spec,
    save_network,
    save_spec,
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
from pipeline.estimators.uncertainty import calibrate_uncertainty
from pipeline.kpi import KPIS, manoeuvre_kpis
from pipeline.settings import SettingsError, from_params
from pipeline.signal import LowPass
from pipeline.tuning.storage import is_shared, make_storage, storage_kind
from pipeline.tuning.storage import study_name as make_study_name

log = logging.getLogger(__name__)

SAMPLERS = ("tpe", "gp")
# the key of a searched network's spec.training that holds its validation KPIs (deg): what
# the hybrids choose their pseudo-measurement network by
VALIDATION_KPIS = "validation_kpis_deg"


@dataclass(frozen=True)
class SearchBudget:
    """How much search: trials, epochs per trial, training windows per epoch."""

    n_trials: int
    max_epochs: int
    epoch_samples: int | None  # random training windows per epoch; None: all
    val_stride: int  # every k-th validation sample in the per-epoch loss
    patience: int | None  # None: the paper's (20 FFNN, 4 LSTM)
    n_startup_trials: int  # random trials before the sampler models the objective
    pruner_startup_trials: int
    pruner_warmup_epochs: int

    def __post_init__(self) -> None:
        if self.n_trials < 1 or self.max_epochs < 1 or self.val_stride < 1:
            raise ValueError(f"invalid search budget {self}")


@dataclass(frozen=True)
class KindBudgets:
    """One budget per network kind."""

    ffnn: SearchBudget
    lstm: SearchBudget


@dataclass(frozen=True)
class UncertaintySettings:
    """The best network's MC-dropout calibration (docs/networks.md, "Uncertainty"). Not part
    of the study's identity: it acts on the best network after the search."""

    passes_ffnn: int
    passes_lstm: int
    stride: int
    seed: int

    def passes(self, kind: str) -> int:
        return int(self.passes_ffnn if kind == "ffnn" else self.passes_lstm)


@dataclass(frozen=True)
class SearchSettings:
    """params.yaml `search:`."""

    storage: str | None  # None: the journal file in the caller's study folder; or an RDB URL
    sampler: str  # tpe | gp
    device: str  # auto (CUDA when present, else the CPU) or a torch device
    threads: int | None  # None: all cores this process may use
    budget: str  # the name of the budget in use
    budgets: Mapping[str, KindBudgets]
    uncertainty: UncertaintySettings
    heartbeat_interval_s: int  # shared (RDB) storage: a worker silent for grace_period_s
    grace_period_s: int  # is dead and its trial redone

    def __post_init__(self) -> None:
        if self.sampler not in SAMPLERS:
            raise SettingsError(f"params.yaml: search.sampler '{self.sampler}' not in {SAMPLERS}")
        budgets = {
            key: value
            if isinstance(value, KindBudgets)
            else from_params(KindBudgets, value, f"search.budgets.{key}")
            for key, value in self.budgets.items()
        }
        object.__setattr__(self, "budgets", budgets)
        if self.budget not in budgets:
            raise SettingsError(
                f"params.yaml: search.budget '{self.budget}' is not one of search.budgets "
                f"({', '.join(budgets)})"
            )

    def budget_for(self, name: str) -> SearchBudget:
        """The budget in use for network `name` (its kind's)."""
        return getattr(self.budgets[self.budget], variant(name).kind)

    def torch_device(self) -> torch.device:
        return default_device() if self.device == "auto" else torch.device(self.device)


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
    storage: optuna.storages.BaseStorage,
    study_name: str,
    trials_dir: str | Path,
    seed: int,
    sampler: str,
    space: SearchSpace | None = None,
    tracker: TrialTracker | None = None,
    device: torch.device | str = "cpu",
    progress: bool = True,
) -> SearchResult:
    """The study `study_name` in `storage` of `name`'s hyper-parameters: train on
    `train_frames` (low-passed inputs), select on `val_frames`; each finished trial's network
    is saved under `trials_dir`/`study_name`. The same name resumes, another starts anew."""
    start = time.perf_counter()
    space = space or default_space(name)
    check_space(name, space)
    tracker = tracker or NullTracker()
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
        storage=storage,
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
        # Optuna's bar is a tqdm that writes cursor codes into a log file: only on a terminal
        study.optimize(
            objective,
            n_trials=remaining,
            callbacks=[stop],
            show_progress_bar=progress and sys.stderr.isatty(),
        )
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


def validation_kpis(network: TrainedNetwork) -> dict[str, float] | None:
    """The validation KPIs (deg) the search recorded in a network's spec, or None."""
    return network.spec.training.get(VALIDATION_KPIS)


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
    """A searched network: the study, the best network with its MC-dropout calibration and
    its validation KPIs (also in its spec.training, under VALIDATION_KPIS)."""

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

    def save(self, folder: str | Path) -> Path:
        """The network folder (the best trial's weights, the calibrated spec), replacing any."""
        folder = Path(folder)
        if folder.exists():
            shutil.rmtree(folder)
        shutil.copytree(self.study.best_model_dir, folder)
        save_spec(self.network.spec, folder)
        return folder

    def metrics(self) -> dict[str, float]:
        calibration = self.network.spec.uncertainty
        states = [t["state"] for t in self.study.trials]
        return {
            **{f"val_{k}": v for k, v in self.val_kpis.items() if np.isfinite(v)},
            "best_val_loss": self.study.best_value,
            "best_trial": self.study.best_number,
            "n_complete": states.count("COMPLETE"),
            "n_pruned": states.count("PRUNED"),
            "search_seconds": self.seconds,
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
            "device": str(self.device),
            "threads": self.threads,
            "budget": asdict(self.budget),
            "best": {
                "trial": self.study.best_number,
                "val_loss": self.study.best_value,
                "params": self.study.best_params,
                "n_parameters": n_parameters(self.network.module),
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
    tracker: TrialTracker | None = None,
    worker: bool = False,
    progress: bool = True,
) -> NetworkSearch | None:
    """Search network `name` on low-passed `train` frames, select on `val`; then the best
    network's validation KPIs and its MC-dropout calibration on `val`.

    The study lives in `settings.storage`, or (None) in `study_dir`/study.journal; every
    trial's network under `study_dir`/trials. It is named by what its trials depend on (the
    budget, sampler, seed, low-pass, device type and the frames themselves; not the thread
    count, which changes the last bits only, nor the calibration), so a rerun resumes it. A
    `worker` runs trials until the study holds its budget and returns None."""
    start = time.perf_counter()
    threads = configure_torch(settings.threads)
    device = settings.torch_device()
    budget = settings.budget_for(name)
    study_dir = Path(study_dir)
    identity = {
        "budget": asdict(budget),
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
        "%s: budget %s, %d trials, %d threads on %s, storage %s",
        name,
        settings.budget,
        budget.n_trials,
        threads,
        device,
        storage_kind(settings.storage),
    )
    result = run_search(
        name,
        train,
        val,
        lowpass,
        budget,
        storage,
        make_study_name(name, identity),
        study_dir / "trials",
        seed=seed,
        sampler=settings.sampler,
        tracker=tracker,
        device=device,
        progress=progress,
    )
    if worker:
        log.info("%s: worker done, the study %s holds its budget", name, result.study_name)
        return None
    network = load_network(result.best_model_dir)
    kpis = network_kpis(network, val)
    passes = settings.uncertainty.passes(network.spec.kind)
    log.info("%s: calibrating beta_std, MC dropout with %d passes", name, passes)
    calibration_start = time.perf_counter()
    network = calibrate_uncertainty(
        network,
        val,
        prefiltered=True,
        passes=passes,
        seed=int(settings.uncertainty.seed),
        stride=int(settings.uncertainty.stride),
        fitted_on="validation",
    )
    calibration_s = time.perf_counter() - calibration_start
    network.spec.training = {**network.spec.training, VALIDATION_KPIS: kpis}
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
    log.info(
        "%s: best trial %d (val loss %.4f), val rmse %.3f deg, rmse_nl %.3f deg, %.0f s",
        name,
        result.best_number,
        result.best_value,
        kpis["rmse"],
        kpis["rmse_nl"],
        search.seconds,
    )
    return search
