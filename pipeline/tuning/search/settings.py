"""The search's settings: params.yaml `search:` (SearchSettings) with its budgets
(SearchBudget, one per network kind in KindBudgets), its hyper-parameter space (SearchSpace,
one per kind in KindSpaces) and the best network's MC-dropout calibration
(UncertaintySettings)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace

import torch

from pipeline.estimators.networks import LSTM_MODES, default_device, variant
from pipeline.settings import SettingsError, from_params

SAMPLERS = ("tpe", "gp")
PRUNERS = ("hyperband", "asha")


@dataclass(frozen=True)
class SearchBudget:
    """How much search: trials and their wall-clock, Hyperband's epochs per trial, training
    windows per epoch; then the champion's training to convergence, with several seeds. No
    field has a default: params.yaml's budgets state every one (search.budgets)."""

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
    paper_lstm_mode: str | None
    # hyperband: brackets that hedge against pruning at min_epochs; asha: its first bracket
    # alone (make_pruner), for a budget too short to run each bracket's first trial in full
    pruner: str
    # the champion's epochs (None: epoch_samples): patience counts epochs, and over a trial's
    # small epochs (10k LSTM targets, 2 % of the training set) it stopped the seeds after a
    # few noisy validations, 2-5 s into a 30-s allowance (issue 14)
    final_epoch_samples: int | None
    # the champion's learning rate halves after this many epochs beyond the next without a
    # better validation loss (None: constant, the trials'): the LSTM's validation loss jumps
    # 2-5x between epochs at a constant rate, so patience stopped seeds on noise; halving it
    # on a plateau took all three seeds of one champion to 0.03-0.04 in 16 epochs, against
    # 0.06-0.30 (val MSE on a subsample of the validation set, measured, issue 14)
    final_lr_patience: int | None
    # the pruner's first bootstrap_count trials at a rung stop there (Optuna's bootstrap_count):
    # with none, the first trials of a study have nothing to lose against and each ran all
    # max_epochs (7 of an LSTM study's 16 trials, measured); the paper's trial is exempt
    bootstrap_count: int
    # processes the champion's seeds train in, one torch thread each (a count of processes,
    # not of cores: the seeds' bits are the same for any count, only the time differs)
    seed_workers: int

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
class SearchSpace:
    """Ranges searched (params.yaml search.space.<kind>); each must contain the paper's
    configuration, which is the first trial (space.check_space)."""

    max_layers: int
    units: tuple[int, int]  # per layer, log-uniform
    dropout: tuple[float, float]
    lr: tuple[float, float]  # log-uniform
    batch_sizes: tuple[int, ...]
    # the mirror-symmetric prior beta(x) = (f(x) - f(Sx)) / 2 (networks.Antisymmetric)
    antisymmetric: tuple[bool, ...]
    # LSTM only: the paper's windows ("window", samples at 100 Hz) or stateful training over
    # manoeuvre chunks ("sequence": chunk_len samples, about seq_batch_size targets a step)
    lstm_modes: tuple[str, ...]
    windows: tuple[int, ...]
    chunk_lens: tuple[int, ...]
    seq_batch_sizes: tuple[int, ...]

    def __post_init__(self) -> None:
        # params.yaml gives lists: tuples keep the space hashable and comparable
        for name in self.__dataclass_fields__:
            value = getattr(self, name)
            if isinstance(value, list):
                object.__setattr__(self, name, tuple(value))
        unknown = set(self.lstm_modes) - set(LSTM_MODES)
        if unknown:
            raise SettingsError(
                f"params.yaml: search.space: LSTM modes {sorted(unknown)} not in {LSTM_MODES}"
            )


@dataclass(frozen=True)
class KindSpaces:
    """One search space per network kind."""

    ffnn: SearchSpace
    lstm: SearchSpace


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
    space: KindSpaces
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

    def space_for(self, name: str) -> SearchSpace:
        """Network `name`'s search space: its kind's, as its budget restricts it."""
        return budget_space(getattr(self.space, variant(name).kind), self.budget_for(name))

    def torch_device(self) -> torch.device:
        return default_device() if self.device == "auto" else torch.device(self.device)


def budget_space(space: SearchSpace, budget: SearchBudget) -> SearchSpace:
    """`space` with the budget's choice of LSTM modes and priors (None: the space's)."""
    if budget.lstm_modes is not None:
        space = replace(space, lstm_modes=tuple(budget.lstm_modes))
    if budget.antisymmetric is not None:
        space = replace(space, antisymmetric=tuple(bool(a) for a in budget.antisymmetric))
    return space
