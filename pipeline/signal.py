"""Low-pass FIR filtering of the networks' inputs (paper section 4.1).

The paper filters with a zero-phase FIR (forward and backward), which uses future samples and
cannot run in a car; the causal mode runs the same FIR forward only and delays the signal by the
FIR's group delay, (numtaps - 1) / 2 samples for a linear-phase design.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd
from scipy import signal as sps

from pipeline.schema import IMU, REFERENCE, SAMPLE_RATE_HZ, WHEEL_FORCES

MODES = ("zero_phase", "causal")


@dataclass(frozen=True)
class LowPass:
    cutoff_hz: float = 5.0
    numtaps: int = 51
    window: str = "hamming"
    mode: str = "zero_phase"
    sample_rate_hz: float = SAMPLE_RATE_HZ

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"filter mode '{self.mode}' is not one of {MODES}")
        if not 0 < self.cutoff_hz < self.sample_rate_hz / 2:
            raise ValueError(f"cut-off {self.cutoff_hz} Hz must lie below Nyquist")
        if self.numtaps < 3 or self.numtaps % 2 == 0:
            raise ValueError("numtaps must be odd and at least 3 (a type I linear-phase FIR)")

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
