"""A network's specification (what spec.json holds), the module it builds, and how a frame
becomes the normalised inputs the module sees."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import pandas as pd
import torch
from torch import nn

from pipeline.estimators.networks.mirror import Antisymmetric, mirror_raw
from pipeline.estimators.networks.modules import FFNN, LSTMNet
from pipeline.estimators.networks.variants import (
    INPUT_SETS,
    KINDS,
    PAPER_DROPOUT,
    PAPER_HIDDEN,
    PAPER_WINDOW,
    variant,
)
from pipeline.schema import REFERENCE, DataError
from pipeline.signal import LowPass

SPEC_FORMAT = 1
LSTM_MODES = ("sequence", "window")


@dataclass
class NetworkSpec:
    """Everything needed to rebuild a trained network and feed it a new log."""

    name: str
    kind: str
    input_set: str
    hidden: list[int]
    dropout: float = PAPER_DROPOUT
    window: int = 1
    lstm_activation: str = "tanh"
    # LSTM only: "sequence" trains statefully over contiguous chunks of a manoeuvre (TBPTT,
    # chunk_len samples per chunk, no loss on the first `warmup` samples after a state reset)
    # and predicts by carrying (h, c) through the manoeuvre; "window" is the paper's: each
    # target from its own window of `window` samples. spec.json files written before these
    # fields existed load as window mode (from_dict).
    lstm_mode: str = "sequence"
    chunk_len: int = 200
    warmup: int = 20
    # beta(x) = (f(x) - f(Sx)) / 2 under the left-right mirror S (Antisymmetric)
    antisymmetric: bool = False
    x_min: list[float] = field(default_factory=list)
    x_max: list[float] = field(default_factory=list)
    y_mean: float = 0.0
    y_std: float = 1.0
    lowpass: dict[str, Any] = field(default_factory=lambda: LowPass().to_dict())
    training: dict[str, Any] = field(default_factory=dict)
    # filled by pipeline.estimators.uncertainty.calibrate_uncertainty; empty: beta_std is NaN
    # (spec.json files written before this field load with it empty)
    uncertainty: dict[str, Any] = field(default_factory=dict)
    format: int = SPEC_FORMAT

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"network kind '{self.kind}' is not one of {KINDS}")
        if self.input_set not in INPUT_SETS:
            raise ValueError(f"input set '{self.input_set}' is not one of {tuple(INPUT_SETS)}")
        if self.kind == "ffnn" and self.window != 1:
            raise ValueError("a feed-forward network sees one sample: window must be 1")
        if self.window < 1 or not self.hidden:
            raise ValueError("window must be >= 1 and at least one hidden layer is needed")
        if self.lstm_mode not in LSTM_MODES:
            raise ValueError(f"lstm_mode '{self.lstm_mode}' is not one of {LSTM_MODES}")
        if self.chunk_len < 2 or not 0 <= self.warmup < self.chunk_len:
            raise ValueError(
                f"chunk_len {self.chunk_len} must be >= 2 and warmup {self.warmup} in "
                "0..chunk_len-1"
            )

    @property
    def is_sequence(self) -> bool:
        """An LSTM trained and run statefully over whole manoeuvres (not on windows)."""
        return self.kind == "lstm" and self.lstm_mode == "sequence"

    @property
    def inputs(self) -> tuple[str, ...]:
        return INPUT_SETS[self.input_set]

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> NetworkSpec:
        if data.get("format") != SPEC_FORMAT:
            raise ValueError(f"network spec format {data.get('format')} != {SPEC_FORMAT}")
        # written before sequence training: those LSTMs are window models
        return cls(**{"lstm_mode": "window", **data})


def build_module(spec: NetworkSpec) -> nn.Module:
    """The untrained module of a spec; an antisymmetric one takes the spec's normalisation,
    so build it from a fitted spec."""
    n_inputs = len(spec.inputs)
    if spec.kind == "ffnn":
        module: nn.Module = FFNN(n_inputs, spec.hidden, spec.dropout)
    else:
        module = LSTMNet(n_inputs, spec.hidden, spec.dropout, spec.lstm_activation)
    return Antisymmetric(module, spec) if spec.antisymmetric else module


def fit_normalisation(
    frames: Sequence[pd.DataFrame], inputs: Sequence[str], mirror: bool = False
) -> tuple[list[float], list[float], float, float]:
    """Min-max ranges of the inputs and mean/std of beta over the training frames.

    `mirror`: the statistics of the training frames together with their mirror images (the
    antisymmetric network's): odd channels get a range symmetric about 0, left/right partners
    the same range, and beta mean 0 and its RMS as std."""
    x = np.concatenate([frame_inputs(f, inputs) for f in frames])
    y = np.concatenate([f[REFERENCE].to_numpy(dtype=float) for f in frames])
    if mirror:
        x = np.concatenate([x, mirror_raw(x, inputs)])
        y = np.concatenate([y, -y])
    x_min, x_max = x.min(axis=0), x.max(axis=0)
    y_mean = 0.0 if mirror else float(y.mean())
    y_std = float(np.sqrt(np.mean(y**2))) if mirror else float(y.std())
    return x_min.tolist(), x_max.tolist(), y_mean, y_std if y_std > 0 else 1.0


def frame_inputs(frame: pd.DataFrame, inputs: Sequence[str], source: str = "frame") -> np.ndarray:
    """The input channels as an (n, F) float array; fails naming the channel that is missing."""
    for column in inputs:
        if column not in frame.columns:
            raise DataError(source, column, "input channel missing for this network")
        if frame[column].isna().any():
            raise DataError(source, column, f"{int(frame[column].isna().sum())} NaN samples")
    return frame.loc[:, list(inputs)].to_numpy(dtype=np.float64)


def normalise(x: np.ndarray, spec: NetworkSpec) -> np.ndarray:
    """Min-max to [0, 1] with the training range; a constant channel maps to 0."""
    x_min = np.asarray(spec.x_min)
    span = np.asarray(spec.x_max) - x_min
    span = np.where(span > 0, span, 1.0)
    return ((x - x_min) / span).astype(np.float32)


def padded_windows(x: torch.Tensor, window: int) -> torch.Tensor:
    """(n, F) -> (n, window, F) windows ending at each sample, a strided view of one manoeuvre
    padded at its start by repeating the first sample."""
    if window == 1:
        return x.unsqueeze(1)
    pad = x[:1].expand(window - 1, -1)
    return torch.cat([pad, x]).unfold(0, window, 1).transpose(1, 2)


def paper_spec(name: str, lowpass: LowPass | None = None) -> NetworkSpec:
    """The paper's architecture for an estimator (normalisation still to be fitted)."""
    v = variant(name)
    return NetworkSpec(
        name=name,
        kind=v.kind,
        input_set=v.input_set,
        hidden=list(PAPER_HIDDEN[name]),
        dropout=PAPER_DROPOUT,
        window=PAPER_WINDOW if v.kind == "lstm" else 1,
        lowpass=(lowpass or LowPass()).to_dict(),
    )
