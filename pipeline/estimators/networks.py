"""Data-driven sideslip estimators (paper section 3): a feed-forward network and an LSTM.

Four estimators differ only by configuration: ``ffnn`` and ``rnn`` read input set I1 (vx, ax,
ay, yaw_rate, delta), ``ffnn_tyre`` and ``rnn_tyre`` read I2 (I1 plus the 12 wheel forces).
Inputs are min-max normalised to [0, 1] with the training set's range; the target beta is
standardised with the training set's mean and standard deviation (beta in radians is ~0.05,
and an MSE on that scale makes Xavier-initialised outputs start orders of magnitude off).

A trained network is a folder ``models/networks/<name>/`` with ``spec.json`` (architecture,
input set, normalisation, the LowPass spec, the window) and ``weights.pt`` (the state dict).
``predict`` takes a cleaned, unfiltered canonical frame and applies the stored low-pass itself,
so a new log is seen exactly as the training data was.

``beta_std`` is NaN unless the spec carries an uncertainty calibration
(pipeline/estimators/uncertainty.py): then it is the spread of seeded MC-dropout passes, scaled
and floored as fitted on the validation set. ``beta_hat`` is always the eval-mode forward pass.
"""

from __future__ import annotations

import json
import os
from collections import deque
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch
from torch import nn

from pipeline.estimators.catalogue import NOT_APPLICABLE_FILE, NotApplicableError
from pipeline.schema import IMU, REFERENCE, SAMPLE_RATE_HZ, WHEEL_FORCES, DataError
from pipeline.signal import LowPass, lowpass_frame

SPEC_FILE = "spec.json"
WEIGHTS_FILE = "weights.pt"
SPEC_FORMAT = 1

# What a tuned UKF adds to a hybrid network's inputs (pipeline/estimators/hybrids.py): its
# beta, the beta standard deviation from its covariance and its innovations (measurement minus
# the prior's predicted measurement), all computed causally on the cleaned log.
UKF_FEATURES_Y1 = ("ukf_beta", "ukf_beta_std", "ukf_innov_ay", "ukf_innov_yaw_rate")
UKF_FEATURES_Y2 = (*UKF_FEATURES_Y1, "ukf_innov_fy_front", "ukf_innov_fy_rear")

INPUT_SETS: dict[str, tuple[str, ...]] = {
    "I1": IMU,
    "I2": (*IMU, *WHEEL_FORCES),
    "I1U": (*IMU, *UKF_FEATURES_Y1),
    "I2U": (*IMU, *WHEEL_FORCES, *UKF_FEATURES_Y2),
}
KINDS = ("ffnn", "lstm")
LSTM_MODES = ("sequence", "window")
LSTM_ACTIVATIONS = ("tanh", "sigmoid")


@dataclass(frozen=True)
class Variant:
    """What distinguishes the four estimators: network kind and input set."""

    kind: str
    input_set: str

    @property
    def inputs(self) -> tuple[str, ...]:
        return INPUT_SETS[self.input_set]

    @property
    def needs_tyre_forces(self) -> bool:
        return self.input_set.startswith("I2")


VARIANTS: dict[str, Variant] = {
    "ffnn": Variant("ffnn", "I1"),
    "ffnn_tyre": Variant("ffnn", "I2"),
    "rnn": Variant("lstm", "I1"),
    "rnn_tyre": Variant("lstm", "I2"),
}
# the UKF-informed networks of the hybrid estimators: searched like the others, trained on
# inputs that include the UKF's features
HYBRID_VARIANTS: dict[str, Variant] = {
    "hybrid": Variant("ffnn", "I1U"),
    "hybrid_tyre": Variant("ffnn", "I2U"),
}

# Paper section 3. The window is 0.20 s at 100 Hz.
PAPER_HIDDEN: dict[str, tuple[int, ...]] = {
    "ffnn": (250, 100),
    "ffnn_tyre": (150, 50),
    "rnn": (100, 80),
    "rnn_tyre": (100, 50),
    # no paper architecture: the hybrids start from the FFNN of the same measurement set
    "hybrid": (250, 100),
    "hybrid_tyre": (150, 50),
}
PAPER_WINDOW = int(round(0.20 * SAMPLE_RATE_HZ))
PAPER_DROPOUT = 0.2


def variant(name: str) -> Variant:
    known = {**VARIANTS, **HYBRID_VARIANTS}
    if name not in known:
        raise ValueError(f"unknown network '{name}'; known: {tuple(known)}")
    return known[name]


# --------------------------------------------------------------------------------------------
# modules


def _xavier(module: nn.Module) -> None:
    """Xavier (Glorot) uniform weights and zero biases, as Keras' default the paper used; the
    LSTM forget-gate bias starts at 1 (Keras' unit_forget_bias) so early gradients flow."""
    for name, param in module.named_parameters():
        if param.dim() >= 2:
            nn.init.xavier_uniform_(param)
        else:
            nn.init.zeros_(param)
            if name.endswith("bias_ih_l0"):
                hidden = param.numel() // 4
                with torch.no_grad():
                    param[hidden : 2 * hidden] = 1.0


class FastDropout(nn.Dropout):
    """nn.Dropout (same scaling, the same module type for DropoutPasses' hooks) with its
    masks drawn as 16-bit random integers, four from each 64-bit draw of the default
    generator: measured on this CPU, torch's per-element Bernoulli draws cost ~6x the matrix
    products of an FFNN training step, these ~1x. The keep probability is quantised to 1/65536."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training or self.p == 0.0:
            return x
        if self.p >= 1.0:
            return x * 0.0
        n = x.numel()
        # the full int64 range, so every 16-bit lane is uniform
        words = torch.empty((n + 3) // 4, dtype=torch.int64, device=x.device)
        lanes = words.random_(-(2**63), None).view(torch.int16)[:n].view(x.shape)
        threshold = -32768 + round((1.0 - self.p) * 65536)
        mask = torch.lt(lanes.to(x.dtype), threshold, out=torch.empty_like(x))
        return x * mask.mul_(1.0 / (1.0 - self.p))


class FFNN(nn.Module):
    """Dense ReLU layers with dropout, one linear output (standardised beta)."""

    def __init__(self, n_inputs: int, hidden: Sequence[int], dropout: float) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        width = n_inputs
        for units in hidden:
            layers += [nn.Linear(width, units), nn.ReLU(), FastDropout(dropout)]
            width = units
        layers.append(nn.Linear(width, 1))
        self.net = nn.Sequential(*layers)
        _xavier(self)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x).squeeze(-1)


class ActivationLSTM(nn.Module):
    """An LSTM layer whose cell and output activation is chosen (Keras' ``activation=``).

    PyTorch's fused nn.LSTM hard-codes tanh; the paper's second layer uses a sigmoid. The input
    projection of all steps is one matrix product; only the recurrence loops over the window.
    Same parameter names and gate order (i, f, g, o) as nn.LSTM.
    """

    def __init__(self, input_size: int, hidden_size: int, activation: str = "sigmoid") -> None:
        super().__init__()
        if activation not in LSTM_ACTIVATIONS:
            raise ValueError(f"LSTM activation '{activation}' is not one of {LSTM_ACTIVATIONS}")
        self.hidden_size = hidden_size
        self.activation = activation
        self.weight_ih_l0 = nn.Parameter(torch.empty(4 * hidden_size, input_size))
        self.weight_hh_l0 = nn.Parameter(torch.empty(4 * hidden_size, hidden_size))
        self.bias_ih_l0 = nn.Parameter(torch.empty(4 * hidden_size))
        self.bias_hh_l0 = nn.Parameter(torch.empty(4 * hidden_size))

    def forward(
        self, x: torch.Tensor, state: tuple[torch.Tensor, torch.Tensor] | None = None
    ) -> tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:
        """(B, T, F) -> outputs (B, T, H) and the last (h, c), each (1, B, H) as nn.LSTM's."""
        act = torch.sigmoid if self.activation == "sigmoid" else torch.tanh
        batch, steps, _ = x.shape
        projected = torch.nn.functional.linear(
            x, self.weight_ih_l0, self.bias_ih_l0 + self.bias_hh_l0
        )
        if state is None:
            h = x.new_zeros(batch, self.hidden_size)
            c = x.new_zeros(batch, self.hidden_size)
        else:
            h, c = state[0][0], state[1][0]
        outputs = []
        for step in range(steps):
            gates = projected[:, step] + h @ self.weight_hh_l0.t()
            i, f, g, o = gates.chunk(4, dim=1)
            c = torch.sigmoid(f) * c + torch.sigmoid(i) * act(g)
            h = torch.sigmoid(o) * act(c)
            outputs.append(h)
        return torch.stack(outputs, dim=1), (h[None], c[None])


class LSTMNet(nn.Module):
    """Stacked LSTM layers of the given widths; the last step's state feeds a linear output.

    ``last_activation`` is the activation of the last LSTM layer: "tanh" uses the fused
    nn.LSTM, "sigmoid" the paper's (Keras) choice in a hand-written cell (docs/networks.md).
    """

    def __init__(
        self,
        n_inputs: int,
        hidden: Sequence[int],
        dropout: float,
        last_activation: str = "tanh",
    ) -> None:
        super().__init__()
        if last_activation not in LSTM_ACTIVATIONS:
            raise ValueError(f"LSTM activation '{last_activation}' not in {LSTM_ACTIVATIONS}")
        self.layers = nn.ModuleList()
        width = n_inputs
        for index, units in enumerate(hidden):
            last = index == len(hidden) - 1
            if last and last_activation == "sigmoid":
                self.layers.append(ActivationLSTM(width, units, "sigmoid"))
            else:
                self.layers.append(nn.LSTM(width, units, batch_first=True))
            width = units
        self.dropout = FastDropout(dropout)
        self.head = nn.Linear(width, 1)
        _xavier(self)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Window mode: (B, window, F) -> (B,) the output at each window's last step."""
        for layer in self.layers:
            x, _ = layer(x)
            x = self.dropout(x)
        return self.head(x[:, -1]).squeeze(-1)

    def sequence(
        self, x: torch.Tensor, state: LSTMState | None = None
    ) -> tuple[torch.Tensor, LSTMState]:
        """Sequence mode: (B, T, F) -> (B, T) an output at every step, and the (h, c) of every
        layer after the last step; `state` (None: zeros) continues an earlier call, so a
        manoeuvre run in chunks equals the manoeuvre run at once."""
        out_state = []
        for k, layer in enumerate(self.layers):
            x, layer_state = layer(x, None if state is None else state[k])
            out_state.append(layer_state)
            x = self.dropout(x)
        return self.head(x).squeeze(-1), out_state


LSTMState = list[tuple[torch.Tensor, torch.Tensor]]


# --------------------------------------------------------------------------------------------
# mirror symmetry (docs/networks.md, "Mirror symmetry")

# Under a left-right mirror of the car these channels change sign; every wheel channel also
# swaps with its left/right partner (fl <-> fr, rl <-> rr). vx, ax, the longitudinal and
# vertical forces, the UKF's beta std are even. beta is odd.
ODD_CHANNELS = frozenset(
    ("ay", "yaw_rate", "delta", "ukf_beta", "ukf_innov_ay", "ukf_innov_yaw_rate")
    + tuple(c for c in WHEEL_FORCES if c.startswith("fy"))
    + ("ukf_innov_fy_front", "ukf_innov_fy_rear")
)
MIRROR_WHEELS = {"fl": "fr", "fr": "fl", "rl": "rr", "rr": "rl"}


def mirror_channel(name: str) -> tuple[str, float]:
    """The channel whose (signed) value a channel takes in the mirrored car: (partner, sign)."""
    partner = name
    head, _, wheel = name.rpartition("_")
    if wheel in MIRROR_WHEELS and name in WHEEL_FORCES:
        partner = f"{head}_{MIRROR_WHEELS[wheel]}"
    return partner, -1.0 if name in ODD_CHANNELS else 1.0


def mirror_map(inputs: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """(perm, sign) with S(x)[..., j] = sign[j] * x[..., perm[j]] for raw inputs in this order."""
    perm, sign = [], []
    for name in inputs:
        partner, s = mirror_channel(name)
        if partner not in inputs:
            raise ValueError(f"input '{name}' mirrors to '{partner}', which is not an input")
        perm.append(list(inputs).index(partner))
        sign.append(s)
    return np.asarray(perm, dtype=np.int64), np.asarray(sign)


def mirror_raw(x: np.ndarray, inputs: Sequence[str]) -> np.ndarray:
    """S(x) of raw (..., F) inputs: the same manoeuvre driven in the mirrored car."""
    perm, sign = mirror_map(inputs)
    return x[..., perm] * sign


class Antisymmetric(nn.Module):
    """beta(x) = (f(x) - f(Sx)) / 2, odd under the mirror S by construction.

    The module sees normalised inputs z = (x - x_min) / span and returns standardised beta
    o = (beta - y_mean) / y_std. The mirror acts on raw inputs, so in normalised space it is
    the affine z' = sign * z[perm] * span[perm] / span + (sign * x_min[perm] - x_min) / span,
    exact for any normalisation (with mirror-consistent ranges, fit_normalisation(mirror=True),
    it is z' = z[perm] or 1 - z[perm] and mirrored inputs stay inside [0, 1]). The target's
    mean cancels in beta: o = (g(z) - g(z')) / 2 - y_mean / y_std. f runs on [x; Sx] as one
    batch of twice the rows (so MC-dropout passes thin both halves alike).
    """

    def __init__(self, inner: nn.Module, spec: NetworkSpec) -> None:
        super().__init__()
        self.inner = inner
        perm, sign = mirror_map(spec.inputs)
        x_min = np.asarray(spec.x_min, dtype=np.float64) if spec.x_min else np.zeros(len(perm))
        x_max = np.asarray(spec.x_max, dtype=np.float64) if spec.x_max else np.ones(len(perm))
        span = np.where(x_max - x_min > 0, x_max - x_min, 1.0)
        scale = sign * span[perm] / span
        offset = (sign * x_min[perm] - x_min) / span
        # derived from the spec, not saved with the weights
        self.register_buffer("perm", torch.from_numpy(perm), persistent=False)
        self.register_buffer("scale", torch.from_numpy(scale.astype(np.float32)), persistent=False)
        self.register_buffer(
            "offset", torch.from_numpy(offset.astype(np.float32)), persistent=False
        )
        self.y_shift = float(spec.y_mean) / float(spec.y_std)

    def mirror(self, z: torch.Tensor) -> torch.Tensor:
        return z[..., self.perm] * self.scale + self.offset

    def _odd(self, out: torch.Tensor, rows: int) -> torch.Tensor:
        both = out.reshape(-1, 2, rows, *out.shape[1:])
        return (0.5 * (both[:, 0] - both[:, 1])).reshape(-1, *out.shape[1:]) - self.y_shift

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self._odd(self.inner(torch.cat([z, self.mirror(z)])), z.shape[0])

    def sequence(
        self, z: torch.Tensor, state: LSTMState | None = None
    ) -> tuple[torch.Tensor, LSTMState]:
        out, state = self.inner.sequence(torch.cat([z, self.mirror(z)]), state)
        return self._odd(out, z.shape[0]), state


# --------------------------------------------------------------------------------------------
# specification, normalisation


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


# --------------------------------------------------------------------------------------------
# the trained estimator


PREDICT_CHUNK = 8192
# rows (passes x samples) per forward of the MC-dropout passes: measured on the rnn (100-80,
# window 20), 2048 rows ran 20 % faster than 8192, whose (rows, 20, 100) activations spill
# the cache; the FFNN does not care
MC_CHUNK_ROWS = 2048


class DropoutPasses:
    """`passes` thinned copies of a module in one batched forward, through hooks on its
    nn.Dropout layers (the module stays in eval mode, so nothing else changes behaviour).

    Not nn.Dropout in train mode, for two measured reasons: its per-element Bernoulli draws
    cost ~5x the matrix products of an FFNN pass (98 ms against 15 ms for an 8192 x 250
    layer), and masks drawn per element depend on the chunking and on what else is in the
    batch. Here each pass draws one mask per dropout call (per unit, and per time step for an
    LSTM sequence) from its own seeded generator and applies it to every sample, the inverted
    scaling of nn.Dropout included; for any one sample the masks have the same distribution as
    nn.Dropout's, and beta_std becomes a fixed function of the sample's window.

    The first dropout call of a forward branches the batch into the passes (rows b -> passes
    * b), so everything before it (an FFNN's first layer, an LSTM's first layer over the whole
    window) is computed once; the modules here keep the batch in the first dimension.
    """

    def __init__(
        self,
        module: nn.Module,
        passes: int,
        seed: int,
        device: torch.device,
        time_shared: bool = False,
    ) -> None:
        self.module = module
        self.passes = passes
        # sequence mode: one mask per unit for the whole manoeuvre (whatever its length), not
        # one per time step of a window
        self.time_shared = time_shared
        self.generator = torch.Generator(device=device).manual_seed(int(seed))
        self.masks: list[torch.Tensor] = []
        self.call = 0
        self.handles: list[Any] = []

    def __enter__(self) -> DropoutPasses:
        layers = [m for m in self.module.modules() if isinstance(m, nn.Dropout)]
        if not layers:
            raise ValueError("the module has no dropout layer: MC dropout has nothing to sample")
        self.handles = [layer.register_forward_hook(self._hook) for layer in layers]
        return self

    def __exit__(self, *exc: object) -> None:
        for handle in self.handles:
            handle.remove()
        self.handles = []

    def run(self, batch: torch.Tensor) -> torch.Tensor:
        """(passes, b) outputs of the thinned networks for a batch of b inputs."""
        self.call = 0
        out = self.module(batch)
        if self.call == 0 or out.shape[0] != self.passes * batch.shape[0]:
            raise RuntimeError("no dropout layer ran on the batch: cannot branch the passes")
        return out.view(self.passes, batch.shape[0])

    def run_sequence(
        self, batch: torch.Tensor, state: LSTMState | None = None
    ) -> tuple[torch.Tensor, LSTMState]:
        """(passes, b, T) step outputs of the thinned networks for b sequences (B, T, F); the
        state continues an earlier call's (its rows are passes x b after the first dropout)."""
        self.call = 0
        out, state = self.module.sequence(batch, state)
        if self.call == 0 or out.shape[0] != self.passes * batch.shape[0]:
            raise RuntimeError("no dropout layer ran on the batch: cannot branch the passes")
        return out.view(self.passes, batch.shape[0], -1), state

    def _hook(self, layer: nn.Dropout, inputs: tuple[torch.Tensor, ...], _: torch.Tensor):
        x = inputs[0]
        if self.call == 0:
            x = x.unsqueeze(0).expand(self.passes, *x.shape)
        else:
            x = x.reshape(self.passes, -1, *x.shape[1:])
        if self.call == len(self.masks):
            # drawn on first use, in forward order, so every chunk of a call meets the same
            # thinned networks
            keep = 1.0 - float(layer.p)
            shape = (self.passes, 1, *x.shape[2:])
            if self.time_shared and x.dim() == 4:
                shape = (self.passes, 1, 1, x.shape[3])
            probs = torch.full(shape, keep, device=x.device)
            mask = torch.bernoulli(probs, generator=self.generator)
            self.masks.append(mask / keep if keep > 0 else mask)
        mask = self.masks[self.call]
        self.call += 1
        return (x * mask).reshape(-1, *x.shape[2:])


class TrainedNetwork:
    """A trained network behind the Estimator protocol of pipeline.estimators.registry."""

    def __init__(self, spec: NetworkSpec, module: nn.Module) -> None:
        self.spec = spec
        self.module = module.eval()
        self.name = spec.name
        self.needs_tyre_forces = spec.input_set.startswith("I2")
        self.lowpass = LowPass.from_dict(spec.lowpass)

    @property
    def device(self) -> torch.device:
        return next(self.module.parameters()).device

    def predict(self, frame: pd.DataFrame, source: str = "frame") -> pd.DataFrame:
        """beta_hat (rad) and beta_std (rad; NaN when the spec has no uncertainty calibration)
        for a cleaned, unfiltered canonical frame; the stored low-pass is applied first."""
        return self.predict_filtered(self.lowpass_inputs(frame), source)

    def predict_filtered(self, frame: pd.DataFrame, source: str = "frame") -> pd.DataFrame:
        """The same on a frame whose inputs are already low-passed (the filter stage output)."""
        x = self.normalised_inputs(frame, source)
        beta_hat = self.predict_normalised(x) * self.spec.y_std + self.spec.y_mean
        return pd.DataFrame({"beta_hat": beta_hat, "beta_std": self.beta_std(x)}, index=frame.index)

    def lowpass_inputs(self, frame: pd.DataFrame) -> pd.DataFrame:
        """The frame with this network's input channels low-passed by the stored filter."""
        return lowpass_frame(frame, self.lowpass, columns=self.spec.inputs)

    def normalised_inputs(self, frame: pd.DataFrame, source: str = "frame") -> torch.Tensor:
        """(n, F) normalised inputs of a low-passed frame, as the module sees them."""
        return torch.from_numpy(normalise(frame_inputs(frame, self.spec.inputs, source), self.spec))

    def beta_std(self, x: torch.Tensor) -> np.ndarray:
        """Calibrated standard deviation (rad) of beta_hat for normalised (n, F) inputs:
        sqrt(scale^2 var_mc + floor^2); NaN everywhere without a calibration."""
        calibration = self.spec.uncertainty
        if not calibration:
            return np.full(len(x), np.nan)
        if float(calibration["scale"]) > 0:
            var = self.mc_variance(
                x,
                int(calibration["passes"]),
                int(calibration["seed"]),
                int(calibration.get("stride", 1)),
            )
        else:
            # nothing for the passes to add (dropout 0): the floor is the whole std
            var = np.zeros(len(x))
        return self.calibrated_std(var)

    def calibrated_std(self, var: np.ndarray) -> np.ndarray:
        """sqrt(scale^2 var + floor^2) of the spec's calibration for MC variances (rad^2)."""
        scale = float(self.spec.uncertainty["scale"])
        floor = float(self.spec.uncertainty["floor"])
        return np.sqrt(scale**2 * var + floor**2)

    @torch.no_grad()
    def mc_variance(self, x: torch.Tensor, passes: int, seed: int, stride: int = 1) -> np.ndarray:
        """Variance (rad^2) of beta over `passes` MC-dropout passes for one manoeuvre's
        normalised (n, F) inputs; with `stride` > 1 it is computed at every stride-th sample
        (and the last) and interpolated linearly in between.

        Each pass is one thinned network: its dropout masks are drawn once per call from a
        generator seeded here and shared by all samples (``DropoutPasses``). The module stays
        in eval mode and the process's RNG is not touched, so the same inputs, passes and
        seed give the same variance bit for bit whatever ran before.
        """
        if passes < 2:
            raise ValueError(f"MC dropout needs at least 2 passes, got {passes}")
        if stride < 1:
            raise ValueError(f"stride must be >= 1, got {stride}")
        device = self.device
        if self.spec.is_sequence:
            # the whole manoeuvre in one stateful pass per thinned network: every sample is
            # computed (the stride would save nothing), as NetworkStep computes it
            if len(x) == 0:
                return np.empty(0)
            was_training = self.module.training
            self.module.eval()
            try:
                with DropoutPasses(self.module, passes, seed, device, time_shared=True) as mc:
                    out, _ = mc.run_sequence(x.to(device)[None])
            finally:
                self.module.train(was_training)
            return out[:, 0].double().var(dim=0).cpu().numpy() * self.spec.y_std**2
        windows = padded_windows(x.to(device), self.spec.window)
        if self.spec.kind == "ffnn":
            windows = windows[:, 0]
        n = len(windows)
        if n == 0:
            return np.empty(0)
        at = np.unique(np.r_[np.arange(0, n, stride), n - 1]) if stride > 1 else np.arange(n)
        if stride > 1:
            windows = windows[torch.from_numpy(at).to(device)]
        per_chunk = max(1, MC_CHUNK_ROWS // passes)
        variance = np.empty(len(at))
        was_training = self.module.training
        self.module.eval()
        try:
            with DropoutPasses(self.module, passes, seed, device) as dropout:
                for start in range(0, len(at), per_chunk):
                    chunk = windows[start : start + per_chunk]
                    out = dropout.run(chunk).double()
                    variance[start : start + len(chunk)] = out.var(dim=0).cpu().numpy()
        finally:
            self.module.train(was_training)
        if stride > 1:
            variance = np.interp(np.arange(n), at, variance)
        return variance * self.spec.y_std**2

    @torch.no_grad()
    def predict_normalised(self, x: torch.Tensor) -> np.ndarray:
        """Standardised beta for one manoeuvre's normalised (n, F) inputs."""
        if self.spec.is_sequence:
            if len(x) == 0:
                return np.empty(0)
            out, _ = self.module.sequence(x.to(self.device)[None])
            return out[0].double().cpu().numpy()
        windows = padded_windows(x.to(self.device), self.spec.window)
        if self.spec.kind == "ffnn":
            windows = windows[:, 0]
        # fixed chunks: the same rows always meet the same kernels, so predictions repeat
        # exactly across processes
        out = [self.module(windows[s : s + PREDICT_CHUNK]) for s in range(0, len(x), PREDICT_CHUNK)]
        return torch.cat(out).double().cpu().numpy() if out else np.empty(0)


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * x))


class _NumpyLSTM:
    """The stacked LSTM of an LSTMNet (optionally inside Antisymmetric) as float64 numpy
    arrays, stepped one sample at a time with its (h, c) carried: a 100-unit cell costs a few
    microseconds here against ~100 us of torch's per-call overhead."""

    def __init__(self, module: nn.Module, passes: DropoutPasses | None) -> None:
        inner = module.inner if isinstance(module, Antisymmetric) else module
        self.mirror = None
        if isinstance(module, Antisymmetric):
            self.mirror = (
                module.perm.cpu().numpy(),
                module.scale.double().cpu().numpy(),
                module.offset.double().cpu().numpy(),
            )
            self.y_shift = module.y_shift
        self.layers = []
        for layer in inner.layers:
            sigmoid_cell = getattr(layer, "activation", "tanh") == "sigmoid"
            h = layer.weight_hh_l0.shape[1]
            # gates reordered (i, f, g, o) -> (i, f, o, g) and the sigmoid gates' rows halved,
            # so one tanh over all gates gives sigmoid(v) = 0.5 tanh(v / 2) + 0.5 for the first
            # 3h (all 4h for a sigmoid cell); halving is exact in binary
            order = np.r_[0 : 2 * h, 3 * h : 4 * h, 2 * h : 3 * h]
            half = np.ones(4 * h)
            half[: 4 * h if sigmoid_cell else 3 * h] = 0.5

            def arr(t: torch.Tensor, order=order, half=half) -> np.ndarray:
                a = t.detach().double().cpu().numpy()[order]
                return a * (half[:, None] if a.ndim == 2 else half)

            self.layers.append(
                (
                    np.ascontiguousarray(arr(layer.weight_ih_l0).T),
                    np.ascontiguousarray(arr(layer.weight_hh_l0).T),
                    arr(layer.bias_ih_l0 + layer.bias_hh_l0),
                    sigmoid_cell,
                    h,
                )
            )
        self.head_w = inner.head.weight.detach().double().cpu().numpy()[0]
        self.head_b = float(inner.head.bias.detach()[0])
        self.masks: list[np.ndarray] = []
        if passes is not None:
            # the thinned networks of mc_variance: the same seeded draws, in forward order
            with passes as mc:
                mc.run_sequence(torch.zeros(1, 1, inner.layers[0].weight_ih_l0.shape[1]))
                # (passes * S, H): each pass's mask on its S rows (S = 2: x and Sx)
                rows = 2 if self.mirror is not None else 1
                self.masks = [
                    np.repeat(m.double().cpu().numpy()[:, 0, 0, :], rows, axis=0) for m in mc.masks
                ]
        self.reset()

    def reset(self) -> None:
        self.state: list[tuple[np.ndarray, np.ndarray]] | None = None
        self.pass_state: list[tuple[np.ndarray, np.ndarray]] | None = None
        self.steps = 0

    def _cell(self, k: int, x: np.ndarray, state: tuple[np.ndarray, np.ndarray] | None):
        w_ih, w_hh, bias, sigmoid_cell, h = self.layers[k]
        gates = x @ w_ih
        gates += bias
        if state is not None:
            gates += state[0] @ w_hh
        np.tanh(gates, out=gates)
        sig = gates if sigmoid_cell else gates[..., : 3 * h]
        sig *= 0.5
        sig += 0.5
        c = gates[..., :h] * gates[..., 3 * h :]
        if state is not None:
            c += gates[..., h : 2 * h] * state[1]
        out = np.tanh(0.5 * c) * 0.5 + 0.5 if sigmoid_cell else np.tanh(c)
        out *= gates[..., 2 * h : 3 * h]
        return out, c

    def _out(self, h: np.ndarray) -> np.ndarray:
        """(rows, H) last-layer states -> (rows / S,) standardised beta, S = 2 mirrored."""
        out = h @ self.head_w + self.head_b
        if self.mirror is None:
            return out
        out = out.reshape(-1, 2)
        return 0.5 * (out[:, 0] - out[:, 1]) - self.y_shift

    def step(self, z: np.ndarray, with_passes: bool) -> tuple[float, np.ndarray | None]:
        """Normalised inputs (F,) -> standardised beta and, with passes, the (P,) thinned
        networks' outputs."""
        x = z[None]
        if self.mirror is not None:
            perm, scale, offset = self.mirror
            x = np.stack([z, z[perm] * scale + offset])
        state = self.state or [None] * len(self.layers)
        new: list[tuple[np.ndarray, np.ndarray]] = []
        first = None
        for k in range(len(self.layers)):
            h, c = self._cell(k, x, state[k])
            new.append((h, c))
            if k == 0:
                first = h
            x = h
        self.state = new
        beta = float(self._out(x)[0])
        self.steps += 1
        if with_passes and self.masks and self.pass_state is None and self.steps > 1:
            raise RuntimeError("a sequence LSTM's std must be asked for from the first sample")
        if not with_passes or not self.masks:
            return beta, None
        # the passes branch at the first dropout (after the first layer, shared by all)
        pass_state = self.pass_state or [None] * len(self.layers)
        # rows pass-major: (pass 0: x, Sx), (pass 1: x, Sx), ... as DropoutPasses lays them
        x = np.tile(first, (len(self.masks[0]) // len(first), 1)) * self.masks[0]
        new = [(first, first)]  # the first layer is shared: its slot is never read
        for k in range(1, len(self.layers)):
            h, c = self._cell(k, x, pass_state[k])
            new.append((h, c))
            x = h * self.masks[k]
        self.pass_state = new
        return beta, self._out(x)


class NetworkStep:
    """The causal, sample-at-a-time form of a trained network, as it would run in a car.

    Per sample: the stored low-pass FIR run forward (its state is the last numtaps raw
    samples, started from the first sample, as signal.lowpass starts a causal filter), the
    training normalisation, then
    - a sequence-mode LSTM: one step of its cells with (h, c) carried from the previous
      sample (float64 numpy, _NumpyLSTM), the batch `predict` run one sample at a time;
    - a window-mode LSTM or an FFNN: a rolling window of the last `window` inputs (started
      by repeating the first, as padded_windows does) and the module on that window alone.
    The std comes from the calibrated MC-dropout passes (the same thinned networks, drawn once
    from the calibration's seed, as `mc_variance` uses).

    On a network whose low-pass is causal, the steps equal `predict` within float32 rounding
    (tests/test_steppers.py), the std too where the calibration's stride is 1 or the network
    is a sequence LSTM (a stride interpolates the batch std between computed samples). A
    zero-phase low-pass uses future samples: there the step is the deployable approximation,
    not `predict`.
    """

    def __init__(self, network: TrainedNetwork) -> None:
        from pipeline.signal import fir_taps

        self.network = network
        self.spec = network.spec
        # the FIR forward only (all a car can run of a zero-phase filter); newest sample last
        self.taps = fir_taps(network.lowpass)[::-1].copy()
        self.x_min = np.asarray(self.spec.x_min)
        span = np.asarray(self.spec.x_max) - self.x_min
        self.span = np.where(span > 0, span, 1.0)
        calibration = self.spec.uncertainty
        self.passes: DropoutPasses | None = None
        if calibration and float(calibration["scale"]) > 0:
            self.passes = DropoutPasses(
                network.module,
                int(calibration["passes"]),
                int(calibration["seed"]),
                network.device,
                time_shared=self.spec.is_sequence,
            )
        self.cells = _NumpyLSTM(network.module, self.passes) if self.spec.is_sequence else None
        self.reset()

    def reset(self) -> None:
        self.raw: np.ndarray | None = None
        self.window: deque[np.ndarray] | None = None
        if self.cells is not None:
            self.cells.reset()

    def step(self, x: np.ndarray) -> float:
        """One sample of the inputs in spec order -> beta_hat [rad]."""
        return self.step_with_std(x, with_std=False)[0]

    @torch.no_grad()
    def step_with_std(self, x: np.ndarray, with_std: bool = True) -> tuple[float, float]:
        """One sample of the inputs in spec order -> (beta_hat, beta_std) [rad]; the std is
        NaN without a calibration (or when `with_std` is False). A sequence LSTM computes its
        std only if asked from the first sample on (its thinned networks carry state)."""
        if self.raw is None:
            self.raw = np.repeat(np.asarray(x, dtype=np.float64)[None], len(self.taps), axis=0)
        else:
            self.raw[:-1] = self.raw[1:]
            self.raw[-1] = x
        filtered = self.taps @ self.raw
        want_std = with_std and bool(self.spec.uncertainty)
        if self.cells is not None:
            z = (filtered - self.x_min) / self.span
            out, thinned = self.cells.step(z, want_std and self.passes is not None)
            beta = out * self.spec.y_std + self.spec.y_mean
            if not want_std:
                return beta, float("nan")
            var = np.zeros(1)
            if thinned is not None:
                var = np.array([thinned.var(ddof=1)]) * self.spec.y_std**2
            return beta, float(self.network.calibrated_std(var)[0])
        z = ((filtered - self.x_min) / self.span).astype(np.float32)
        if self.window is None:
            self.window = deque([z] * self.spec.window, maxlen=self.spec.window)
        self.window.append(z)
        if self.spec.kind == "ffnn":
            batch = torch.from_numpy(z)[None]
        else:
            batch = torch.from_numpy(np.stack(self.window))[None]
        batch = batch.to(self.network.device)
        out = self.network.module(batch)
        beta = float(out.reshape(-1)[0]) * self.spec.y_std + self.spec.y_mean
        if not want_std:
            return beta, float("nan")
        var = np.zeros(1)
        if self.passes is not None:
            with self.passes as dropout:
                var = dropout.run(batch).double().var(dim=0).cpu().numpy() * self.spec.y_std**2
        return beta, float(self.network.calibrated_std(var)[0])


def save_network(network: TrainedNetwork, path: str | Path) -> Path:
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu() for k, v in network.module.state_dict().items()}
    torch.save(state, path / WEIGHTS_FILE)
    save_spec(network.spec, path)
    return path


def save_spec(spec: NetworkSpec, path: str | Path) -> Path:
    """Write (or overwrite) only the spec.json of a network folder; the weights stay as they are."""
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    with (path / SPEC_FILE).open("w") as handle:
        json.dump(spec.to_dict(), handle, indent=2)
    return path / SPEC_FILE


def load_network(path: str | Path, device: str | torch.device = "cpu") -> TrainedNetwork:
    """A trained network from its folder (spec.json + weights.pt)."""
    path = Path(path)
    spec_path = path / SPEC_FILE
    marker = path / NOT_APPLICABLE_FILE
    if marker.exists() and not spec_path.exists():
        reason = json.loads(marker.read_text()).get("not_applicable")
        raise NotApplicableError(f"{path}: this network was not trained: {reason}")
    if not spec_path.exists():
        raise FileNotFoundError(f"{spec_path}: not a trained network folder")
    with spec_path.open() as handle:
        spec = NetworkSpec.from_dict(json.load(handle))
    module = build_module(spec)
    module.load_state_dict(torch.load(path / WEIGHTS_FILE, map_location="cpu", weights_only=True))
    return TrainedNetwork(spec, module.to(device))


def configure_torch(threads: int | None = None, deterministic: bool = True) -> int:
    """Deterministic kernels and `threads` torch threads (None: the count the process has,
    which a stage sets from params.yaml `threads`); returns the thread count. Call once per
    process before training."""
    if threads is not None:
        torch.set_num_threads(int(threads))
    torch.use_deterministic_algorithms(deterministic, warn_only=True)
    if torch.cuda.is_available():
        torch.backends.cudnn.benchmark = False
        # cuBLAS needs a fixed workspace for deterministic GEMMs
        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
    return int(torch.get_num_threads())


def default_device() -> torch.device:
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


def n_parameters(module: nn.Module) -> int:
    return int(sum(p.numel() for p in module.parameters()))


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


__all__ = [
    "FFNN",
    "DropoutPasses",
    "FastDropout",
    "HYBRID_VARIANTS",
    "UKF_FEATURES_Y1",
    "UKF_FEATURES_Y2",
    "INPUT_SETS",
    "LSTMNet",
    "ActivationLSTM",
    "Antisymmetric",
    "NetworkStep",
    "mirror_map",
    "mirror_raw",
    "NetworkSpec",
    "TrainedNetwork",
    "VARIANTS",
    "build_module",
    "configure_torch",
    "default_device",
    "fit_normalisation",
    "frame_inputs",
    "load_network",
    "normalise",
    "padded_windows",
    "paper_spec",
    "save_network",
    "save_spec",
    "variant",
]
