"""Low-pass FIR filtering of the networks' inputs (paper section 4.1).

The paper filters with a zero-phase FIR (forward and backward), which uses future samples and
cannot run in a car; the causal mode runs the same FIR forward only and delays the signal by the
FIR's group delay, (numtaps - 1) / 2 samples for a linear-phase design.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import pandas as pd
from scipy import signal as sps

from pipeline.schema import IMU, REFERENCE, SAMPLE_RATE_HZ, WHEEL_FORCES
from pipeline.settings import SettingsError

MODES = ("zero_phase", "causal")


@dataclass(frozen=True)
class LowPass:
    """A FIR low-pass. The filter stage reads it from params.yaml `filter:` (with
    pipeline.settings.from_params: every field, no default used); the defaults are the paper's
    filter, for the library's other low-passes (identify's smoothing, the filters' observation
    noise) and a network spec that names none. The canonical rate is not a setting."""

    cutoff_hz: float = 5.0
    numtaps: int = 51
    window: str = "hamming"
    mode: str = "zero_phase"
    sample_rate_hz: float = field(default=SAMPLE_RATE_HZ, init=False)

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise SettingsError(f"filter mode '{self.mode}' is not one of {MODES}")
        if not 0 < self.cutoff_hz < self.sample_rate_hz / 2:
            raise SettingsError(f"cut-off {self.cutoff_hz} Hz must lie below Nyquist")
        if self.numtaps < 3 or self.numtaps % 2 == 0:
            raise SettingsError("numtaps must be odd and at least 3 (a type I linear-phase FIR)")

    @classmethod
    def from_dict(cls, blob: Mapping[str, Any]) -> LowPass:
        """The spec `to_dict` wrote (a network's spec.json), sample rate included."""
        fields = dict(blob)
        rate = float(fields.pop("sample_rate_hz", SAMPLE_RATE_HZ))
        spec = cls(**fields)
        if rate != spec.sample_rate_hz:
            raise ValueError(
                f"a {rate} Hz low-pass, the canonical rate is {spec.sample_rate_hz} Hz"
            )
        return spec

    @property
    def group_delay_s(self) -> float:
        """Delay of the causal mode; zero for zero-phase."""
        if self.mode == "zero_phase":
            return 0.0
        return (self.numtaps - 1) / 2 / self.sample_rate_hz

    def to_dict(self) -> dict:
        return asdict(self)


def fir_taps(spec: LowPass) -> np.ndarray:
    return sps.firwin(spec.numtaps, spec.cutoff_hz, window=spec.window, fs=spec.sample_rate_hz)


def lowpass(x: np.ndarray, spec: LowPass) -> np.ndarray:
    """Filter one signal. Short signals are padded as far as they allow."""
    taps = fir_taps(spec)
    x = np.asarray(x, dtype=float)
    if spec.mode == "zero_phase":
        padlen = min(3 * spec.numtaps, x.size - 1)
        return sps.filtfilt(taps, [1.0], x, padlen=max(padlen, 0))
    # start from the first sample rather than from zero, as an ECU initialises its filter state
    zi = sps.lfilter_zi(taps, [1.0]) * x[0]
    y, _ = sps.lfilter(taps, [1.0], x, zi=zi)
    return y


NETWORK_INPUTS = (*IMU, *WHEEL_FORCES)


def lowpass_frame(
    frame: pd.DataFrame, spec: LowPass, columns: Iterable[str] = NETWORK_INPUTS
) -> pd.DataFrame:
    """A copy of a manoeuvre with the given channels filtered; beta is never filtered."""
    out = frame.copy()
    for column in columns:
        if column == REFERENCE:
            raise ValueError("the sideslip reference is never filtered")
        if column in out.columns and out[column].notna().all():
            out[column] = lowpass(out[column].to_numpy(), spec)
    return out
