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

Missing data is never made up. A hole in a channel's timestamps longer than `max_gap_s` beyond
its own sample interval (the clean stage's limit for what it bridges) is left NaN on the grid,
so that cleaning cuts the manoeuvre there instead of interpolation filling it with a straight
line; the holes are in attrs["time_gaps"]. A defect a reader can repair (the incomplete last
row of a CSV cut short, text in a numeric cell) is an error, unless the caller passes a
`repairs` list: then the complete part is kept and each repair is described in the list.
"""

from __future__ import annotations

import csv
import gc
import re
import sys
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from scipy import signal as sps

from pipeline.clean import CleanConfig, channel_spikes
from pipeline.io.channel_map import ChannelMap
from pipeline.schema import ALL_COLUMNS, REQUIRED, SAMPLE_RATE_HZ, TIME, DataError

FORMATS = {".parquet": "parquet", ".csv": "csv", ".mat": "mat", ".mf4": "mdf4", ".mdf": "mdf4"}

# CSV cells that mean "no sample" (empty, or NaN as numpy and pandas write it); any other text
# in a numeric column ("n/a", a decimal comma "1,5") is bad input, not a missing sample
_CSV_MISSING = ["", "nan", "NaN", "-nan", "-NaN"]
# what the readers' messages say when a file ends early (pyarrow, asammdf, h5py, scipy, pandas)
_TRUNCATION_SIGNS = (
    "truncated",
    "exceeds the file size",
    "seek out of range",
    "could not read bytes",
    "eof inside string",
    "unexpected end",
)


@dataclass(frozen=True)
class RawChannel:
    timestamps: np.ndarray
    values: np.ndarray
    unit: str = ""
    # the log's time channel where channels share one (CSV, Parquet, MAT); None for MDF4,
    # whose channels carry their own timestamps: what a timestamp error blames
    time_channel: str | None = None


def log_format(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix not in FORMATS:
        raise DataError(
            str(path), None, f"unsupported log format '{suffix}'; known: {sorted(FORMATS)}"
        )
    return FORMATS[suffix]


def _read_failure(path: Path, fmt: str, err: Exception, channel: str | None = None) -> DataError:
    """A reader's exception as one line: 'truncated' when the file ends early, else corrupt."""
    text = str(err).lower()
    if _parquet_cut_short(path) or any(sign in text for sign in _TRUNCATION_SIGNS):
        size = path.stat().st_size
        return DataError(
            str(path),
            channel,
            f"truncated: the {fmt} file ends early ({size} bytes), nothing kept ({err})",
        )
    return DataError(str(path), channel, f"cannot read the {fmt} file (corrupt?): {err}")


def _parquet_cut_short(path: Path) -> bool:
    """A Parquet file starts and ends with b'PAR1'; one cut short has lost its footer."""
    if path.suffix.lower() != ".parquet" or path.stat().st_size < 8:
        return False
    with path.open("rb") as handle:
        head = handle.read(4)
        handle.seek(-4, 2)
        return head == b"PAR1" and handle.read(4) != b"PAR1"


def _numeric(
    values: pd.Series, source: str, channel: str, column: str, repairs: list[str] | None
) -> np.ndarray:
    """A column as floats; a cell that holds text rather than a number is an error naming the
    first such row, or with `repairs` a missing sample and a note."""
    if pd.api.types.is_numeric_dtype(values):
        return values.to_numpy(dtype=float)
    numbers = pd.to_numeric(values, errors="coerce")
    text = (numbers.isna() & values.notna()).to_numpy()
    if text.any():
        first = int(np.argmax(text))
        cell = str(values.iloc[first])
        comma = (
            " (a decimal comma? write 1.5, not 1,5)" if re.fullmatch(r"[-+]?\d+,\d+", cell) else ""
        )
        n_text = int(text.sum())
        others = f" (the first of {n_text} such cells)" if n_text > 1 else ""
        problem = f"'{cell}' is not a number{comma}{others}"
        if repairs is None:
            raise DataError(source, channel, problem, canonical=column, row=first + 1)
        repairs.append(
            f"channel '{channel}' ({column}), data row {first + 1}: {problem}; "
            "read as missing samples"
        )
    return numbers.to_numpy(dtype=float)


def missing_channel(
    source: str, name: str, column: str, available: Iterable[str], what: str
) -> DataError:
    """The error of a channel the log does not hold, with the names it holds that come
    closest (or, with none close, the first few it holds)."""
    import difflib

    names = [str(n) for n in available]
    close = difflib.get_close_matches(name, names, n=5, cutoff=0.5)
    if close:
        hint = f"; closest names in the file: {', '.join(close)}"
    elif names:
        shown = ", ".join(sorted(names)[:10])
        hint = f"; the file holds {len(names)} channels, e.g. {shown}"
    else:
        hint = "; the file holds no channel"
    return DataError(source, name, what + hint, canonical=column)


def _table_channels(
    table: pd.DataFrame, channel_map: ChannelMap, source: str, repairs: list[str] | None = None
) -> dict[str, RawChannel]:
    time_name = channel_map.time.channel
    if time_name not in table.columns:
        raise missing_channel(source, time_name, TIME, table.columns, "time channel missing")
    # text in the time channel is never repaired: a sample without a time has no place
    t = channel_map.time.to_si(_numeric(table[time_name], source, time_name, TIME, None))
    out = {}
    for column, spec in channel_map.channels.items():
        if spec.channel in table.columns and spec.channel not in out:
            values = _numeric(table[spec.channel], source, spec.channel, column, repairs)
            out[spec.channel] = RawChannel(t, values, time_channel=time_name)
    return out


def _incomplete_last_row(path: Path, n_fields: int) -> str | None:
    """Why the last row of a CSV is incomplete, or None: a writer cut short leaves a last line
    without its newline, or with fewer fields than the header."""
    with path.open("rb") as handle:
        handle.seek(0, 2)
        handle.seek(max(0, handle.tell() - 65536))
        tail = handle.read()
    if not tail.endswith(b"\n"):
        return "no newline at its end"
    lines = [line for line in tail.splitlines() if line.strip()]
    fields = next(csv.reader([lines[-1].decode("utf-8", "replace")])) if lines else []
    if len(fields) < n_fields:
        return f"{len(fields)} of {n_fields} fields"
    return None


def _read_csv(path: Path, repairs: list[str] | None) -> pd.DataFrame:
    try:
        table = pd.read_csv(path, keep_default_na=False, na_values=_CSV_MISSING)
    except Exception as err:  # the csv parser raises many types for a bad file
        raise _read_failure(path, "csv", err) from None
    if table.empty:
        raise DataError(str(path), None, "no data rows: the file holds only a header")
    why = _incomplete_last_row(path, table.shape[1])
    if why is not None:
        kept = len(table) - 1
        if repairs is None or kept == 0:
            raise DataError(
                str(path), None, f"truncated: last row incomplete ({why}), {kept} complete rows"
            )
        repairs.append(f"truncated: last row incomplete ({why}), kept {kept} rows")
        table = table.iloc[:kept]
    return table


def _read_tabular(
    path: Path, channel_map: ChannelMap, fmt: str, repairs: list[str] | None = None
) -> dict[str, RawChannel]:
    if fmt == "csv":
        table = _read_csv(path, repairs)
    else:
        try:
            table = pd.read_parquet(path)
        except Exception as err:  # pyarrow raises many types for a bad file
            raise _read_failure(path, fmt, err) from None
        if table.empty:
            raise DataError(str(path), None, "no data rows")
    return RawChannels(_table_channels(table, channel_map, str(path), repairs), table.columns)


class RawChannels(dict):
    """A reader's mapped channels by their log name, and every channel name the file holds
    (`available`: what a missing channel's error offers instead)."""

    def __init__(self, channels: dict[str, RawChannel], available: Iterable[str]) -> None:
        super().__init__(channels)
        self.available = tuple(available)


def _struct_leaves(value: Any, path: str, out: dict[str, np.ndarray]) -> None:
    """The numeric leaves of a MAT v5 value by dotted path, at any depth of struct nesting
    (scipy's mat_struct); struct arrays, cells and text are not channels."""
    if hasattr(value, "_fieldnames"):
        for field_name in value._fieldnames:
            _struct_leaves(getattr(value, field_name), f"{path}.{field_name}", out)
        return
    array = np.atleast_1d(np.asarray(value))
    if array.dtype.kind in "biuf":
        out[path] = array


def _mat_variables_v5(path: Path) -> dict[str, np.ndarray]:
    from scipy.io import loadmat

    content = loadmat(path, squeeze_me=True, struct_as_record=False)
    variables: dict[str, np.ndarray] = {}
    for key, value in content.items():
        if not key.startswith("__"):
            _struct_leaves(value, key, variables)
    return variables


def _mat_variables_v73(path: Path) -> dict[str, np.ndarray]:
    import h5py

    variables: dict[str, np.ndarray] = {}
    with h5py.File(path, "r") as handle:

        def visit(name: str, node: object) -> None:
            # MATLAB keeps the targets of cell and string references under #refs#
            if isinstance(node, h5py.Dataset) and not name.startswith("#"):
                array = np.asarray(node[()])
                if array.dtype.kind in "biuf":
                    variables[name.replace("/", ".")] = array.ravel()

        handle.visititems(visit)
    return variables


def resolve_channel(available: Iterable[str], name: str, source: str, column: str) -> str | None:
    """The variable of a nested log (MAT struct fields, HDF5 groups, MDF4 channel groups:
    dotted paths such as `OxTSData.vxCG_mps`) that a channel map's `name` means: the path itself, else the one
    variable whose path ends in `.name` (a bare field name, or a shorter path). Two or more
    such variables are an error that lists them; none is None (the channel is missing)."""
    names = list(available)
    if name in names:
        return name
    candidates = sorted(n for n in names if n.endswith("." + name))
    if len(candidates) > 1:
        raise DataError(
            source,
            name,
            f"ambiguous: {len(candidates)} variables end in '{name}' ({', '.join(candidates)}); "
            "give the channel map the full path",
            canonical=column,
        )
    return candidates[0] if candidates else None


def _read_mat(
    path: Path, channel_map: ChannelMap, repairs: list[str] | None = None
) -> dict[str, RawChannel]:
    import h5py

    try:
        variables = _mat_variables_v73(path) if h5py.is_hdf5(path) else _mat_variables_v5(path)
    except Exception as err:
        raise _read_failure(path, "MAT", err) from None
    # each channel map name onto its variable: the table's columns are the map's names
    wanted = {TIME: channel_map.time.channel} | {
        column: spec.channel for column, spec in channel_map.channels.items()
    }
    resolved: dict[str, np.ndarray] = {}
    for column, name in wanted.items():
        found = resolve_channel(variables, name, str(path), column)
        if found is not None:
            resolved[name] = variables[found].ravel()
    time_name = channel_map.time.channel
    if time_name not in resolved:
        raise missing_channel(str(path), time_name, TIME, variables, "time channel missing")
    n_time = resolved[time_name].size
    for column, spec in channel_map.channels.items():
        values = resolved.get(spec.channel)
        if n_time is not None and values is not None and values.size != n_time:
            # one time vector per file: a channel of another length cannot be placed on it
            raise DataError(
                str(path),
                spec.channel,
                f"{values.size} samples, but the time channel '{time_name}' has {n_time}",
                canonical=column,
            )
    table = pd.DataFrame({k: v for k, v in resolved.items() if v.size == n_time})
    return RawChannels(_table_channels(table, channel_map, str(path), repairs), variables)


def _quiet_asammdf(previous: Callable[[Any], None]) -> Callable[[Any], None]:
    """An unraisable-exception hook that drops the error asammdf's half-built reader raises in
    its __del__ after a failed open (it would print a traceback for a file already reported)."""

    def hook(unraisable: Any) -> None:
        if not getattr(unraisable.object, "__qualname__", "").startswith("MDF"):
            previous(unraisable)

    return hook


def _open_mdf(path: Path) -> Any:
    from asammdf import MDF

    previous = sys.unraisablehook
    sys.unraisablehook = _quiet_asammdf(previous)
    try:
        try:
            return MDF(path)
        except Exception as err:
            failure = _read_failure(path, "MDF4", err)
        gc.collect()  # the failed reader goes now, under the quiet hook
        raise failure
    finally:
        sys.unraisablehook = previous


def _mdf_group_name(mdf: Any, index: int) -> str:
    """A channel group's name in a channel path: its acquisition name, else its comment (what
    pipeline.sim.vendor and many loggers write), else `group<index>`."""
    group = mdf.groups[index].channel_group
    for name in (getattr(group, "acq_name", ""), getattr(group, "comment", "")):
        name = str(name or "").strip()
        if name and "\n" not in name:
            return name
    return f"group{index}"


def mdf_channel_paths(mdf: Any) -> dict[str, tuple[int, int]]:
    """Every channel of an open MDF by `<group>.<channel>` path, with its (group, index): a
    channel name that several groups hold (an INS's `ax` and the CAN's) is addressed by its
    group, one that only one group holds by its bare name too (resolve_channel)."""
    paths: dict[str, tuple[int, int]] = {}
    for name, occurrences in mdf.channels_db.items():
        if name.startswith("$"):
            continue
        for group, index in occurrences:
            path = f"{_mdf_group_name(mdf, group)}.{name}"
            if path in paths:  # two unnamed-alike groups: the index tells them apart
                path = f"group{group}.{name}"
            paths[path] = (group, index)
    return paths


def _read_mdf4(path: Path, channel_map: ChannelMap) -> dict[str, RawChannel]:
    mdf = _open_mdf(path)
    out = {}
    try:
        paths = mdf_channel_paths(mdf)
        for column, spec in channel_map.channels.items():
            name = spec.channel
            found = resolve_channel(paths, name, str(path), column)
            if found is None or name in out:
                continue
            try:
                sig = mdf.get(group=paths[found][0], index=paths[found][1])
            except Exception as err:
                failure = _read_failure(path, "MDF4", err, name)
                raise DataError(
                    str(path), name, f"cannot read channel: {failure.problem}", canonical=column
                ) from None
            try:
                values = np.asarray(sig.samples, float)
            except (TypeError, ValueError):
                raise DataError(
                    str(path),
                    name,
                    f"not numeric (samples of type {sig.samples.dtype})",
                    canonical=column,
                ) from None
            out[name] = RawChannel(np.asarray(sig.timestamps, float), values, str(sig.unit or ""))
        available = list(paths)
    finally:
        mdf.close()
    return RawChannels(out, available)


def read_raw_channels(
    path: str | Path, channel_map: ChannelMap, repairs: list[str] | None = None
) -> dict[str, RawChannel]:
    """The mapped channels of a log as logged. `repairs`: None makes every defect an error; a
    list lets a reader keep the complete part of a CSV cut short and read text cells as
    missing samples, each repair described in the list."""
    path = Path(path)
    if not path.exists():
        raise DataError(str(path), None, "log file not found")
    if path.stat().st_size == 0:
        raise DataError(str(path), None, "file is empty")
    fmt = log_format(path)
    if fmt in ("parquet", "csv"):
        return _read_tabular(path, channel_map, fmt, repairs)
    if fmt == "mat":
        return _read_mat(path, channel_map, repairs)
    return _read_mdf4(path, channel_map)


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


def read_log(
    path: str | Path,
    channel_map: ChannelMap,
    rate_hz: float = SAMPLE_RATE_HZ,
    despike: CleanConfig | None = None,
    max_gap_s: float = CleanConfig.max_gap_s,
    repairs: list[str] | None = None,
) -> pd.DataFrame:
    """One log file as a canonical frame at `rate_hz`, time starting at zero (see the module
    docstring for `max_gap_s` and `repairs`)."""
    raw = read_raw_channels(path, channel_map, repairs)
    return to_canonical(raw, channel_map, str(path), rate_hz, despike, max_gap_s)
