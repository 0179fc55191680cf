"""Raw channels onto the canonical uniform grid: timestamp checks, resampling, time gaps.

Resampling to the uniform grid: each channel is first linearly interpolated onto a uniform grid
at its own nominal rate (the median sample interval, which absorbs timestamp jitter); a channel
faster than the target is then brought down with scipy's polyphase resampler (an anti-aliasing
FIR), and finally linearly interpolated onto the common 100 Hz grid, which spans the time all
mapped channels cover. A faster channel is despiked at its own rate before the anti-aliasing
filter (pipeline.clean.channel_spikes), because the filter would spread a one-sample glitch
over several samples where the clean stage no longer recognises it; the count of replaced
samples per column is in the frame's attrs["spikes_before_resampling"].

Missing data is never made up. A hole in a channel's timestamps longer than `max_gap_s` beyond
its own sample interval (the clean stage's limit for what it bridges) is left NaN on the grid,
so that cleaning cuts the manoeuvre there instead of interpolation filling it with a straight
line; the holes are in attrs["time_gaps"].
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pandas as pd
from scipy import signal as sps

from pipeline.clean import CleanConfig, channel_spikes
from pipeline.io.channel_map import ChannelMap
from pipeline.io.readers import RawChannel, missing_channel
from pipeline.schema import ALL_COLUMNS, REQUIRED, SAMPLE_RATE_HZ, TIME, DataError


def _check_timestamps(t: np.ndarray, source: str, channel: str, column: str) -> None:
    """`channel` is the log's time channel (`column` 't') or, in MDF4, the channel whose own
    timestamps these are: the one an error blames."""
    own = "" if column == TIME else "its timestamps: "
    if t.size < 2:
        raise DataError(source, channel, f"{own}only {t.size} sample(s)", canonical=column)
    if not np.all(np.isfinite(t)):
        i = int(np.argmax(~np.isfinite(t)))
        raise DataError(
            source, channel, f"{own}timestamp missing, NaN or inf", canonical=column, row=i + 1
        )
    steps = np.diff(t)
    if np.any(steps == 0):
        i = int(np.argmax(steps == 0))
        raise DataError(
            source,
            channel,
            f"{own}duplicated timestamp {t[i]:.6f} s (also at data row {i + 1})",
            canonical=column,
            row=i + 2,
        )
    if np.any(steps < 0):
        i = int(np.argmax(steps < 0))
        raise DataError(
            source,
            channel,
            f"{own}timestamps not monotonic: {t[i]:.6f} s then {t[i + 1]:.6f} s",
            canonical=column,
            row=i + 2,
        )


def time_gaps(t: np.ndarray, max_gap_s: float) -> list[tuple[float, float]]:
    """(last timestamp before, first after) of each hole in a channel's timestamps: a step that
    leaves more than `max_gap_s` without a sample beyond the channel's own (median) interval,
    which would let interpolation invent data the clean stage is not allowed to bridge."""
    steps = np.diff(t)
    if steps.size == 0:
        return []
    holes = np.flatnonzero(steps - np.median(steps) > max_gap_s + 1e-9)
    return [(float(t[i]), float(t[i + 1])) for i in holes]


def resample_channel(
    t: np.ndarray,
    x: np.ndarray,
    grid: np.ndarray,
    rate_hz: float = SAMPLE_RATE_HZ,
    despike: CleanConfig | None = None,
    counts: dict[str, int] | None = None,
) -> np.ndarray:
    """Bring one channel onto the uniform grid (see the module docstring for the method).

    NaN samples stay NaN on the grid wherever they influence it, so that cleaning counts them
    rather than interpolation hiding them.
    """
    native_rate = 1.0 / float(np.median(np.diff(t)))
    nan = ~np.isfinite(x)
    if native_rate > 1.05 * rate_hz:
        ratio = Fraction(rate_hz / native_rate).limit_denominator(64)
        native_rate = rate_hz * ratio.denominator / ratio.numerator
        uniform_t = np.arange(t[0], t[-1] + 0.5 / native_rate, 1.0 / native_rate)
        filled = np.interp(t, t[~nan], x[~nan]) if nan.any() and (~nan).any() else x
        uniform = np.interp(uniform_t, t, filled)
        if despike is not None:
            spikes = channel_spikes(uniform, despike, native_rate)
            if spikes.any():
                good = ~spikes
                uniform[spikes] = np.interp(uniform_t[spikes], uniform_t[good], uniform[good])
                if counts is not None:
                    counts["n"] = counts.get("n", 0) + int(spikes.sum())
        down = sps.resample_poly(uniform, ratio.numerator, ratio.denominator, padtype="line")
        down_t = uniform_t[0] + np.arange(down.size) / rate_hz
        out = np.interp(grid, down_t, down)
    else:
        out = np.interp(grid, t, np.where(nan, 0.0, x))
    if nan.any():
        # a grid point is NaN when the raw sample nearest to it, or either neighbour, is NaN
        idx = np.clip(np.searchsorted(t, grid), 1, t.size - 1)
        out[nan[idx] | nan[idx - 1]] = np.nan
    return out


def to_canonical(
    raw: dict[str, RawChannel],
    channel_map: ChannelMap,
    source: str,
    rate_hz: float = SAMPLE_RATE_HZ,
    despike: CleanConfig | None = None,
    max_gap_s: float = CleanConfig.max_gap_s,
) -> pd.DataFrame:
    """Map, convert to SI and resample raw channels onto one uniform grid; holes in time longer
    than `max_gap_s` stay NaN (attrs["time_gaps"])."""
    present: dict[str, RawChannel] = {}
    for column, spec in channel_map.channels.items():
        if spec.channel not in raw:
            if column in REQUIRED:
                raise missing_channel(
                    source,
                    spec.channel,
                    column,
                    getattr(raw, "available", raw),
                    "required channel missing from the log",
                )
            continue
        channel = raw[spec.channel]
        if channel.unit and channel.unit.strip() not in ("", spec.unit):
            raise DataError(
                source,
                spec.channel,
                f"log says unit '{channel.unit}' but the channel map says '{spec.unit}'",
                canonical=column,
            )
        if np.isfinite(channel.values).sum() == 0:
            if column in REQUIRED:
                raise DataError(
                    source, spec.channel, "holds no finite sample (all missing)", canonical=column
                )
            continue
        if channel.time_channel:
            _check_timestamps(channel.timestamps, source, channel.time_channel, TIME)
        else:
            _check_timestamps(channel.timestamps, source, spec.channel, column)
        present[column] = channel
    late = max(present, key=lambda c: present[c].timestamps[0])
    early = min(present, key=lambda c: present[c].timestamps[-1])
    start, end = present[late].timestamps[0], present[early].timestamps[-1]
    if end - start < 2.0 / rate_hz:
        raise DataError(
            source,
            None,
            f"channels do not overlap in time: '{channel_map.channels[late].channel}' starts at "
            f"{start:.3f} s, '{channel_map.channels[early].channel}' ends at {end:.3f} s",
        )
    first = np.ceil(start * rate_hz - 1e-9) / rate_hz
    n = int(np.floor((end - first) * rate_hz + 1e-9)) + 1
    grid = first + np.arange(n) / rate_hz
    columns = {TIME: grid - grid[0]}
    spikes: dict[str, int] = {}
    holes: dict[tuple[float, float, int], list[str]] = {}
    for column, channel in present.items():
        spec = channel_map.channels[column]
        counts: dict[str, int] = {}
        resampled = resample_channel(
            channel.timestamps, channel.values, grid, rate_hz, despike, counts
        )
        for gap in time_gaps(channel.timestamps, max_gap_s):
            n_blanked = blank_gap(resampled, grid, gap)
            if n_blanked:
                holes.setdefault((*gap, n_blanked), []).append(column)
        columns[column] = spec.to_si(resampled)
        if counts:
            spikes[column] = counts["n"]
    frame = pd.DataFrame({c: columns[c] for c in ALL_COLUMNS if c in columns})
    frame.attrs["spikes_before_resampling"] = spikes
    # the log's own time of the first row (t is shifted to start at zero): what places the
    # simulator's truth, which is on the log's time, on this grid
    frame.attrs["log_time_start_s"] = float(grid[0])
    frame.attrs["time_gaps"] = [
        {
            "start_s": before,
            "end_s": after,
            "length_s": after - before,
            "n_samples": n_blanked,
            "channels": [channel_map.channels[c].channel for c in cols],
            "columns": cols,
        }
        for (before, after, n_blanked), cols in sorted(holes.items())
    ]
    return frame


def blank_gap(values: np.ndarray, grid: np.ndarray, gap: tuple[float, float]) -> int:
    """Set the grid samples strictly inside a hole in time to NaN, in place; how many."""
    lo = int(np.searchsorted(grid, gap[0], side="right"))
    hi = int(np.searchsorted(grid, gap[1], side="left"))
    values[lo:hi] = np.nan
    return max(hi - lo, 0)
