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

import logging
import math
import shutil
import sys
import tempfile
import time
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import optuna
import pandas as pd
import torch

from pipeline.estimators.networks import (
    LSTM_MODES,
    PAPER_DROPOUT,
    PAPER_HIDDEN,
    PAPER_WINDOW,
    NetworkSpec,
    TrainedNetwork,
    build_module,
    configure_torch,
    default_device,
    frame_inputs,
    n_parameters,
    normalise,
    padded_windows,
    paper_spec,
    save_network,
    variant,
)
from pipeline.estimators.training import (
    PAPER_FFNN,
    PAPER_LSTM,
    SampleSet,
    TrainConfig,
    TrainResult,
    build_samples,
    fit_spec,
    train_network,
)
from pipeline.estimators.uncertainty import calibrate_uncertainty
from pipeline.kpi import KPIS, manoeuvre_kpis, seed_spread
from pipeline.settings import SettingsError, from_params
from pipeline.signal import LowPass
from pipeline.tuning.storage import is_shared, make_storage, storage_kind
from pipeline.tuning.storage import study_name as make_study_name
from pipeline.tuning.trials import NullTracker, TrialTracker

log = logging.getLogger(__name__)

SAMPLERS = ("tpe", "gp")
PRUNERS = ("hyperband", "asha")
# the key of a searched network's spec.training that holds its validation KPIs (deg): what
# the hybrids choose their pseudo-measurement network by
VALIDATION_KPIS = "validation_kpis_deg"
# the folder of a network's folder that holds every seed's network (NetworkSearch.save)
SEEDS_DIR = "seeds"
# a sequence LSTM's per-epoch validation with val_stride > 1 runs the manoeuvres in pieces of
# this many samples, each from a zero state 2 s earlier (SampleSet.pieces): the longest
# validation manoeuvre (86 s) made one validation ~70 % of a sequence trial's epoch. It runs
# every row (a scored sample needs the rows before it), so it costs 0.2-0.5 s on the default
# data whatever the stride; scoring one piece in k instead (tried) was 4x cheaper but missed
# the short events that make the errors: val MSE 0.03 against 0.14 over every row (issue 14)
VAL_PIECE = 1000
VAL_BURN_IN = 200


@dataclass(frozen=True)
class SearchBudget:
    """How much search: trials and their wall-clock, Hyperband's epochs per trial, training
    windows per epoch; then the champion's training to convergence, with several seeds."""

    n_trials: int  # the most trials (finished or pruned)
    # the trials' wall-clock (None: n_trials decides alone); a hard deadline: a trial still
    # training when it passes stops at its next optimiser step (run_search)
    timeout_s: float | None
    max_epochs: int  # a trial's most epochs: Hyperband's largest resource
    min_epochs: int  # Hyperband's smallest resource: the first rung's epochs
    reduction_factor: int  # Hyperband: 1/reduction_factor of a rung goes on to the next
    epoch_samples: int | None  # random training windows per epoch; None: all
    val_stride: int  # every k-th validation sample in the per-epoch loss
    patience: int | None  # None: the paper's (20 FFNN, 4 LSTM)
    n_startup_trials: int  # random trials before the sampler models the objective
    final_max_epochs: int  # the champion's training: early stopping with `patience`, or this
    final_max_s: float | None  # and at most this wall-clock per seed (None: no limit)
    seeds: int  # the champion is trained this many times, seeds seed .. seed + seeds - 1
    lstm_modes: list[str] | None  # LSTM modes searched (None: both; the paper: window)
    antisymmetric: list[bool] | None  # the mirror prior searched (None: with and without)
    # the LSTM mode of the enqueued paper trial (the paper's architecture and optimiser):
    # "window" is the paper's own training, "sequence" the same network trained statefully,
    # ~16x the targets per second (docs/networks.md); None: window; ignored by the FFNN
    paper_lstm_mode: str | None = None
    # hyperband: brackets that hedge against pruning at min_epochs; asha: its first bracket
    # alone (make_pruner), for a budget too short to run each bracket's first trial in full
    pruner: str = "hyperband"
    # the champion's epochs (None: epoch_samples): patience counts epochs, and over a trial's
    # small epochs (10k LSTM targets, 2 % of the training set) it stopped the seeds after a
    # few noisy validations, 2-5 s into a 30-s allowance (issue 14)
    final_epoch_samples: int | None = None
    # the champion's learning rate halves after this many epochs beyond the next without a
    # better validation loss (None: constant, the trials'): the LSTM's validation loss jumps
    # 2-5x between epochs at a constant rate, so patience stopped seeds on noise; halving it
    # on a plateau took all three seeds of one champion to 0.03-0.04 in 16 epochs, against
    # 0.06-0.30 (val MSE on a subsample of the validation set, measured, issue 14)
    final_lr_patience: int | None = None
    # the pruner's first bootstrap_count trials at a rung stop there (Optuna's bootstrap_count):
    # with none, the first trials of a study have nothing to lose against and each ran all
    # max_epochs (7 of an LSTM study's 16 trials, measured); the paper's trial is exempt
    bootstrap_count: int = 0
    # processes the champion's seeds train in, one torch thread each (a count of processes,
    # not of cores: the seeds' bits are the same for any count, only the time differs)
    seed_workers: int = 1

    def __post_init__(self) -> None:
        if self.pruner not in PRUNERS:
            raise ValueError(f"invalid search budget: pruner '{self.pruner}' not in {PRUNERS}")
        if self.paper_lstm_mode is not None and self.paper_lstm_mode not in LSTM_MODES:
            raise ValueError(
                f"invalid search budget: paper_lstm_mode '{self.paper_lstm_mode}' "
                f"not in {LSTM_MODES}"
            )
        if (
            self.n_trials < 1
            or not 1 <= self.min_epochs <= self.max_epochs
            or self.reduction_factor < 2
            or self.val_stride < 1
            or self.final_max_epochs < 1
            or self.seeds < 1
            or (self.timeout_s is not None and self.timeout_s <= 0)
            or (self.final_max_s is not None and self.final_max_s <= 0)
            or (self.final_epoch_samples is not None and self.final_epoch_samples < 1)
            or (self.final_lr_patience is not None and self.final_lr_patience < 0)
            or self.bootstrap_count < 0
            or self.seed_workers < 1
        ):
            raise ValueError(f"invalid search budget {self}")

    @property
    def paper_mode(self) -> str:
        """The LSTM mode of the enqueued paper trial."""
        return self.paper_lstm_mode or "window"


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
    # where the trials' networks go: None, the study folder's artifacts/; s3://bucket[/prefix]
    artifacts: str | None
    sampler: str  # tpe | gp
    device: str  # auto (CUDA when present, else the CPU) or a torch device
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
        if self.artifacts is not None and not str(self.artifacts).startswith("s3://"):
            raise SettingsError(
                f"params.yaml: search.artifacts '{self.artifacts}' is neither null nor s3://..."
            )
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
    # the mirror-symmetric prior beta(x) = (f(x) - f(Sx)) / 2 (networks.Antisymmetric)
    antisymmetric: tuple[bool, ...] = (False, True)
    # LSTM only: the paper's windows ("window", samples at 100 Hz) or stateful training over
    # manoeuvre chunks ("sequence": chunk_len samples, about seq_batch_size targets a step)
    lstm_modes: tuple[str, ...] = LSTM_MODES
    windows: tuple[int, ...] = (10, 15, 20, 25, 30, 40)
    chunk_lens: tuple[int, ...] = (50, 100, 200, 400)
    seq_batch_sizes: tuple[int, ...] = (1024, 2048, 4096)


FFNN_SPACE = SearchSpace()
# LSTM widths up to 128 (the paper's are 100/80 and 100/50): with budgets of trials rather than
# seconds every trial runs in full, and two of 22 trials over 128 units, 181/.. and 190/67,
# ran their 9 epochs in 180 and 78 s against the paper trial's 14 s (measured on this 2-core
# machine beside a test run), a third of the 36-trial search; the last wall-clock searches'
# champions had 30/93 and 53 units
LSTM_SPACE = SearchSpace(max_layers=2, units=(16, 128), batch_sizes=(128, 256, 512, 1024))


def default_space(name: str, budget: SearchBudget | None = None) -> SearchSpace:
    """The space of `name`'s kind, with the budget's choice of LSTM modes and priors."""
    space = FFNN_SPACE if variant(name).kind == "ffnn" else LSTM_SPACE
    if budget is not None and budget.lstm_modes is not None:
        space = replace(space, lstm_modes=tuple(budget.lstm_modes))
    if budget is not None and budget.antisymmetric is not None:
        space = replace(space, antisymmetric=tuple(bool(a) for a in budget.antisymmetric))
    return space


# the paper trial's sequence-mode training (the paper has none): the spec's default chunk and
# the space's smallest batch, 5 lanes of it per step: the most optimiser steps for the budget's
# targets per epoch (2048 gave 5 steps an epoch of 10k targets), closest to the paper's 256
PAPER_SEQUENCE = {"chunk_len": 200, "seq_batch_size": 1024}


def paper_params(name: str, lstm_mode: str = "window") -> dict[str, Any]:
    """The paper's configuration of `name` in the search's parameter names; an LSTM in
    `lstm_mode` (the paper's is window; sequence trains the same network statefully)."""
    hidden = PAPER_HIDDEN[name]
    base = PAPER_FFNN if variant(name).kind == "ffnn" else PAPER_LSTM
    params: dict[str, Any] = {"n_layers": len(hidden)}
    params.update({f"units_l{i}": units for i, units in enumerate(hidden)})
    params.update({"dropout": PAPER_DROPOUT, "lr": base.lr, "antisymmetric": False})
    if variant(name).kind == "lstm" and lstm_mode == "sequence":
        return {**params, "lstm_mode": "sequence", **PAPER_SEQUENCE}
    if variant(name).kind == "lstm":
        params.update(lstm_mode="window", window=PAPER_WINDOW)
    params["batch_size"] = base.batch_size
    return params


def check_space(name: str, space: SearchSpace, lstm_mode: str = "window") -> None:
    """The paper's trial (an LSTM's in `lstm_mode`) must be inside the space, or enqueueing
    it would sample elsewhere."""
    p = paper_params(name, lstm_mode)
    inside = (
        1 <= p["n_layers"] <= space.max_layers
        and all(space.units[0] <= p[f"units_l{i}"] <= space.units[1] for i in range(p["n_layers"]))
        and space.dropout[0] <= p["dropout"] <= space.dropout[1]
        and space.lr[0] <= p["lr"] <= space.lr[1]
        and ("batch_size" not in p or p["batch_size"] in space.batch_sizes)
        and p["antisymmetric"] in space.antisymmetric
        and ("lstm_mode" not in p or p["lstm_mode"] in space.lstm_modes)
        and ("window" not in p or p["window"] in space.windows)
        and ("chunk_len" not in p or p["chunk_len"] in space.chunk_lens)
        and ("seq_batch_size" not in p or p["seq_batch_size"] in space.seq_batch_sizes)
    )
    if not inside:
        raise ValueError(f"search space for '{name}' excludes the paper's configuration {p}")
    unknown = set(space.lstm_modes) - set(LSTM_MODES)
    if unknown:
        raise ValueError(f"search space for '{name}': LSTM modes {unknown} not in {LSTM_MODES}")


def suggest(trial: optuna.Trial, name: str, space: SearchSpace) -> dict[str, Any]:
    params: dict[str, Any] = {"n_layers": trial.suggest_int("n_layers", 1, space.max_layers)}
    for i in range(params["n_layers"]):
        params[f"units_l{i}"] = trial.suggest_int(f"units_l{i}", *space.units, log=True)
    params["dropout"] = trial.suggest_float("dropout", *space.dropout)
    params["lr"] = trial.suggest_float("lr", *space.lr, log=True)
    params["antisymmetric"] = trial.suggest_categorical("antisymmetric", list(space.antisymmetric))
    mode = "window"
    if variant(name).kind == "lstm":
        mode = params["lstm_mode"] = trial.suggest_categorical("lstm_mode", list(space.lstm_modes))
    if mode == "sequence":
        # its own names: a categorical keeps one set of choices per name in a study
        params["chunk_len"] = trial.suggest_categorical("chunk_len", list(space.chunk_lens))
        params["seq_batch_size"] = trial.suggest_categorical(
            "seq_batch_size", list(space.seq_batch_sizes)
        )
    else:
        if variant(name).kind == "lstm":
            params["window"] = trial.suggest_categorical("window", list(space.windows))
        params["batch_size"] = trial.suggest_categorical("batch_size", list(space.batch_sizes))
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
        # networks.NetworkSpec's training/prior fields, where the trial searches them
        **{
            k: params[k]
            for k in ("lstm_mode", "chunk_len", "warmup", "antisymmetric")
            if k in params
        },
    )
    if spec.kind == "lstm" and "lstm_mode" not in params:  # a study from before the modes
        spec = replace(spec, lstm_mode="window")
    paper = PAPER_FFNN if base.kind == "ffnn" else PAPER_LSTM
    config = replace(
        paper,
        lr=float(params["lr"]),
        # a sequence LSTM's batch: about this many targets per optimiser step
        batch_size=int(params.get("seq_batch_size") or params["batch_size"]),
        patience=budget.patience or paper.patience,
        max_epochs=budget.max_epochs,
        epoch_samples=budget.epoch_samples,
        seed=seed,
    )
    return spec, config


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


def sampled_rank(study: optuna.Study) -> int:
    """How many trials the sampler has drawn in an uninterrupted history of this study: the
    finished trials, less the retries of interrupted ones (a retry repeats its parameters, and
    the interrupted attempt it replaces is counted already)."""
    trials = study.get_trials(deepcopy=False)
    finished = [t for t in trials if t.state.is_finished()]
    return len(finished) - sum(1 for t in finished if "retry_of" in t.user_attrs)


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
    best_artifacts: dict[str, str]  # the best trial's network: file name -> artifact id
    trials: list[dict[str, Any]] = field(default_factory=list)
    seconds: float = 0.0
    resumed_trials: int = 0
    timed_out: bool = False  # the budget's timeout_s ended the trials before n_trials

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def counts(self) -> dict[str, int]:
        """n_trials (every trial of the study), n_complete, n_pruned, n_failed."""
        states = [t["state"] for t in self.trials]
        return {
            "n_trials": len(states),
            "n_complete": states.count("COMPLETE"),
            "n_pruned": states.count("PRUNED"),
            "n_failed": states.count("FAIL"),
        }


class PrefixedArtifactStore:
    """An artifact store whose artifacts live under a key prefix (s3://bucket/prefix/...)."""

    def __init__(self, store: Any, prefix: str) -> None:
        self.store = store
        self.prefix = prefix.strip("/")

    def _key(self, artifact_id: str) -> str:
        return f"{self.prefix}/{artifact_id}"

    def open_reader(self, artifact_id: str) -> Any:
        return self.store.open_reader(self._key(artifact_id))

    def write(self, artifact_id: str, content_body: Any) -> None:
        self.store.write(self._key(artifact_id), content_body)

    def remove(self, artifact_id: str) -> None:
        self.store.remove(self._key(artifact_id))


def make_artifact_store(url: str | None, folder: str | Path) -> Any:
    """Where the trials' networks go: `folder` (None), or an S3 bucket (s3://bucket[/prefix];
    boto3 finds the endpoint in AWS_ENDPOINT_URL and the credentials as usual), so that
    search workers need no shared file system."""
    if url is None:
        Path(folder).mkdir(parents=True, exist_ok=True)
        return optuna.artifacts.FileSystemArtifactStore(str(folder))
    if not url.startswith("s3://"):
        raise ValueError(f"artifact store '{url}' is neither None nor s3://bucket[/prefix]")
    import boto3

    bucket, _, prefix = url.removeprefix("s3://").partition("/")
    store = optuna.artifacts.Boto3ArtifactStore(bucket, client=boto3.client("s3"))
    return PrefixedArtifactStore(store, prefix) if prefix.strip("/") else store


def upload_network(store: Any, trial: optuna.Trial, network: TrainedNetwork) -> dict[str, str]:
    """The network's files as artifacts of `trial`: file name -> artifact id."""
    with tempfile.TemporaryDirectory() as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        folder = save_network(network, Path(tmp) / "network")
        return {
            path.name: optuna.artifacts.upload_artifact(
                artifact_store=store, file_path=str(path), study_or_trial=trial
            )
            for path in sorted(folder.iterdir())
        }


def download_network(store: Any, artifacts: Mapping[str, str], folder: str | Path) -> Path:
    """A network folder from its artifacts (upload_network), replacing `folder`."""
    folder = Path(folder)
    if folder.exists():
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    for file_name, artifact_id in artifacts.items():
        optuna.artifacts.download_artifact(
            artifact_store=store, file_path=str(folder / file_name), artifact_id=artifact_id
        )
    return folder


@dataclass
class Samples:
    """A search's tensors: per antisymmetric flag, the base spec (normalisation fitted on
    train; mirror-consistent for the antisymmetric network) and the train and val sets. The
    antisymmetric ones are built on first use."""

    frames: tuple[Sequence[pd.DataFrame], Sequence[pd.DataFrame]]
    lowpass: LowPass
    val_stride: int
    max_window: int
    device: torch.device | str
    name: str
    built: dict[bool, tuple[NetworkSpec, SampleSet, SampleSet]] = field(default_factory=dict)

    def get(self, antisymmetric: bool = False) -> tuple[NetworkSpec, SampleSet, SampleSet]:
        if antisymmetric not in self.built:
            train_frames, val_frames = self.frames
            spec = replace(paper_spec(self.name, self.lowpass), antisymmetric=antisymmetric)
            base = fit_spec(spec, train_frames)
            train = build_samples(train_frames, base, self.max_window).to(self.device)
            val = build_samples(val_frames, base, self.max_window).strided(self.val_stride)
            if self.val_stride > 1 and base.kind == "lstm":
                val = val.pieces(VAL_PIECE, VAL_BURN_IN)  # a window model ignores them
            self.built[antisymmetric] = (base, train, val.to(self.device))
            log.info(
                "%s: %d training samples, %d validation samples%s",
                self.name,
                len(train),
                len(self.built[antisymmetric][2]),
                " (mirror-consistent normalisation)" if antisymmetric else "",
            )
        return self.built[antisymmetric]


def prepare_samples(
    name: str,
    train_frames: Sequence[pd.DataFrame],
    val_frames: Sequence[pd.DataFrame],
    lowpass: LowPass,
    budget: SearchBudget,
    space: SearchSpace,
    device: torch.device | str,
) -> Samples:
    max_window = max(space.windows) if variant(name).kind == "lstm" else 1
    samples = Samples(
        (train_frames, val_frames), lowpass, budget.val_stride, max_window, device, name
    )
    samples.get(False)
    return samples


def make_pruner(budget: SearchBudget) -> optuna.pruners.BasePruner:
    """Hyperband over epochs: most trials stop after min_epochs, the promising ones go on to
    reduction_factor times more, up to max_epochs (Li et al. 2018; Optuna's asynchronous
    successive halving in every bracket). `asha` is the first bracket alone (Li et al. 2020):
    every trial's first rung is min_epochs. Hyperband's other brackets start pruning later
    (3 or 9 epochs with 1 / 9 / 3), and the first trial of each, with nothing to compare it
    with, runs to max_epochs: with min 1, max 9, factor 3 that is three 9-epoch trials and a
    mean of ~4.3 epochs a trial, against one (the paper's) and ~2.3 for asha, so a budget of
    seconds sees more configurations."""
    if budget.pruner == "asha":
        return optuna.pruners.SuccessiveHalvingPruner(
            min_resource=budget.min_epochs,
            reduction_factor=budget.reduction_factor,
            min_early_stopping_rate=0,
            bootstrap_count=budget.bootstrap_count,
        )
    return optuna.pruners.HyperbandPruner(
        min_resource=budget.min_epochs,
        max_resource=budget.max_epochs,
        reduction_factor=budget.reduction_factor,
        bootstrap_count=budget.bootstrap_count,
    )


def run_search(
    name: str,
    train_frames: Sequence[pd.DataFrame],
    val_frames: Sequence[pd.DataFrame],
    lowpass: LowPass,
    budget: SearchBudget,
    storage: optuna.storages.BaseStorage,
    study_name: str,
    artifact_store: Any,
    seed: int,
    sampler: str,
    space: SearchSpace | None = None,
    tracker: TrialTracker | None = None,
    device: torch.device | str = "cpu",
    progress: bool = True,
    samples: Samples | None = None,
) -> SearchResult:
    """The study `study_name` in `storage` of `name`'s hyper-parameters: train on
    `train_frames` (low-passed inputs), select on `val_frames`; each finished trial's network
    goes to `artifact_store` (its ids in the trial's user attr model_artifacts). The same
    name resumes, another starts anew. Hyperband prunes on the epochs trained (the resource);
    the trials stop at `budget.n_trials` or after `budget.timeout_s`, whichever comes first.

    The timeout is a deadline, not Optuna's optimize(timeout=), which only stops starting new
    trials: a slow trial (a window LSTM epoch can take longer than the whole budget on a
    loaded CPU) would run past it for as long as it likes. A trial still training at the
    deadline stops at its next optimiser step and is pruned with the epochs it reported;
    only while the study has no finished trial does it finish with the network it has, so
    that there is always a best trial to train as the champion."""
    start = time.perf_counter()
    space = space or default_space(name, budget)
    check_space(name, space, budget.paper_mode)
    tracker = tracker or NullTracker()
    if samples is None:
        samples = prepare_samples(name, train_frames, val_frames, lowpass, budget, space, device)

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    kwargs = {
        "storage": storage,
        "study_name": study_name,
        "sampler": make_sampler(sampler, seed, budget.n_startup_trials),
        "pruner": make_pruner(budget),
    }
    # the process whose create wins (the study name is unique in the storage) enqueues the
    # paper's trial: workers that start together both saw an empty study and both enqueued it
    try:
        study = optuna.create_study(direction="minimize", **kwargs)
        created = True
    except optuna.exceptions.DuplicatedStudyError:
        study = optuna.load_study(**kwargs)
        created = False
    resumed = recover_interrupted(study)
    if created:
        study.enqueue_trial(paper_params(name, budget.paper_mode), user_attrs={"paper": True})
    # from here, not from optimize's start: the same instant to a few milliseconds
    deadline = time.perf_counter() + budget.timeout_s if budget.timeout_s else None

    def has_complete() -> bool:
        states = (optuna.trial.TrialState.COMPLETE,)
        return bool(study.get_trials(deepcopy=False, states=states))

    def objective(trial: optuna.Trial) -> float:
        params = suggest(trial, name, space)
        paper = bool(trial.user_attrs.get("paper", False))
        base, train, val = samples.get(bool(params.get("antisymmetric", False)))
        spec, config = trial_config(base, params, budget, seed)
        pruned: optuna.TrialPruned | None = None
        result = None
        seen: list[float] = []
        with tracker.trial(trial.number, params, study=study_name):

            def on_epoch(epoch: int, train_loss: float, val_loss: float) -> None:
                seen.append(val_loss)
                tracker.epoch(epoch, train_loss, val_loss)
                # the resource Hyperband compares trials at: epochs trained so far
                trial.report(val_loss, epoch + 1)
                # a trial at its last epoch is finished: pruning it would only lose its network;
                # the paper's trial, the reference, always runs in full (its rung values
                # still count for the others)
                if epoch + 1 < config.max_epochs and trial.should_prune() and not paper:
                    raise optuna.TrialPruned(f"epoch {epoch}: val loss {val_loss:.4g}")

            try:
                result = train_network(
                    spec, train, val, config, on_epoch, device, progress, deadline=deadline
                )
            except optuna.TrialPruned as exc:
                pruned = exc
            attrs: dict[str, Any] = {"n_parameters": n_parameters(build_module(spec))}
            if result is not None and result.timed_out:
                attrs["stopped_at_deadline"] = True
                # a run cut at the deadline is unfinished, as a pruned one: the study's best
                # stays among finished trials, unless there is none yet
                if has_complete():
                    pruned = optuna.TrialPruned(f"stopped at the deadline, epoch {result.epochs}")
            if result is not None:
                attrs.update(
                    seconds=result.seconds,
                    best_epoch=result.best_epoch,
                    samples_per_s=result.samples_per_s,
                )
                if pruned is None:
                    attrs["model_artifacts"] = upload_network(artifact_store, trial, result.network)
            for key, value in attrs.items():
                trial.set_user_attr(key, value)
            if pruned is None and result is not None:
                value = result.best_val_loss
            else:
                value = min(seen, default=None)
            tracker.end("PRUNED" if pruned else "COMPLETE", value, attrs)
        if pruned is not None:
            raise pruned
        assert result is not None
        return result.best_val_loss if math.isfinite(result.best_val_loss) else float("nan")

    done = (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED)
    remaining = budget.n_trials - len(study.get_trials(deepcopy=False, states=done))
    timed_out = False
    if remaining > 0:
        log.info(
            "%s: study %s, %d trials to run%s",
            name,
            study_name,
            remaining,
            f" or {budget.timeout_s:.0f} s" if budget.timeout_s else "",
        )
        # other processes may share the study: stop when it holds the budget, not when this
        # process has run `remaining` (Optuna's way for distributed optimisation)
        stop = optuna.study.MaxTrialsCallback(budget.n_trials, states=done)

        # the sampler's randomness follows the study's history, not the process: a search
        # stopped and resumed draws the trials an uninterrupted one draws (the tuning's TSBO
        # re-seeds the same way)
        def reseed(study: optuna.Study, _trial: Any = None) -> None:
            rank = sampled_rank(study)
            study.sampler = make_sampler(sampler, seed + rank, budget.n_startup_trials)

        reseed(study)
        # Optuna's bar is a tqdm that writes cursor codes into a log file: only on a terminal
        study.optimize(
            objective,
            n_trials=remaining,
            timeout=budget.timeout_s,
            callbacks=[stop, reseed],
            show_progress_bar=progress and sys.stderr.isatty(),
        )
        timed_out = len(study.get_trials(deepcopy=False, states=done)) < budget.n_trials
    else:
        log.info("%s: study %s already has its %d trials", name, study_name, budget.n_trials)
    best = study.best_trial
    if "model_artifacts" not in best.user_attrs:
        raise FileNotFoundError(f"study {study_name}: the best trial's network is missing")
    return SearchResult(
        name=name,
        study_name=study_name,
        best_number=best.number,
        best_value=float(best.value),
        best_params=dict(best.params),
        best_artifacts=dict(best.user_attrs["model_artifacts"]),
        trials=_trial_rows(study),
        seconds=time.perf_counter() - start,
        resumed_trials=resumed,
        timed_out=timed_out,
    )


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
                **{
                    k: v
                    for k, v in t.user_attrs.items()
                    if k in ("seconds", "n_parameters", "model_artifacts", "stopped_at_deadline")
                },
            }
        )
    return rows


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


def _seed_worker_init(train: SampleSet, val: SampleSet, val_frames: Sequence[pd.DataFrame]) -> None:
    torch.set_num_threads(SEED_THREADS)
    _SEED_DATA.update(train=train, val=val, val_frames=val_frames)


def _train_seed(spec: NetworkSpec, config: TrainConfig) -> tuple[TrainResult, dict[str, float]]:
    """One seed's training in a seed worker, on the data its initialiser received."""
    result = train_network(spec, _SEED_DATA["train"], _SEED_DATA["val"], config, None, "cpu", False)
    return result, network_kpis(result.network, _SEED_DATA["val_frames"])


def _train_seeds(
    jobs: Sequence[tuple[NetworkSpec, TrainConfig]],
    train: SampleSet,
    val: SampleSet,
    val_frames: Sequence[pd.DataFrame],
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
            initargs=(train, val, list(val_frames)),
        ) as pool:
            return list(pool.map(_train_seed, *zip(*jobs, strict=True)))
    threads = torch.get_num_threads()
    if torch.device(device).type == "cpu":
        torch.set_num_threads(SEED_THREADS)
    try:
        out = []
        for spec, config in jobs:
            result = train_network(spec, train, val, config, None, device, progress)
            out.append((result, network_kpis(result.network, val_frames)))
        return out
    finally:
        torch.set_num_threads(threads)


def train_champion(
    params: Mapping[str, Any],
    samples: Samples,
    val_frames: Sequence[pd.DataFrame],
    budget: SearchBudget,
    seed: int,
    device: torch.device | str = "cpu",
    progress: bool = True,
) -> list[SeedRun]:
    """The best trial's configuration trained `budget.seeds` times (seeds seed, seed + 1, ...)
    to convergence: epochs of final_epoch_samples, the learning rate halved on a plateau of
    final_lr_patience epochs, early stopping on the validation loss with the budget's patience
    once it has seen as many samples as a trial's max_epochs, at most final_max_epochs (and
    final_max_s, a wall-clock safety cap: a seed it stops says so, `timed_out`), in
    `budget.seed_workers` processes. Each run's validation KPIs are in its spec.training too."""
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
    trained = _train_seeds(jobs, train, val, val_frames, budget.seed_workers, device, progress)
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
    tracker: TrialTracker | None = None,
    worker: bool = False,
    progress: bool = True,
) -> NetworkSearch | None:
    """Search network `name` on low-passed `train` frames, select on `val`; then train the
    best trial's configuration to convergence with the budget's seeds, ship the best of them
    on the validation loss, and calibrate its MC-dropout uncertainty on `val`.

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
    space = default_space(name, budget)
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
    runs = train_champion(result.best_params, samples, val, budget, seed, device, progress)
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
