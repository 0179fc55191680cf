"""Training throughput of the sideslip networks, and the LSTM activation choice.

Figures (medians of repeats, all in this process, on the CPU threads configure_torch gives):

- ``ffnn_train_samples_per_s``: the paper's FFNN (I1, 250-100, batch 1024) through
  pipeline.estimators.training (in-memory tensors, one gather per batch).
- ``ffnn_dataloader_samples_per_s`` and ``ffnn_speedup_vs_dataloader``: the baseline is a plain
  torch Dataset whose __getitem__ returns one sample, batched by a DataLoader (default collate,
  shuffle), with the same model, optimiser, loss, batch size and number of samples per epoch.
- ``rnn_train_samples_per_s``: the paper's LSTM (I1, 100-80, window 20, batch 256) with the
  fused nn.LSTM (tanh), windows as strided views.
- ``rnn_sigmoid_train_samples_per_s`` and ``rnn_sigmoid_slowdown``: the same with the paper's
  sigmoid second layer in the hand-written cell; ``rnn_sigmoid_val_loss_ratio``: its best
  validation loss over the fused tanh one's after the same training (below 1: sigmoid better).

    python -m bench.bench_networks
"""

from __future__ import annotations

import dataclasses
import json
import statistics
import time

import torch
from torch import nn
from torch.utils.data import DataLoader, Dataset

from pipeline.estimators import networks as nets
from pipeline.estimators import training

REPEATS = 3


class OneSampleDataset(Dataset):
    """The baseline: one (x, y) pair per __getitem__."""

    def __init__(self, x: torch.Tensor, y: torch.Tensor) -> None:
        self.x, self.y = x, y

    def __len__(self) -> int:
        return len(self.y)

    def __getitem__(self, i: int) -> tuple[torch.Tensor, torch.Tensor]:
        return self.x[i], self.y[i]


def _dataloader_epoch(spec: nets.NetworkSpec, samples: training.SampleSet, batch: int) -> float:
    torch.manual_seed(0)
    module = nets.build_module(spec)
    optimiser = torch.optim.Adam(module.parameters(), lr=8e-4)
    loss_fn = nn.MSELoss()
    x = samples.x[samples.ends]
    loader = DataLoader(
        OneSampleDataset(x, samples.y),
        batch_size=batch,
        shuffle=True,
        generator=torch.Generator().manual_seed(0),
    )
    module.train()
    start = time.perf_counter()
    for xb, yb in loader:
        optimiser.zero_grad(set_to_none=True)
        loss_fn(module(xb), yb).backward()
        optimiser.step()
    return len(samples) / (time.perf_counter() - start)


def _train(name: str, frames, epochs: int, epoch_samples: int | None, **spec_changes):
    spec = training.fit_spec(nets.paper_spec(name), frames[:-4])
    spec = dataclasses.replace(spec, **spec_changes)
    train = training.build_samples(frames[:-4], spec)
    # a small validation set: the figure is about the training loop
    val = training.build_samples(frames[-4:], spec).strided(10)
    base = training.PAPER_FFNN if spec.kind == "ffnn" else training.PAPER_LSTM
    config = dataclasses.replace(base, max_epochs=epochs, epoch_samples=epoch_samples)
    return training.train_network(spec, train, val, config, progress=False), train, spec


def run() -> dict[str, float]:
    nets.configure_torch()
    frames = training.toy_manoeuvres(44, 1500, seed=0, tyre_forces=False)  # 60k training

    ffnn, dataloader = [], []
    for _ in range(REPEATS):
        result, train, spec = _train("ffnn", frames, epochs=1, epoch_samples=None)
        ffnn.append(result.samples_per_s)
        dataloader.append(_dataloader_epoch(spec, train, 1024))

    rnn, rnn_sigmoid = [], []
    for _ in range(REPEATS):
        rnn.append(_train("rnn", frames, epochs=1, epoch_samples=8000)[0].samples_per_s)
        rnn_sigmoid.append(
            _train("rnn", frames, epochs=1, epoch_samples=4000, lstm_activation="sigmoid")[
                0
            ].samples_per_s
        )

    # accuracy of the two activations after the same (short) training
    tanh_fit = _train("rnn", frames, epochs=4, epoch_samples=6000)[0]
    sigmoid_fit = _train("rnn", frames, epochs=4, epoch_samples=6000, lstm_activation="sigmoid")[0]

    ffnn_s, dl_s = statistics.median(ffnn), statistics.median(dataloader)
    rnn_s, sig_s = statistics.median(rnn), statistics.median(rnn_sigmoid)
    return {
        "ffnn_train_samples_per_s": ffnn_s,
        "ffnn_dataloader_samples_per_s": dl_s,
        "ffnn_speedup_vs_dataloader": ffnn_s / dl_s,
        "rnn_train_samples_per_s": rnn_s,
        "rnn_sigmoid_train_samples_per_s": sig_s,
        "rnn_sigmoid_slowdown": rnn_s / sig_s,
        "rnn_tanh_best_val_loss": tanh_fit.best_val_loss,
        "rnn_sigmoid_best_val_loss": sigmoid_fit.best_val_loss,
        "rnn_sigmoid_val_loss_ratio": sigmoid_fit.best_val_loss / tanh_fit.best_val_loss,
        "torch_threads": float(torch.get_num_threads()),
    }


if __name__ == "__main__":
    print(json.dumps(run(), indent=2))
