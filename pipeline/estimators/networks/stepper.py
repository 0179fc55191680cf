"""The causal stepper: a trained network run one sample at a time, as it would run in a car."""

from __future__ import annotations

from collections import deque

import numpy as np
import torch
from torch import nn

from pipeline.estimators.networks.inference import DropoutPasses, TrainedNetwork
from pipeline.estimators.networks.mirror import Antisymmetric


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
