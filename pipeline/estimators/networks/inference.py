"""The trained estimator: predict, and beta_std from seeded MC-dropout passes."""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd
import torch
from torch import nn

from pipeline.estimators.networks.modules import LSTMState
from pipeline.estimators.networks.spec import NetworkSpec, frame_inputs, normalise, padded_windows
from pipeline.signal import LowPass, lowpass_frame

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
