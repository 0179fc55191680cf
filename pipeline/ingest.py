"""Ingest: a folder of vendor logs plus a catalogue becomes the canonical dataset."""

from __future__ import annotations

import csv
import logging
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm import tqdm

from pipeline.clean import SEGMENT_SEP, CleanConfig, segment_origin
from pipeline.io.canonical import content_hash
from pipeline.io.channel_map import ChannelMap, load_channel_map
from pipeline.io.logs import read_log
from pipeline.io.readers import FORMATS
from pipeline.schema import (
    ALL_COLUMNS,
    MANOEUVRE_SETS,
    POWERED_TEST,
    TIME,
    TRUTH,
    DataError,
)
from pipeline.settings import SettingsError

log = logging.getLogger(__name__)

CATALOGUE_COLUMNS = ("file", "manoeuvre_id", "type", "esc", "set")
# where the simulator (pipeline.sim) writes each manoeuvre's noise-free truth, next to the logs:
# truth/<manoeuvre_id>.parquet with t (the log's time, s) and beta (rad). A user's own logs
# have no such folder: the canonical frames then simply lack the truth column
TRUTH_DIR = "truth"
TRUTH_SOURCE_COLUMN = "beta"
ON_ERROR_MODES = ("fail", "skip")


@dataclass(frozen=True)
class DataSettings:
    """params.yaml `data:`, the campaign the pipeline runs on (README, "Bring your own logs";
    read with pipeline.settings.from_params)."""

    simulate: list[str]  # the simulated campaigns dvc.yaml writes; [] for your own logs
    log_dir: str  # the folder ingest reads
    channel_map: str  # the channel map file: vendor channel names and units -> canonical
    catalogue: str  # the catalogue's file name, next to the logs

    def __post_init__(self) -> None:
        if not isinstance(self.simulate, list):
            raise SettingsError(
                f"params.yaml: 'data.simulate' must be a list of campaign names ([] for your "
                f"own logs), got {self.simulate!r}"
            )


@dataclass(frozen=True)
class IngestSettings:
    """params.yaml `ingest:` (read with pipeline.settings.from_params)."""

    sample_rate_hz: float  # the canonical grid
    despike_fast_channels: bool  # despike channels faster than the grid first (clean's rules)
    on_error: str  # fail, or skip an unreadable log with a counted warning
    workers: int  # processes reading logs

    def __post_init__(self) -> None:
        if self.on_error not in ON_ERROR_MODES:
            raise SettingsError(
                f"params.yaml: ingest.on_error is '{self.on_error}', not fail or skip"
            )
        object.__setattr__(self, "sample_rate_hz", float(self.sample_rate_hz))
        object.__setattr__(self, "workers", int(self.workers))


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


def _parse_set(value: str, source: str, line: int) -> str:
    value = value.strip()
    if value not in MANOEUVRE_SETS:
        raise DataError(
            source,
            None,
            f"'{value}' is not a manoeuvre set (empty, or '{POWERED_TEST}': held out for "
            f"evaluate only)",
            line=line,
            column="set",
        )
    return value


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
    missing = [c for c in CATALOGUE_COLUMNS[:3] if c not in header]
    if missing:
        raise DataError(
            source,
            None,
            f"catalogue column missing (needed: {list(CATALOGUE_COLUMNS[:3])}, esc and set "
            f"optional; "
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
        if segment_origin(record["manoeuvre_id"]) != record["manoeuvre_id"]:
            # clean names the segments it cuts at holes so; the split groups them by it
            raise DataError(
                source,
                None,
                f"an id ending in '{SEGMENT_SEP}<number>' (the names of clean's segments)",
                line=line,
                column="manoeuvre_id",
            )
        records.append(
            {
                "file": record["file"],
                "manoeuvre_id": record["manoeuvre_id"],
                "type": record["type"],  # any name, kept as given
                "esc": _parse_esc(record.get("esc", ""), source, line),
                "set": _parse_set(record.get("set", ""), source, line),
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


def truth_file(log_dir: str | Path, manoeuvre_id: str) -> Path | None:
    """The simulator's truth file of a manoeuvre, or None (a user's own logs)."""
    path = Path(log_dir) / TRUTH_DIR / f"{manoeuvre_id}.parquet"
    return path if path.is_file() else None


def truth_on_grid(truth: pd.DataFrame, t: np.ndarray, source: str = "truth") -> np.ndarray:
    """The noise-free beta of a truth table (t, beta) at the log times `t` (linear
    interpolation; NaN outside the table, never a held end value)."""
    if TIME not in truth.columns or TRUTH_SOURCE_COLUMN not in truth.columns:
        raise DataError(source, None, f"a truth table needs columns '{TIME}' and 'beta'")
    tt = truth[TIME].to_numpy(dtype=float)
    beta = truth[TRUTH_SOURCE_COLUMN].to_numpy(dtype=float)
    out = np.interp(t, tt, beta)
    # a microsecond of slack: a grid instant on the table's first or last stamp is inside
    outside = (t < tt[0] - 1e-6) | (t > tt[-1] + 1e-6)
    out[outside] = np.nan
    return out


def ingest_file(
    path: Path,
    channel_map: ChannelMap,
    rate_hz: float,
    despike: CleanConfig | None = None,
    max_gap_s: float = CleanConfig.max_gap_s,
    lenient: bool = False,
    truth: Path | None = None,
) -> tuple[pd.DataFrame, dict]:
    """One log as a canonical frame, with what the report needs: per-channel NaN and spike
    counts, the holes in time left NaN, and (`lenient`, ingest.on_error: skip) the repairs
    made instead of failing (a CSV cut short, text in numeric cells). With `truth` (the
    simulator's truth file of this manoeuvre) the frame also carries its noise-free beta as
    schema.TRUTH, on the same grid."""
    repairs: list[str] | None = [] if lenient else None
    frame = read_log(path, channel_map, rate_hz, despike, max_gap_s, repairs)
    spikes = frame.attrs.get("spikes_before_resampling", {})
    gaps = frame.attrs.get("time_gaps", [])
    t0 = float(frame.attrs.get("log_time_start_s", 0.0))
    frame = frame.loc[:, [c for c in ALL_COLUMNS if c in frame.columns]]
    if truth is not None:
        table = pd.read_parquet(truth)
        frame[TRUTH] = truth_on_grid(table, frame[TIME].to_numpy() + t0, str(truth))
    entry = {
        "n_samples": len(frame),
        "nan_samples": {
            c: int(frame[c].isna().sum()) for c in frame.columns if frame[c].isna().any()
        },
        "channels": list(frame.columns),
        "spikes_before_resampling": spikes,
        "time_gaps": gaps,
        "repairs": repairs or [],
        "truth": truth.name if truth is not None else None,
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
                        "set": "",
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
        "set": row["set"],
        "source_file": row["file"],
        "n_samples": len(frame),
        "duration_s": len(frame) / rate_hz,
        "content_hash": content_hash(frame),
    }


def _ingest_one(job: tuple) -> tuple[str, pd.DataFrame | None, dict, DataError | None]:
    path, channel_map, rate_hz, despike, max_gap_s, lenient, truth = job
    try:
        frame, entry = ingest_file(path, channel_map, rate_hz, despike, max_gap_s, lenient, truth)
        return path.name, frame, entry, None
    except DataError as err:  # comes back whole (DataError pickles its fields)
        return path.name, None, {"error": str(err)}, err


@dataclass
class IngestResult:
    """What `ingest_campaign` made of a folder of logs: the canonical frames by manoeuvre id,
    their manifest, and the report (per log, and the warnings)."""

    log_dir: Path
    n_logs: int
    frames: dict[str, pd.DataFrame]
    manifest: pd.DataFrame
    log_report: IngestReport
    errors: list[DataError]  # the logs skipped (ingest.on_error: skip)

    @property
    def n_skipped(self) -> int:
        return self.n_logs - len(self.frames)

    @property
    def duration_min(self) -> float:
        return float(self.manifest["duration_s"].sum() / 60) if self.frames else 0.0

    def spikes(self) -> dict[str, int]:
        """Samples despiked before resampling, per channel, over every log."""
        spikes: dict[str, int] = {}
        for entry in self.log_report.files.values():
            for column, n in entry.get("spikes_before_resampling", {}).items():
                spikes[column] = spikes.get(column, 0) + n
        return spikes

    def report(self) -> dict:
        """reports/ingest.json."""
        return {
            "n_logs": self.n_logs,
            "n_ingested": len(self.frames),
            "n_skipped": self.n_skipped,
            "n_with_truth": self.n_with_truth,
            "spikes_before_resampling": self.spikes(),
            "warnings": self.log_report.warnings,
            "files": self.log_report.files,
        }

    def nothing_ingested(self, report_path: str | Path) -> DataError:
        """The error for a campaign whose every log was skipped."""
        return DataError(
            str(self.log_dir),
            None,
            f"nothing ingested: all {self.n_logs} logs skipped (ingest.on_error: skip), e.g. "
            f"{self.errors[0]}; every reason is in {report_path}",
        )

    @property
    def n_with_truth(self) -> int:
        """Manoeuvres that carry the simulator's noise-free beta (0 for a user's own logs)."""
        return sum(TRUTH in f.columns for f in self.frames.values())

    def metrics(self) -> dict[str, float]:
        return {
            "n_manoeuvres": len(self.frames),
            "n_with_truth": self.n_with_truth,
            "n_skipped": self.n_skipped,
            "n_spikes_before_resampling": sum(self.spikes().values()),
            "duration_min": self.duration_min,
            "n_warnings": len(self.log_report.warnings),
        }


def ingest_campaign(
    data: DataSettings, settings: IngestSettings, clean: CleanConfig
) -> IngestResult:
    """Every log of `data.log_dir` that its catalogue lists (or not: type 'unknown'), mapped by
    `data.channel_map`, on the canonical grid, read by `settings.workers` processes. A log that
    cannot be read is an error (`settings.on_error: fail`) or skipped with a warning (`skip`,
    which also repairs what it can, each repair a warning). Channels logged faster than the
    grid are despiked at their own rate with `clean`'s thresholds (`despike_fast_channels`); a
    hole in time longer than `clean.max_gap_s` is left invalid, never interpolated."""
    log_dir = Path(data.log_dir)
    channel_map = load_channel_map(data.channel_map)
    catalogue_path = log_dir / data.catalogue
    catalogue = read_catalogue(catalogue_path)
    logs = list_logs(log_dir, data.catalogue)
    report = IngestReport()
    rows = match_catalogue(logs, catalogue, str(catalogue_path), report)
    log.info("ingesting %d logs from %s with %s", len(rows), log_dir, data.channel_map)
    despike = clean if settings.despike_fast_channels else None
    rate_hz, lenient = settings.sample_rate_hz, settings.on_error == "skip"
    max_gap_s = float(clean.max_gap_s)
    jobs = [
        (log_dir / f, channel_map, rate_hz, despike, max_gap_s, lenient, truth_file(log_dir, i))
        for f, i in zip(rows["file"], rows["manoeuvre_id"], strict=True)
    ]
    with ProcessPoolExecutor(max_workers=settings.workers) as pool:
        results = list(
            tqdm(
                pool.map(_ingest_one, jobs, chunksize=4),
                total=len(jobs),
                desc="ingest",
                disable=None,
            )
        )
    frames: dict[str, pd.DataFrame] = {}
    manifest = []
    errors = []
    for (_, row), (name, frame, entry, error) in zip(rows.iterrows(), results, strict=True):
        report.files[name] = entry
        if error is not None:
            if settings.on_error == "fail":
                raise error
            errors.append(error)
            report.warn(f"skipped: {error}")
            continue
        for message in file_warnings(log_dir / name, entry):
            report.warn(message)
        frames[row["manoeuvre_id"]] = frame
        manifest.append(manifest_row(row, frame, rate_hz))
    return IngestResult(log_dir, len(rows), frames, pd.DataFrame(manifest), report, errors)
