"""Readers for the log formats test benches write, and the mapping onto canonical 100 Hz data.

Every reader returns raw channels as {name: RawChannel(timestamps, values, unit)}; a format with
one time column (CSV, Parquet, MAT) shares it between channels, MDF4 gives each channel its own.

Resampling to the uniform grid: each channel is first linearly interpolated onto a uniform grid
at its own nominal rate (the median sample interval, which absorbs timestamp jitter); a channel
faster than the target is then brought down with scipy's polyphase resampler (an anti-aliasing
FIR), and finally linearly interpolated onto the common 100 Hz grid, which spans the time all
mapped channels cover. A faster channel is despiked at its own rate before the anti-aliasing
filter (pipeline.clean.channel_spikes), because the filter would spread a one-sample glitch
over several samples where the clean stage no longer recognises it; the count of replaced
samples per column is in the frame's attrs["spikes_before_resampling"].
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import signal as sps

from pipeline.clean import CleanConfig, channel_spikes
from pipeline.io.channel_map import ChannelMap
from pipeline.schema import ALL_COLUMNS, REQUIRED, SAMPLE_RATE_HZ, TIME, DataError

FORMATS = {".parquet": "parquet", ".csv": "csv", ".mat": "mat", ".mf4": "mdf4", ".mdf": "mdf4"}


@dataclass(frozen=True)
class RawChannel:
    timestamps: np.ndarray
    values: np.ndarray
    unit: str = ""


def log_format(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix not in FORMATS:
        raise DataError(
            str(path), None, f"unsupported log format '{suffix}'; known: {sorted(FORMATS)}"
        )
    return FORMATS[suffix]


def _table_channels(
    table: pd.DataFrame, channel_map: ChannelMap, source: str
) -> dict[str, RawChannel]:
    time_name = channel_map.time.channel
    if time_name not in table.columns:
        raise DataError(source, time_name, "time channel missing")
    t = channel_map.time.to_si(table[time_name].to_numpy(dtype=float))
    out = {}
    for name in channel_map.source_channels:
        if name in table.columns:
            out[name] = RawChannel(t, pd.to_numeric(table[name], errors="coerce").to_numpy(float))
    return out


def _read_tabular(path: Path, channel_map: ChannelMap, fmt: str) -> dict[str, RawChannel]:
    try:
        table = pd.read_parquet(path) if fmt == "parquet" else pd.read_csv(path)
    except Exception as err:  # pyarrow and the csv parser raise many types for a bad file
        raise DataError(
            str(path), None, f"cannot read {fmt} file (truncated or corrupt?): {err}"
        ) from err
    return _table_channels(table, channel_map, str(path))


def _mat_variables_v5(path: Path) -> dict[str, np.ndarray]:
    from scipy.io import loadmat

    content = loadmat(path, squeeze_me=True, struct_as_record=False)
    variables: dict[str, np.ndarray] = {}
    for key, value in content.items():
        if key.startswith("__"):
            continue
        if hasattr(value, "_fieldnames"):  # one level of struct nesting, e.g. data.VehSpd
            for field_name in value._fieldnames:
                variables[field_name] = np.atleast_1d(getattr(value, field_name))
        else:
            variables[key] = np.atleast_1d(value)
    return variables


def _mat_variables_v73(path: Path) -> dict[str, np.ndarray]:
    import h5py

    variables: dict[str, np.ndarray] = {}
    with h5py.File(path, "r") as handle:

        def visit(name: str, node: object) -> None:
            if isinstance(node, h5py.Dataset) and not name.startswith("#"):
                variables[name.split("/")[-1]] = np.asarray(node[()]).ravel()

        handle.visititems(visit)
    return variables


def _read_mat(path: Path, channel_map: ChannelMap) -> dict[str, RawChannel]:
    import h5py

    try:
        variables = _mat_variables_v73(path) if h5py.is_hdf5(path) else _mat_variables_v5(path)
    except Exception as err:
        raise DataError(
            str(path), None, f"cannot read MAT file (truncated or corrupt?): {err}"
        ) from err
    lengths = {k: v.size for k, v in variables.items()}
    table = pd.DataFrame(
        {
            k: v.astype(float)
            for k, v in variables.items()
            if lengths[k] == lengths.get(channel_map.time.channel)
        }
    )
    return _table_channels(table, channel_map, str(path))


def _read_mdf4(path: Path, channel_map: ChannelMap) -> dict[str, RawChannel]:
    from asammdf import MDF

    try:
        mdf = MDF(path)
    except Exception as err:
        raise DataError(
            str(path), None, f"cannot read MDF4 file (truncated or corrupt?): {err}"
        ) from err
    out = {}
    try:
        for name in channel_map.source_channels:
            if name not in mdf.channels_db:
                continue
            try:
                sig = mdf.get(name)
            except Exception as err:
                raise DataError(str(path), name, f"cannot read channel: {err}") from err
            out[name] = RawChannel(
                np.asarray(sig.timestamps, float),
                np.asarray(sig.samples, float),
                str(sig.unit or ""),
            )
    finally:
        mdf.close()
    return out


def read_raw_channels(path: str | Path, channel_map: ChannelMap) -> dict[str, RawChannel]:
    path = Path(path)
    if not path.exists():
        raise DataError(str(path), None, "log file not found")
    if path.stat().st_size == 0:
        raise DataError(str(path), None, "file is empty")
    fmt = log_format(path)
    if fmt in ("parquet", "csv"):
        return _read_tabular(path, channel_map, fmt)
    if fmt == "mat":
        return _read_mat(path, channel_map)
    return _read_mdf4(path, channel_map)


def _check_timestamps(t: np.ndarray, source: str, channel: str) -> None:
    if t.size < 2:
        raise DataError(source, channel, f"only {t.size} samples")
    if not np.all(np.isfinite(t)):
        raise DataError(source, channel, "timestamps contain NaN or inf")
    steps = np.diff(t)
    if np.any(steps == 0):
        i = int(np.argmax(steps == 0))
        raise DataError(source, channel, f"duplicated timestamp {t[i]:.6f} s at sample {i + 1}")
    if np.any(steps < 0):
        i = int(np.argmax(steps < 0))
        raise DataError(
            source,
            channel,
            f"timestamps not monotonic: {t[i]:.6f} s then {t[i + 1]:.6f} s at sample {i + 1}",
        )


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
) -> pd.DataFrame:
    """Map, convert to SI and resample raw channels onto one uniform grid."""
    present: dict[str, RawChannel] = {}
    for column, spec in channel_map.channels.items():
        if spec.channel not in raw:
            if column in REQUIRED:
                raise DataError(source, spec.channel, f"required channel for '{column}' missing")
            continue
        channel = raw[spec.channel]
        if channel.unit and channel.unit.strip() not in ("", spec.unit):
            raise DataError(
                source,
                spec.channel,
                f"log says unit '{channel.unit}' but the channel map says '{spec.unit}'",
            )
        if np.isfinite(channel.values).sum() == 0:
            if column in REQUIRED:
                raise DataError(source, spec.channel, "channel holds no finite sample")
            continue
        _check_timestamps(channel.timestamps, source, spec.channel)
        present[column] = channel
    start = max(c.timestamps[0] for c in present.values())
    end = min(c.timestamps[-1] for c in present.values())
    if end - start < 2.0 / rate_hz:
        raise DataError(source, None, f"channels do not overlap in time ({start:.3f}..{end:.3f} s)")
    first = np.ceil(start * rate_hz - 1e-9) / rate_hz
    n = int(np.floor((end - first) * rate_hz + 1e-9)) + 1
    grid = first + np.arange(n) / rate_hz
    columns = {TIME: grid - grid[0]}
    spikes: dict[str, int] = {}
    for column, channel in present.items():
        spec = channel_map.channels[column]
        counts: dict[str, int] = {}
        resampled = resample_channel(
            channel.timestamps, channel.values, grid, rate_hz, despike, counts
        )
        columns[column] = spec.to_si(resampled)
        if counts:
            spikes[column] = counts["n"]
    frame = pd.DataFrame({c: columns[c] for c in ALL_COLUMNS if c in columns})
    frame.attrs["spikes_before_resampling"] = spikes
    return frame


def read_log(
    path: str | Path,
    channel_map: ChannelMap,
    rate_hz: float = SAMPLE_RATE_HZ,
    despike: CleanConfig | None = None,
) -> pd.DataFrame:
    """One log file as a canonical frame at `rate_hz`, time starting at zero."""
    raw = read_raw_channels(path, channel_map)
    return to_canonical(raw, channel_map, str(path), rate_hz, despike)
