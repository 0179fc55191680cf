"""Readers of the log formats test benches write: CSV, Parquet, MAT (v5 and v7.3, nested
structs and groups by dotted path) and MDF4, each to the mapped channels as logged.

Every reader returns raw channels as {name: RawChannel(timestamps, values, unit)}; a format with
one time column (CSV, Parquet, MAT) shares it between channels, MDF4 gives each channel its own.

A defect a reader can repair (the incomplete last row of a CSV cut short, text in a numeric
cell) is an error, unless the caller passes a `repairs` list: then the complete part is kept and
each repair is described in the list. Bringing the channels onto the canonical grid is
pipeline.io.resample's job; pipeline.io.logs.read_log does both.
"""

from __future__ import annotations

import csv
import gc
import re
import sys
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pipeline.io.channel_map import ChannelMap
from pipeline.schema import TIME, DataError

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
