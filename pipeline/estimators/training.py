"""Fast training of the sideslip networks: the optimisation settings, the epochs (random
samples, or a sequence LSTM's truncated BPTT over a chunk plan), validation losses and early
stopping, on the in-memory tensors of pipeline.estimators.sample_sets.
"""

from __future__ import annotations

import copy
import logging
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import torch
from torch import nn
from tqdm import tqdm

from pipeline.estimators.networks import NetworkSpec, TrainedNetwork, build_module
from pipeline.estimators.sample_sets import ChunkPlan, SampleSet, lanes_for, plan_chunks

log = logging.getLogger(__name__)

OPTIMISERS = ("adam", "nadam")
EVAL_CHUNK = 8192


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation settings; the defaults are the paper's FFNN ones (section 3.1)."""

    optimiser: str = "adam"
    lr: float = 8e-4
    batch_size: int = 1024
    patience: int = 20
    max_epochs: int = 200
    epoch_samples: int | None = None  # random training windows drawn per epoch; None: all
    seed: int = 0
    # a wall-clock budget for the whole run: training stops at the first optimiser step past
    # it, mid-epoch (an epoch of a slow configuration can take longer than the budget itself)
    max_seconds: float | None = None
    # early stopping may end the run only from this epoch on: an LSTM's validation loss is
    # not monotone early in training, and patience alone stopped champion seeds at epoch 6
    # of a configuration whose trial had run 9 (issue 14)
    min_epochs: int = 0
    # halve the learning rate after this many epochs beyond the next without a better
    # validation loss (torch's ReduceLROnPlateau); None: a constant rate, as the paper
    lr_patience: int | None = None

    def __post_init__(self) -> None:
        if self.optimiser not in OPTIMISERS:
            raise ValueError(f"optimiser '{self.optimiser}' is not one of {OPTIMISERS}")
        if self.lr <= 0 or self.batch_size < 1 or self.patience < 1 or self.max_epochs < 1:
            raise ValueError(f"invalid training config {self}")

    def to_dict(self) -> dict:
        return asdict(self)


PAPER_FFNN = TrainConfig("adam", 8e-4, 1024, 20)
PAPER_LSTM = TrainConfig("nadam", 5e-4, 256, 4)


@dataclass
class TrainResult:
    network: TrainedNetwork
    best_val_loss: float
    best_epoch: int
    epochs: int
    train_loss: list[float] = field(default_factory=list)
    val_loss: list[float] = field(default_factory=list)
    seconds: float = 0.0
    samples_seen: int = 0
    stopped_early: bool = False
    # the time limit (max_seconds or the deadline) ended the run before max_epochs or patience
    timed_out: bool = False

    @property
    def samples_per_s(self) -> float:
        return self.samples_seen / self.seconds if self.seconds > 0 else float("nan")


def _sequence_rows(samples: SampleSet, segments: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(M, L) rows of x of M manoeuvres laid side by side, padded at the end (with the last
    row of each), and the (M, L) mask of real samples."""
    lengths = segments[:, 1] - segments[:, 0]
    steps = torch.arange(int(lengths.max()), device=segments.device)
    valid = steps[None] < lengths[:, None]
    rows = segments[:, :1] + torch.minimum(steps[None], (lengths - 1)[:, None])
    return rows, valid


@torch.inference_mode()
def sequence_outputs(module: nn.Module, samples: SampleSet, per_call: int = 64) -> torch.Tensor:
    """A sequence LSTM's output at every row of x, each manoeuvre (or piece, pieces()) run
    statefully from a zero state as `predict` runs it (padding rows: 0)."""
    assert samples.segments is not None
    segments = samples.segments
    if segments.shape[1] == 2:  # whole manoeuvres: each run starts at its first row
        segments = torch.cat([segments[:, :1], segments], dim=1)
    module.eval()
    out = torch.zeros(len(samples.x), device=samples.x.device)
    for start in range(0, len(segments), per_call):
        part = segments[start : start + per_call]
        rows, valid = _sequence_rows(samples, part[:, [0, 2]])
        pred, _ = module.sequence(samples.x[rows])
        keep = valid & (rows >= part[:, 1:2])  # a piece's burn-in rows are not its own
        out[rows[keep]] = pred[keep]
    return out


@torch.inference_mode()
def evaluate_loss(module: nn.Module, samples: SampleSet, sequence: bool = False) -> float:
    """Mean squared error (standardised units) over a sample set, in eval mode; `sequence`:
    of a sequence LSTM run over whole manoeuvres (scored at the set's samples)."""
    module.eval()
    if sequence:
        pred = sequence_outputs(module, samples)[samples.ends]
        return float(torch.mean((pred - samples.y) ** 2)) if len(samples) else 0.0
    total = 0.0
    n = len(samples)
    device = samples.y.device
    for start in range(0, n, EVAL_CHUNK):
        index = torch.arange(start, min(start + EVAL_CHUNK, n), device=device)
        pred = module(samples.inputs(index))
        total += float(torch.sum((pred - samples.y[index]) ** 2))
    return total / max(n, 1)


EpochCallback = Callable[[int, float, float], None]


def _reset_lanes(state: list, keep: torch.Tensor) -> list:
    """Detach the carried state (truncated BPTT) and zero it in lanes starting a manoeuvre;
    an antisymmetric module carries k = rows / lanes copies of each lane."""
    out = []
    for h, c in state:
        k = keep.repeat(h.shape[1] // len(keep))[None, :, None]
        out.append((h.detach() * k, c.detach() * k))
    return out


def _sequence_epoch(
    module: nn.Module,
    train: SampleSet,
    y_rows: torch.Tensor,
    plan: ChunkPlan,
    per_epoch: int,
    optimiser: torch.optim.Optimizer,
    stop_at: float = math.inf,
) -> tuple[float, int]:
    """One epoch of truncated BPTT, cut short after the first step past `stop_at`
    (time.perf_counter()); returns the mean loss and the number of targets seen."""
    module.train()
    device = train.x.device
    rows, mask, fresh = plan.rows.to(device), plan.mask.to(device), plan.fresh.to(device)
    counts = plan.targets.tolist()
    running, seen = 0.0, 0
    state = None
    for t in range(len(rows)):
        if seen >= per_epoch:
            break
        if state is not None:
            state = _reset_lanes(state, (~fresh[t]).to(train.x.dtype))
        x = train.x[rows[t]]
        out, state = module.sequence(x, state)
        m = mask[t]
        n = counts[t]
        if n == 0:
            continue
        err = torch.where(m, out - y_rows[rows[t]], torch.zeros((), device=device))
        loss = torch.sum(err**2) / n
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        optimiser.step()
        running += float(loss.detach()) * n
        seen += n
        if time.perf_counter() >= stop_at:
            break
    return running / max(seen, 1), seen


def make_optimiser(module: nn.Module, config: TrainConfig) -> torch.optim.Optimizer:
    """Adam fused into one kernel over all parameters (torch >= 2.4 on CPU and CUDA), NAdam
    (no fused kernel) over foreach lists; both replace a Python loop over parameter tensors."""
    if config.optimiser == "adam":
        return torch.optim.Adam(module.parameters(), lr=config.lr, fused=True)
    return torch.optim.NAdam(module.parameters(), lr=config.lr, foreach=True)


def _window_epoch(
    module: nn.Module,
    train: SampleSet,
    order: torch.Generator,
    per_epoch: int,
    batch_size: int,
    optimiser: torch.optim.Optimizer,
    loss_fn: nn.Module,
    stop_at: float = math.inf,
) -> tuple[float, int]:
    """One epoch over random samples (an FFNN's rows, a window LSTM's windows), cut short
    after the first batch past `stop_at` (time.perf_counter()); returns the mean loss and the
    number of samples seen."""
    module.train()
    device = train.y.device
    index = torch.randperm(len(train), generator=order)[:per_epoch].to(device)
    # an FFNN's rows gathered once per epoch in the epoch's order: each batch is then a
    # contiguous slice, not a two-level gather
    rows = train.x[train.ends[index]] if train.window == 1 else None
    targets = train.y[index]
    running, seen = 0.0, 0
    for start in range(0, per_epoch, batch_size):
        batch = index[start : start + batch_size]
        inputs = rows[start : start + batch_size] if rows is not None else train.inputs(batch)
        optimiser.zero_grad(set_to_none=True)
        loss = loss_fn(module(inputs), targets[start : start + batch_size])
        loss.backward()
        optimiser.step()
        running += float(loss.detach()) * batch.numel()
        seen += batch.numel()
        if time.perf_counter() >= stop_at:
            break
    return running / max(seen, 1), seen


def train_network(
    spec: NetworkSpec,
    train: SampleSet,
    val: SampleSet,
    config: TrainConfig,
    on_epoch: EpochCallback | None = None,
    device: torch.device | str = "cpu",
    progress: bool = True,
    deadline: float | None = None,
) -> TrainResult:
    """Train from a seeded Xavier initialisation with MSE; early stopping on the validation
    loss restores the best epoch's weights. `on_epoch(epoch, train_loss, val_loss)` may raise
    (optuna.TrialPruned) to stop the run.

    Time limits: `config.max_seconds` of training and `deadline` (a time.perf_counter()
    value, e.g. a search's end) end the run at the first optimiser step past the earlier of
    the two. That epoch is cut short but still validated, so the run always returns a network
    whose loss is known (at least one step, one validation); `on_epoch` is not called for it,
    since a partial epoch is not the resource a pruner compares trials at. `timed_out` says
    the limit ended the run."""
    device = torch.device(device)
    torch.manual_seed(config.seed)  # initial weights and dropout masks
    module = build_module(spec).to(device)
    train = train.with_window(spec.window).to(device)
    val = val.with_window(spec.window).to(device)
    optimiser = make_optimiser(module, config)
    plateau = (
        None
        if config.lr_patience is None
        else torch.optim.lr_scheduler.ReduceLROnPlateau(
            optimiser, factor=0.5, patience=config.lr_patience
        )
    )
    loss_fn = nn.MSELoss()
    # the epoch order comes from its own generator (on the CPU, so CUDA draws the same order)
    order = torch.Generator().manual_seed(config.seed)
    n = len(train)
    per_epoch = min(n, config.epoch_samples) if config.epoch_samples else n
    sequence = spec.is_sequence
    if sequence:
        if train.segments is None or val.segments is None:
            raise ValueError("sequence training needs sample sets from build_samples")
        y_rows = torch.zeros(len(train.x), device=device)
        y_rows[train.ends] = train.y
        lanes = lanes_for(config.batch_size, spec.chunk_len)
    result = TrainResult(TrainedNetwork(spec, module), math.inf, -1, 0)
    best_state = copy.deepcopy(module.state_dict())
    stale = 0
    start_time = time.perf_counter()
    stop_at = math.inf if config.max_seconds is None else start_time + config.max_seconds
    if deadline is not None:
        stop_at = min(stop_at, deadline)
    bar = tqdm(
        total=config.max_epochs,
        desc=f"train {spec.name}",
        disable=None if progress else True,
        leave=False,
    )
    try:
        for epoch in range(config.max_epochs):
            if sequence:
                plan = plan_chunks(train.segments, spec.chunk_len, spec.warmup, lanes, order)
                train_loss, seen = _sequence_epoch(
                    module, train, y_rows, plan, per_epoch, optimiser, stop_at
                )
            else:
                train_loss, seen = _window_epoch(
                    module, train, order, per_epoch, config.batch_size, optimiser, loss_fn, stop_at
                )
            # cut short by the time limit: the epoch ends where the steps stopped
            cut = time.perf_counter() >= stop_at and seen < per_epoch
            val_loss = evaluate_loss(module, val, sequence)
            result.samples_seen += seen
            result.train_loss.append(train_loss)
            result.val_loss.append(val_loss)
            result.epochs = epoch + 1
            if not math.isfinite(train_loss) or not math.isfinite(val_loss):
                log.warning("%s: non-finite loss at epoch %d, stopping", spec.name, epoch)
                break
            if plateau is not None:
                plateau.step(val_loss)
            if val_loss < result.best_val_loss:
                result.best_val_loss, result.best_epoch, stale = val_loss, epoch, 0
                best_state = copy.deepcopy(module.state_dict())
            else:
                stale += 1
            bar.update(1)
            bar.set_postfix(train=f"{train_loss:.4f}", val=f"{val_loss:.4f}")
            if cut:
                result.timed_out = True
                break
            if on_epoch is not None:
                on_epoch(epoch, train_loss, val_loss)
            if stale >= config.patience and epoch + 1 >= config.min_epochs:
                result.stopped_early = True
                break
            if time.perf_counter() >= stop_at and epoch + 1 < config.max_epochs:
                result.timed_out = True
                break
    finally:
        bar.close()
        module.load_state_dict(best_state)
        module.eval()
        result.seconds = time.perf_counter() - start_time
    spec.training = {**config.to_dict(), "best_epoch": result.best_epoch, "epochs": result.epochs}
    return result
