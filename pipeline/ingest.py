"""Ingest: a folder of vendor logs plus a catalogue becomes the canonical dataset."""

from __future__ import annotations

import csv
import logging
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from pipeline.clean import CleanConfig
from pipeline.io.canonical import content_hash
from pipeline.io.channel_map import ChannelMap
from pipeline.io.logs import FORMATS, read_log
from pipeline.schema import ALL_COLUMNS, TIME, DataError

log = logging.getLogger(__name__)

CATALOGUE_COLUMNS = ("file", "manoeuvre_id", "type", "esc")


@dataclass
class IngestReport:
    """What ingest saw: per file, the samples and NaNs per channel; warnings for the user."""

    files: dict[str, dict] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)

    def warn(self, message: str) -> None:
        log.warning(message)
        self.warnings.append(message)


def _parse_esc(value: str, source: str, line: int) -> bool | None:
    text = value.strip().lower()
    if text == "":
        return None
    if text in ("true", "1", "on", "yes"):
        return True
    if text in ("false", "0", "off", "no"):
        return False
    raise DataError(
        source, None, f"'{value}' is not on/off, true/false or empty", line=line, column="esc"
    )


def _catalogue_lines(path: Path) -> tuple[list[str], list[tuple[int, list[str]]]]:
    """The header and the (line number, stripped cells) of each non-blank row. Read with the
    csv module rather than pandas, which neither keeps line numbers nor rejects a row with
    more cells than the header (an unquoted comma in a name)."""
    source = str(path)
    try:
        with path.open(newline="", encoding="utf-8-sig") as handle:  # -sig: Excel's BOM
            reader = csv.reader(handle)
            header = [cell.strip() for cell in next(reader, [])]
            rows = [
                (reader.line_num, [cell.strip() for cell in cells])
                for cells in reader
                if any(cell.strip() for cell in cells)
            ]
    except UnicodeDecodeError as err:
        raise DataError(source, None, f"not UTF-8 text: {err}") from None
    except csv.Error as err:
        raise DataError(source, None, f"not a valid CSV file: {err}") from None
    return header, rows


def read_catalogue(path: str | Path) -> pd.DataFrame:
    """The manoeuvre metadata file next to the logs: file, manoeuvre_id, type and optionally
    esc (on/off, true/false or empty: None). The index is each row's line number in the file
    (the header is line 1), which every error about a row names."""
    path = Path(path)
    source = str(path)
    if not path.exists():
        raise DataError(source, None, "catalogue file not found next to the logs")
    header, rows = _catalogue_lines(path)
    missing = [c for c in CATALOGUE_COLUMNS if c not in header and c != "esc"]
    if missing:
        raise DataError(
            source,
            None,
            f"catalogue column missing (needed: {list(CATALOGUE_COLUMNS[:3])}, esc optional; "
            f"the header has {header})",
            line=1,
            column=missing[0],
        )
    records = []
    for line, cells in rows:
        if len(cells) > len(header):
            raise DataError(
                source, None, f"{len(cells)} cells, the header has {len(header)}", line=line
            )
        record = dict(zip(header, cells + [""] * (len(header) - len(cells)), strict=True))
        for column in CATALOGUE_COLUMNS[:3]:
            if not record[column]:
                raise DataError(source, None, "empty cell", line=line, column=column)
        if any(sep in record["manoeuvre_id"] for sep in "/\\"):
            # the id names the manoeuvre's file in data/canonical
            raise DataError(
                source, None, "a path separator in the id", line=line, column="manoeuvre_id"
            )
        records.append(
            {
                "file": record["file"],
                "manoeuvre_id": record["manoeuvre_id"],
                "type": record["type"],  # any name, kept as given
                "esc": _parse_esc(record.get("esc", ""), source, line),
            }
        )
    table = pd.DataFrame(
        records, columns=list(CATALOGUE_COLUMNS), index=pd.Index([n for n, _ in rows], name="line")
    )
    for column in ("manoeuvre_id", "file"):
        repeated = table[column].duplicated()
        if repeated.any():
            line = int(table.index[repeated.to_numpy()][0])
            value = table.loc[line, column]
            first = int(table.index[(table[column] == value).to_numpy()][0])
            raise DataError(
                source,
                None,
                f"'{value}' is listed twice (also line {first})",
                line=line,
                column=column,
            )
    return table


def list_logs(log_dir: str | Path, catalogue_name: str = "catalogue.csv") -> list[Path]:
    """The log files of a folder; the catalogue next to them is not one of them."""
    log_dir = Path(log_dir)
    if not log_dir.is_dir():
        raise DataError(str(log_dir), None, "log folder does not exist")
    logs = sorted(
        p
        for p in log_dir.iterdir()
        if p.is_file() and p.suffix.lower() in FORMATS and p.name != catalogue_name
    )
    if not logs:
        raise DataError(str(log_dir), None, f"no logs in the folder (looked for {sorted(FORMATS)})")
    return logs


def ingest_file(
    path: Path,
    channel_map: ChannelMap,
    rate_hz: float,
    despike: CleanConfig | None = None,
    max_gap_s: float = CleanConfig.max_gap_s,
    lenient: bool = False,
) -> tuple[pd.DataFrame, dict]:
    """One log as a canonical frame, with what the report needs: per-channel NaN and spike
    counts, the holes in time left NaN, and (`lenient`, ingest.on_error: skip) the repairs
    made instead of failing (a CSV cut short, text in numeric cells)."""
    repairs: list[str] | None = [] if lenient else None
    frame = read_log(path, channel_map, rate_hz, despike, max_gap_s, repairs)
    spikes = frame.attrs.get("spikes_before_resampling", {})
    gaps = frame.attrs.get("time_gaps", [])
    frame = frame.loc[:, [c for c in ALL_COLUMNS if c in frame.columns]]
    entry = {
        "n_samples": len(frame),
        "nan_samples": {
            c: int(frame[c].isna().sum()) for c in frame.columns if frame[c].isna().any()
        },
        "channels": list(frame.columns),
        "spikes_before_resampling": spikes,
        "time_gaps": gaps,
        "repairs": repairs or [],
    }
    return frame, entry


def file_warnings(path: str | Path, entry: dict) -> list[str]:
    """The warnings an ingested log's report entry calls for, one line each."""
    out = [f"{path}: {repair}" for repair in entry.get("repairs", [])]
    signals = [c for c in entry.get("channels", []) if c != TIME]
    for gap in entry.get("time_gaps", []):
        columns = "every channel" if gap["columns"] == signals else f"channels {gap['channels']}"
        out.append(
            f"{path}: time gap, no sample from {gap['start_s']:.3f} s to {gap['end_s']:.3f} s "
            f"(log time; {gap['length_s']:.3f} s) in {columns}: not interpolated, "
            f"{gap['n_samples']} samples left invalid, so cleaning cuts the manoeuvre there"
        )
    for column, count in entry.get("nan_samples", {}).items():
        out.append(f"{path}, channel '{column}': {count} NaN samples (cleaned later)")
    return out


def match_catalogue(
    logs: list[Path], catalogue: pd.DataFrame, catalogue_path: str, report: IngestReport
) -> pd.DataFrame:
    """Catalogue rows for the logs present; a listed file that is absent is an error, a log that
    is not listed is ingested with type 'unknown' and a warning."""
    by_name = {p.name: p for p in logs}
    absent = [(line, f) for line, f in catalogue["file"].items() if f not in by_name]
    if absent:
        line, name = absent[0]
        folder = Path(catalogue_path).parent
        why = (
            f"not a log format ingest reads ({sorted(FORMATS)})"
            if (folder / name).is_file()
            else "not found in the folder"
        )
        more = (
            f" ({len(absent) - 1} more absent: {[f for _, f in absent[1:6]]})"
            if len(absent) > 1
            else ""
        )
        raise DataError(
            catalogue_path,
            None,
            f"listed log '{name}' {why}{more}",
            line=line if catalogue.index.name == "line" else None,
            column="file",
        )
    listed = set(catalogue["file"])
    extra = [p.name for p in logs if p.name not in listed]
    rows = catalogue
    if extra:
        # an unlisted log takes its file name as id: it must not replace another manoeuvre
        taken = set(catalogue["manoeuvre_id"])
        for name in extra:
            if Path(name).stem in taken:
                raise DataError(
                    str(Path(catalogue_path).parent / name),
                    None,
                    f"not in the catalogue, and its id '{Path(name).stem}' (the file name) is "
                    f"taken by another manoeuvre: list it in {catalogue_path}",
                )
            taken.add(Path(name).stem)
        report.warn(
            f"{catalogue_path}: {len(extra)} logs not in the catalogue, ingested as type 'unknown': {extra[:5]}"
        )
        rows = pd.concat(
            [
                catalogue,
                pd.DataFrame(
                    {
                        "file": extra,
                        "manoeuvre_id": [Path(e).stem for e in extra],
                        "type": "unknown",
                        "esc": None,
                    }
                ),
            ],
            ignore_index=True,
        )
    return rows


def manifest_row(row: pd.Series, frame: pd.DataFrame, rate_hz: float) -> dict:
    return {
        "manoeuvre_id": row["manoeuvre_id"],
        "type": row["type"],
        "esc": row["esc"],
        "source_file": row["file"],
        "n_samples": len(frame),
        "duration_s": len(frame) / rate_hz,
        "content_hash": content_hash(frame),
    }
