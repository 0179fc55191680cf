"""Fast training of the sideslip networks: in-memory tensors, strided windows, early stopping.

All manoeuvres of a subset live in one tensor. Each manoeuvre is padded at its start with
``max_window - 1`` copies of its first sample (what ``predict`` does on a new log), so the
window ending at any sample is a slice of that tensor that never crosses into the previous
manoeuvre. A batch of windows is one gather from ``x.unfold(0, window, 1)``, a strided view:
no per-sample Python, no DataLoader.
"""

from __future__ import annotations

import copy
import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field

import numpy as np
import pandas as pd
import torch
from torch import nn
from tqdm import tqdm

from pipeline.estimators.networks import (
    NetworkSpec,
    TrainedNetwork,
    build_module,
    fit_normalisation,
    frame_inputs,
    normalise,
)
from pipeline.schema import REFERENCE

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
class SampleSet:
    """One subset's samples as tensors: padded inputs, standardised targets, window ends."""

    x: torch.Tensor  # (rows incl. padding, F) normalised inputs
    y: torch.Tensor  # (n,) standardised beta
    ends: torch.Tensor  # (n,) row of x holding each sample (its window's last row)
    max_window: int
    window: int = 1

    def __len__(self) -> int:
        return int(self.y.numel())

    def with_window(self, window: int) -> SampleSet:
        if not 1 <= window <= self.max_window:
            raise ValueError(f"window {window} outside 1..{self.max_window} of this sample set")
        return SampleSet(self.x, self.y, self.ends, self.max_window, window)

    def strided(self, stride: int) -> SampleSet:
        """Every stride-th sample (a cheaper, deterministic validation loss)."""
        if stride <= 1:
            return self
        keep = slice(None, None, stride)
        return SampleSet(self.x, self.y[keep], self.ends[keep], self.max_window, self.window)

    def inputs(self, index: torch.Tensor) -> torch.Tensor:
        """(B, F) rows for window 1, else (B, window, F) windows, gathered in one indexing op."""
        rows = self.ends[index]
        if self.window == 1:
            return self.x[rows]
        view = self.x.unfold(0, self.window, 1)  # (rows - window + 1, F, window), no copy
        return view[rows - (self.window - 1)].transpose(1, 2)

    def to(self, device: torch.device | str) -> SampleSet:
        return SampleSet(
            self.x.to(device), self.y.to(device), self.ends.to(device), self.max_window, self.window
        )


def build_samples(
    frames: Sequence[pd.DataFrame],
    spec: NetworkSpec,
    max_window: int | None = None,
    sources: Sequence[str] | None = None,
) -> SampleSet:
    """Tensors of low-passed frames, normalised with the spec's (training) ranges."""
    max_window = max(max_window or spec.window, spec.window)
    pad = max_window - 1
    xs, ys, ends = [], [], []
    offset = 0
    for k, frame in enumerate(frames):
        source = sources[k] if sources else f"manoeuvre {k}"
        x = normalise(frame_inputs(frame, spec.inputs, source), spec)
        beta = frame[REFERENCE].to_numpy(dtype=np.float64)
        if np.isnan(beta).any():
            raise ValueError(f"{source}: beta has NaN samples; the split must be cleaned")
        if pad:
            x = np.concatenate([np.repeat(x[:1], pad, axis=0), x])
        xs.append(x)
        ys.append(((beta - spec.y_mean) / spec.y_std).astype(np.float32))
        ends.append(offset + pad + np.arange(len(beta)))
        offset += len(x)
    return SampleSet(
        torch.from_numpy(np.concatenate(xs)),
        torch.from_numpy(np.concatenate(ys)),
        torch.from_numpy(np.concatenate(ends)),
        max_window,
        spec.window,
    )


def fit_spec(spec: NetworkSpec, train_frames: Sequence[pd.DataFrame]) -> NetworkSpec:
    """A copy of `spec` with the normalisation fitted on the training frames only."""
    x_min, x_max, y_mean, y_std = fit_normalisation(train_frames, spec.inputs)
    out = copy.deepcopy(spec)
    out.x_min, out.x_max, out.y_mean, out.y_std = x_min, x_max, y_mean, y_std
    return out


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

    @property
    def samples_per_s(self) -> float:
        return self.samples_seen / self.seconds if self.seconds > 0 else float("nan")


@torch.no_grad()
def evaluate_loss(module: nn.Module, samples: SampleSet) -> float:
    """Mean squared error (standardised units) over a sample set, in eval mode."""
    module.eval()
    total = 0.0
    n = len(samples)
    device = samples.y.device
    for start in range(0, n, EVAL_CHUNK):
        index = torch.arange(start, min(start + EVAL_CHUNK, n), device=device)
        pred = module(samples.inputs(index))
        total += float(torch.sum((pred - samples.y[index]) ** 2))
    return total / max(n, 1)


EpochCallback = Callable[[int, float, float], None]


def train_network(
    spec: NetworkSpec,
    train: SampleSet,
    val: SampleSet,
    config: TrainConfig,
    on_epoch: EpochCallback | None = None,
    device: torch.device | str = "cpu",
    progress: bool = True,
) -> TrainResult:
    """Train from a seeded Xavier initialisation with MSE; early stopping on the validation
    loss restores the best epoch's weights. `on_epoch(epoch, train_loss, val_loss)` may raise
    (optuna.TrialPruned) to stop the run."""
    device = torch.device(device)
    torch.manual_seed(config.seed)  # initial weights and dropout masks
    module = build_module(spec).to(device)
    train = train.with_window(spec.window).to(device)
    val = val.with_window(spec.window).to(device)
    if config.optimiser == "adam":
        optimiser = torch.optim.Adam(module.parameters(), lr=config.lr)
    else:
        optimiser = torch.optim.NAdam(module.parameters(), lr=config.lr)
    loss_fn = nn.MSELoss()
    # the epoch order comes from its own generator (on the CPU, so CUDA draws the same order)
    order = torch.Generator().manual_seed(config.seed)
    n = len(train)
    per_epoch = min(n, config.epoch_samples) if config.epoch_samples else n
    result = TrainResult(TrainedNetwork(spec, module), math.inf, -1, 0)
    best_state = copy.deepcopy(module.state_dict())
    stale = 0
    start_time = time.perf_counter()
    bar = tqdm(
        total=config.max_epochs,
        desc=f"train {spec.name}",
        disable=None if progress else True,
        leave=False,
    )
    try:
        for epoch in range(config.max_epochs):
            module.train()
            index = torch.randperm(n, generator=order)[:per_epoch].to(device)
            running = 0.0
            for start in range(0, per_epoch, config.batch_size):
                batch = index[start : start + config.batch_size]
                optimiser.zero_grad(set_to_none=True)
                loss = loss_fn(module(train.inputs(batch)), train.y[batch])
                loss.backward()
                optimiser.step()
                running += float(loss.detach()) * batch.numel()
            train_loss = running / per_epoch
            val_loss = evaluate_loss(module, val)
            result.samples_seen += per_epoch
            result.train_loss.append(train_loss)
            result.val_loss.append(val_loss)
            result.epochs = epoch + 1
            if not math.isfinite(train_loss) or not math.isfinite(val_loss):
                log.warning("%s: non-finite loss at epoch %d, stopping", spec.name, epoch)
                break
            if val_loss < result.best_val_loss:
                result.best_val_loss, result.best_epoch, stale = val_loss, epoch, 0
                best_state = copy.deepcopy(module.state_dict())
            else:
                stale += 1
            bar.update(1)
            bar.set_postfix(train=f"{train_loss:.4f}", val=f"{val_loss:.4f}")
            if on_epoch is not None:
                on_epoch(epoch, train_loss, val_loss)
            if stale >= config.patience:
                result.stopped_early = True
                break
    finally:
        bar.close()
        module.load_state_dict(best_state)
        module.eval()
        result.seconds = time.perf_counter() - start_time
    spec.training = {**config.to_dict(), "best_epoch": result.best_epoch, "epochs": result.epochs}
    return result


def toy_manoeuvres(
    n_manoeuvres: int, n_samples: int, seed: int = 0, tyre_forces: bool = True
) -> list[pd.DataFrame]:
    """Small synthetic manoeuvres for tests and benchmarks when no dataset is at hand.

    Smooth random steering through a steady-state single-track response; beta lags the
    steering (so the window carries information) and saturates at high lateral acceleration
    (so the non-linear region differs). Not a vehicle simulation: pipeline/sim is.
    """
    from pipeline.schema import DT, WHEEL_FORCES

    rng = np.random.default_rng(seed)
    frames = []
    t = np.arange(n_samples) * DT
    for _ in range(n_manoeuvres):
        vx = rng.uniform(12.0, 30.0) + 2.0 * np.sin(2 * np.pi * rng.uniform(0.02, 0.1) * t)
        delta = np.zeros(n_samples)
        for _ in range(3):
            delta += rng.uniform(0.005, 0.03) * np.sin(
                2 * np.pi * rng.uniform(0.1, 1.0) * t + rng.uniform(0, 2 * np.pi)
            )
        yaw_rate = vx * delta / (2.9 + 0.002 * vx**2)
        ay = vx * yaw_rate
        ax = np.gradient(vx, DT)
        # first-order lag of the steering: beta depends on the recent past, not only the present
        lagged = np.zeros(n_samples)
        alpha = DT / 0.15
        for k in range(1, n_samples):
            lagged[k] = lagged[k - 1] + alpha * (delta[k] - lagged[k - 1])
        beta = 0.3 * lagged - 0.004 * np.tanh(ay / 5.0) * np.abs(ay)
        frame = pd.DataFrame(
            {"t": t, "vx": vx, "ax": ax, "ay": ay, "yaw_rate": yaw_rate, "delta": delta}
        )
        if tyre_forces:
            for column in WHEEL_FORCES:
                axis = column[1]
                base = {"x": 200.0 * ax, "y": 450.0 * ay, "z": 4500.0 + 120.0 * ay}[axis]
                frame[column] = base + rng.normal(0.0, 20.0, n_samples)
        frame[REFERENCE] = beta + rng.normal(0.0, 1e-4, n_samples)
        frames.append(frame)
    return frames
