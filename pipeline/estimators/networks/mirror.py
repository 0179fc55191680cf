"""Left-right mirror symmetry (docs/networks.md, "Mirror symmetry"): how each channel maps
under the mirror, and the Antisymmetric module that makes a network odd under it."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
import torch
from torch import nn

from pipeline.estimators.networks.modules import LSTMState
from pipeline.schema import WHEEL_FORCES

if TYPE_CHECKING:
    from pipeline.estimators.networks.spec import NetworkSpec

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
