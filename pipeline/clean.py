"""Cleaning: the paper's speed threshold and statistical outlier removal that spares real dynamics.

Each manoeuvre stays one contiguous, uniformly sampled series, because the filters and the LSTM
run through time: a short run of bad samples (a sensor spike, a NaN burst of a few samples) is
replaced by linear interpolation between its good neighbours; a longer invalid stretch (speed
below the threshold, a long NaN burst) ends the series there, and the longest valid stretch is
kept. Every removed or replaced sample is counted per channel and reason.

A spike is a sample whose deviation from a moving median exceeds n_sigma robust standard
deviations (Hampel rule, MAD scaled by 1.4826) in a run no longer than `max_spike_s`, and that
no physically related channel confirms: a limit-handling peak shows in ay, yaw rate, sideslip
and the lateral tyre forces together, a sensor spike in one channel only.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy import ndimage

from pipeline.schema import IMU, REFERENCE, SAMPLE_RATE_HZ, TIME, WHEEL_FORCES, WHEELS

MAD_TO_SIGMA = 1.4826

# channels whose deviations confirm each other's: lateral dynamics, longitudinal dynamics
_LATERAL = ("ay", "yaw_rate", "delta", REFERENCE, *(f"fy_{w}" for w in WHEELS))
_LONGITUDINAL = ("ax", "vx", *(f"fx_{w}" for w in WHEELS))
_VERTICAL = (*(f"fz_{w}" for w in WHEELS), "ay", "ax")


def related_channels(channel: str) -> tuple[str, ...]:
    groups = [g for g in (_LATERAL, _LONGITUDINAL, _VERTICAL) if channel in g]
    return tuple(dict.fromkeys(c for g in groups for c in g if c != channel))


@dataclass(frozen=True)
class CleanConfig:
    vx_min: float = 2.5
    hampel_window_s: float = 0.25
    hampel_n_sigma: float = 6.0
    agree_n_sigma: float = 4.0
    max_spike_s: float = 0.05
    max_gap_s: float = 0.05
    min_samples: int = 50
    sample_rate_hz: float = SAMPLE_RATE_HZ


@dataclass
class CleanReport:
    """Per channel and reason, how many samples were removed or replaced."""

    n_in: int = 0
    n_out: int = 0
    removed: dict[str, dict[str, int]] = field(default_factory=dict)
    excluded: str | None = None

    def count(self, channel: str, reason: str, n: int) -> None:
        if n:
            self.removed.setdefault(channel, {})
            self.removed[channel][reason] = self.removed[channel].get(reason, 0) + int(n)

    def to_dict(self) -> dict:
        return {
            "n_in": self.n_in,
            "n_out": self.n_out,
            "removed": self.removed,
            "excluded": self.excluded,
        }


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) index pairs of the True runs of a boolean array."""
    padded = np.concatenate([[False], mask, [False]])
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    return list(zip(edges[::2], edges[1::2], strict=True))


def hampel_score(x: np.ndarray, half_window: int) -> np.ndarray:
    """|x - moving median| in robust standard deviations.

    The local MAD is floored by the median sample-to-sample change over the manoeuvre, so that
    quantised, quiet or noise-free stretches (a local MAD of zero) do not flag every step."""
    size = 2 * half_window + 1
    median = ndimage.median_filter(x, size=size, mode="nearest")
    deviation = np.abs(x - median)
    mad = ndimage.median_filter(deviation, size=size, mode="nearest")
    step = float(np.median(np.abs(np.diff(x)))) if x.size > 1 else 0.0
    floor = max(step, 1e-12 + 1e-9 * float(np.max(np.abs(x), initial=0.0)))
    return deviation / (MAD_TO_SIGMA * np.maximum(mad, floor))


def find_spikes(frame: pd.DataFrame, cfg: CleanConfig) -> dict[str, np.ndarray]:
    """Boolean masks of unconfirmed spikes per channel."""
    half = max(1, int(round(cfg.hampel_window_s * cfg.sample_rate_hz)))
    max_run = max(1, int(round(cfg.max_spike_s * cfg.sample_rate_hz)))
    channels = [c for c in (*IMU, *WHEEL_FORCES, REFERENCE) if c in frame.columns]
    scores = {}
    for c in channels:
        x = frame[c].to_numpy(dtype=float)
        if np.isfinite(x).all() and x.size > 2 * half:
            scores[c] = hampel_score(x, half)
    spikes = {}
    reach = np.ones(2 * max_run + 1, dtype=bool)  # confirmation may lag by a few samples
    for c, score in scores.items():
        candidate = score > cfg.hampel_n_sigma
        if not candidate.any():
            continue
        others = [scores[o] > cfg.agree_n_sigma for o in related_channels(c) if o in scores]
        confirmed = (
            ndimage.binary_dilation(np.logical_or.reduce(others), structure=reach)
            if others
            else np.zeros_like(candidate)
        )
        mask = np.zeros_like(candidate)
        for start, end in _runs(candidate):
            if end - start <= max_run and not confirmed[start:end].any():
                mask[start:end] = True
        if mask.any():
            spikes[c] = mask
    return spikes


def _interpolate(x: np.ndarray, bad: np.ndarray) -> np.ndarray:
    good = ~bad
    out = x.copy()
    out[bad] = np.interp(np.flatnonzero(bad), np.flatnonzero(good), x[good])
    return out


def clean_manoeuvre(
    frame: pd.DataFrame, cfg: CleanConfig
) -> tuple[pd.DataFrame | None, CleanReport]:
    """The cleaned manoeuvre (None when nothing usable is left) and what was removed."""
    report = CleanReport(n_in=len(frame))
    frame = frame.reset_index(drop=True)
    max_gap = max(1, int(round(cfg.max_gap_s * cfg.sample_rate_hz)))
    signal_columns = [c for c in frame.columns if c != TIME]

    # a long invalid stretch cuts the series; short NaN bursts are bridged
    invalid = np.zeros(len(frame), dtype=bool)
    bridged: dict[str, np.ndarray] = {}
    for c in signal_columns:
        nan = frame[c].isna().to_numpy()
        if nan.all() and c not in IMU:
            continue  # an optional channel the log lacks: nothing to clean
        short = np.zeros_like(nan)
        for start, end in _runs(nan):
            if end - start <= max_gap and start > 0 and end < len(frame):
                short[start:end] = True
            else:
                invalid[start:end] = True
                report.count(c, "nan_burst_removed", end - start)
        if short.any():
            bridged[c] = short
    slow = frame["vx"].to_numpy() <= cfg.vx_min
    report.count("vx", "below_vx_min", int((slow & ~invalid).sum()))
    invalid |= slow

    valid_runs = _runs(~invalid)
    if not valid_runs:
        report.excluded = "no sample left (speed below threshold or invalid throughout)"
        return None, report
    start, end = max(valid_runs, key=lambda r: r[1] - r[0])
    lost_elsewhere = int((~invalid).sum()) - (end - start)
    if lost_elsewhere:
        report.count("all", "outside_longest_valid_stretch", lost_elsewhere)
    out = frame.iloc[start:end].reset_index(drop=True).copy()

    for c, short in bridged.items():
        short = short[start:end]
        if short.any() and (~short).any():
            out[c] = _interpolate(out[c].to_numpy(dtype=float), short)
            report.count(c, "nan_interpolated", int(short.sum()))
    for c, mask in find_spikes(out, cfg).items():
        out[c] = _interpolate(out[c].to_numpy(dtype=float), mask)
        report.count(c, "spike_interpolated", int(mask.sum()))

    out[TIME] = out[TIME] - out[TIME].iloc[0]
    report.n_out = len(out)
    if len(out) < cfg.min_samples:
        report.excluded = f"only {len(out)} samples left, fewer than min_samples={cfg.min_samples}"
        return None, report
    return out, report
