"""Training throughput of the sideslip networks, the LSTM's two modes, and the activation choice.

Figures (the throughputs and their ratios: medians of ``repeats``, default 3, with their min
and max, all in this process, on the torch threads configure_torch gives; one thread when the
load exceeds the cores; the machine is shared, so each figure's load_1min in bench.json is the
highest load seen before a repeat; a ratio is taken per repeat, its two sides timed in turn):

- ``ffnn_train_samples_per_s``: the paper's FFNN (I1, 250-100, batch 1024, dropout 0.2) through
  pipeline.estimators.training (FastDropout, fused Adam, the epoch's rows gathered once).
- ``ffnn_legacy_train_samples_per_s`` and ``ffnn_speedup_vs_legacy``: the named baseline is the
  loop training.py ran before (nn.Dropout's Bernoulli masks, Adam's per-tensor Python loop, a
  two-level gather per batch), same model, data, batch and samples.
- ``ffnn_dataloader_samples_per_s`` and ``ffnn_speedup_vs_dataloader``: a torch Dataset whose
  __getitem__ returns one sample, batched by a DataLoader (the older baseline).
- ``lstm_train_targets_per_s``: the paper's LSTM (I1, 100-80) in sequence mode (stateful
  truncated BPTT, chunk_len 200, warm-up 20, batch 2048 targets = 10 lanes): targets (samples
  with a loss) per second; ``lstm_wide_train_targets_per_s`` the same network at the search's
  widest batch (4096 targets a step in 82 lanes of chunk_len 50), what the throughput of a
  sequence trial ranges up to. ``lstm_window_train_targets_per_s``: the same network in the
  paper's window mode (window 20, batch 256): one target per window. ``lstm_sequence_speedup``: their
  ratio. ``rnn_train_samples_per_s`` is the window figure under its old name.
- ``lstm_sequence_val_loss`` and ``lstm_window_val_loss``: the best validation MSE (standardised
  units, whole validation manoeuvres) of each mode after the same wall-clock training
  (``lstm_equal_time_s``), from the same seed; ``lstm_sequence_val_loss_ratio`` their ratio
  (below 1: sequence better).
- ``rnn_sigmoid_*``: the paper's sigmoid second layer (hand-written cell) against the fused tanh
  LSTM, window mode.

The data: the default data set's training and validation manoeuvres when ``data/filtered`` and
``data/split.json`` exist (``bench_networks_data`` says which), else toy manoeuvres.

    python -m bench bench_networks
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from pathlib import Path

import pandas as pd
import torch
from torch import nn
from torch.utils.data import DataLoader, Dataset

from bench.measure import REPEATS, Figure, load_1min, plain, ratio, repeat
from pipeline.estimators import networks as nets
from pipeline.estimators import sample_sets, toy_data, training

FFNN_SAMPLES = 100_000  # per timed epoch
LSTM_TARGETS = 40_000  # per timed sequence epoch
WINDOW_SAMPLES = 6_000  # per timed window epoch
EQUAL_TIME_S = 60.0
SEQUENCE_BATCH = 2048
# the search's widest sequence batch: 4096 targets a step in 82 lanes of 50 samples
WIDE_BATCH, WIDE_CHUNK = 4096, 50


class OneSampleDataset(Dataset):
    """The older baseline: one (x, y) pair per __getitem__."""

    def __init__(self, x: torch.Tensor, y: torch.Tensor) -> None:
        self.x, self.y = x, y

    def __len__(self) -> int:
        return len(self.y)

    def __getitem__(self, i: int) -> tuple[torch.Tensor, torch.Tensor]:
        return self.x[i], self.y[i]


def _legacy_module(spec: nets.NetworkSpec) -> nn.Module:
    """The module with torch's own nn.Dropout back in place of FastDropout."""
    module = nets.build_module(spec)
    for parent in module.modules():
        for name, child in parent.named_children():
            if isinstance(child, nets.FastDropout):
                setattr(parent, name, nn.Dropout(child.p))
    return module


def _legacy_epoch(spec: nets.NetworkSpec, samples: sample_sets.SampleSet, n: int) -> float:
    """training.py's FFNN epoch before this change, kept as the named baseline."""
    torch.manual_seed(0)
    module = _legacy_module(spec)
    optimiser = torch.optim.Adam(module.parameters(), lr=8e-4, foreach=False)
    loss_fn = nn.MSELoss()
    index = torch.randperm(len(samples), generator=torch.Generator().manual_seed(0))[:n]
    module.train()
    start = time.perf_counter()
    for s in range(0, n, 1024):
        batch = index[s : s + 1024]
        optimiser.zero_grad(set_to_none=True)
        loss_fn(module(samples.inputs(batch)), samples.y[batch]).backward()
        optimiser.step()
    return n / (time.perf_counter() - start)


def _dataloader_epoch(spec: nets.NetworkSpec, samples: sample_sets.SampleSet, n: int) -> float:
    torch.manual_seed(0)
    module = _legacy_module(spec)
    optimiser = torch.optim.Adam(module.parameters(), lr=8e-4)
    loss_fn = nn.MSELoss()
    rows = samples.x[samples.ends[:n]]
    loader = DataLoader(
        OneSampleDataset(rows, samples.y[:n]),
        batch_size=1024,
        shuffle=True,
        generator=torch.Generator().manual_seed(0),
    )
    module.train()
    start = time.perf_counter()
    for xb, yb in loader:
        optimiser.zero_grad(set_to_none=True)
        loss_fn(module(xb), yb).backward()
        optimiser.step()
    return n / (time.perf_counter() - start)


def _data() -> tuple[list[pd.DataFrame], list[pd.DataFrame], str]:
    data, split = Path("data/filtered"), Path("data/split.json")
    if (data / "manifest.parquet").exists() and split.exists():
        from pipeline.io.canonical import read_dataset, read_split

        parts = read_split(split)
        train = [m.data for m in read_dataset(data, parts["train"])]
        val = [m.data for m in read_dataset(data, parts["val"])]
        return train, val, f"default data: {len(train)} training, {len(val)} val manoeuvres"
    frames = toy_data.toy_manoeuvres(44, 1500, seed=0, tyre_forces=False)
    return frames[:-4], frames[-4:], "toy manoeuvres (no data/filtered)"


class _Spec:
    """Specs, sample sets and configs of the runs, fitted once on the training frames."""

    def __init__(self, train: list[pd.DataFrame], val: list[pd.DataFrame]) -> None:
        self.ffnn = sample_sets.fit_spec(nets.paper_spec("ffnn"), train)
        self.ffnn_train = sample_sets.build_samples(train, self.ffnn)
        self.ffnn_val = sample_sets.build_samples(val, self.ffnn).strided(20)
        window = sample_sets.fit_spec(nets.paper_spec("rnn"), train)
        self.window = dataclasses.replace(window, lstm_mode="window")
        self.sequence = dataclasses.replace(window, lstm_mode="sequence")
        self.lstm_train = sample_sets.build_samples(train, self.window)
        self.lstm_val = sample_sets.build_samples(val, self.window)


def _fit(spec, train, val, base, **config) -> training.TrainResult:
    return training.train_network(
        spec, train, val, dataclasses.replace(base, **config), progress=False
    )


def run(repeats: int = REPEATS) -> dict[str, Figure | float | str]:
    # oversubscribed (the machine is shared): two torch threads then spin against each other
    # and run several times slower than one
    nets.configure_torch(1 if load_1min() > (os.cpu_count() or 1) else None)
    figures: dict[str, Figure | float | str] = {}
    train, val, note = _data()
    figures["bench_networks_data"] = note
    s = _Spec(train, val)
    tiny_val = s.ffnn_val.strided(50)

    n = min(FFNN_SAMPLES, len(s.ffnn_train))

    def ffnn_repeat() -> dict[str, float]:
        result = _fit(
            s.ffnn, s.ffnn_train, tiny_val, training.PAPER_FFNN, max_epochs=1, epoch_samples=n
        )
        return {
            "ffnn": result.samples_seen / result.seconds,
            "legacy": _legacy_epoch(s.ffnn, s.ffnn_train, n),
            "loader": _dataloader_epoch(s.ffnn, s.ffnn_train, min(n, 30_000)),
        }

    ffnn = repeat(ffnn_repeat, repeats)
    figures |= {
        "ffnn_train_samples_per_s": ffnn["ffnn"],
        "ffnn_legacy_train_samples_per_s": ffnn["legacy"],
        "ffnn_speedup_vs_legacy": ratio(ffnn["ffnn"], ffnn["legacy"]),
        "ffnn_dataloader_samples_per_s": ffnn["loader"],
        "ffnn_speedup_vs_dataloader": ratio(ffnn["ffnn"], ffnn["loader"]),
    }

    # the validation loss is not part of these timings: one short manoeuvre set
    lstm_val_small = sample_sets.build_samples(val[:1], s.window)

    def lstm_repeat() -> dict[str, float]:
        seq = _fit(
            s.sequence,
            s.lstm_train,
            lstm_val_small,
            training.PAPER_LSTM,
            max_epochs=1,
            epoch_samples=LSTM_TARGETS,
            batch_size=SEQUENCE_BATCH,
        )
        win = _fit(
            s.window,
            s.lstm_train,
            lstm_val_small.strided(100),
            training.PAPER_LSTM,
            max_epochs=1,
            epoch_samples=WINDOW_SAMPLES,
        )
        sig = _fit(
            dataclasses.replace(s.window, lstm_activation="sigmoid"),
            s.lstm_train,
            lstm_val_small.strided(100),
            training.PAPER_LSTM,
            max_epochs=1,
            epoch_samples=WINDOW_SAMPLES // 2,
        )
        wide = _fit(
            dataclasses.replace(s.sequence, chunk_len=WIDE_CHUNK),
            s.lstm_train,
            lstm_val_small,
            training.PAPER_LSTM,
            max_epochs=1,
            epoch_samples=LSTM_TARGETS,
            batch_size=WIDE_BATCH,
        )
        return {
            "sequence": seq.samples_seen / seq.seconds,
            "wide": wide.samples_seen / wide.seconds,
            "window": win.samples_seen / win.seconds,
            "sigmoid": sig.samples_seen / sig.seconds,
        }

    lstm = repeat(lstm_repeat, repeats)
    figures |= {
        "lstm_train_targets_per_s": lstm["sequence"],
        "lstm_wide_train_targets_per_s": lstm["wide"],
        "lstm_window_train_targets_per_s": lstm["window"],
        "lstm_sequence_speedup": ratio(lstm["sequence"], lstm["window"]),
        "rnn_train_samples_per_s": lstm["window"],
        "rnn_sigmoid_train_samples_per_s": lstm["sigmoid"],
        "rnn_sigmoid_slowdown": ratio(lstm["window"], lstm["sigmoid"]),
    }

    # equal wall-clock: each mode trains for EQUAL_TIME_S (small epochs, so the stop is close)
    figures["lstm_equal_time_s"] = EQUAL_TIME_S
    val_stride = max(1, len(s.lstm_val) // 20_000)
    for mode, spec, config in (
        ("sequence", s.sequence, {"batch_size": SEQUENCE_BATCH, "epoch_samples": 100_000}),
        ("window", s.window, {"epoch_samples": 10_000}),
    ):
        result = _fit(
            spec,
            s.lstm_train,
            s.lstm_val.strided(val_stride),
            training.PAPER_LSTM,
            max_epochs=10_000,
            patience=10_000,
            max_seconds=EQUAL_TIME_S,
            **config,
        )
        figures[f"lstm_{mode}_val_loss"] = result.best_val_loss
        figures[f"lstm_{mode}_epochs"] = float(result.epochs)
    figures["lstm_sequence_val_loss_ratio"] = (
        figures["lstm_sequence_val_loss"] / figures["lstm_window_val_loss"]  # type: ignore[operator]
    )
    figures["torch_threads"] = float(torch.get_num_threads())
    # the equal-time losses are recorded once (not timings); a diverged one is NaN in bench.json
    return {
        k: (v if not isinstance(v, float) or math.isfinite(v) else float("nan"))
        for k, v in figures.items()
    }


if __name__ == "__main__":
    print(json.dumps(plain(run()), indent=2))
