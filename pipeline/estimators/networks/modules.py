"""The torch modules: the FFNN, the LSTMs (fused nn.LSTM layers and a cell with a chosen
activation), their dropout and initialisation."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

LSTM_ACTIVATIONS = ("tanh", "sigmoid")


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


def n_parameters(module: nn.Module) -> int:
    return int(sum(p.numel() for p in module.parameters()))
