"""Ingest: a folder of vendor logs plus a catalogue becomes the canonical dataset."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.clean import CleanConfig
from pipeline.io.canonical import content_hash
from pipeline.io.channel_map import ChannelMap
from pipeline.io.logs import FORMATS, read_log
from pipeline.schema import ALL_COLUMNS, DataError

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


def _parse_esc(value: object, source: str) -> bool | None:
    if value is None or (isinstance(value, float) and np.isnan(value)) or value == "":
        return None
    text = str(value).strip().lower()
    if text in ("true", "1", "on", "yes"):
        return True
    if text in ("false", "0", "off", "no"):
        return False
    raise DataError(source, "esc", f"'{value}' is not on/off, true/false or empty")


def read_catalogue(path: str | Path) -> pd.DataFrame:
    """The manoeuvre metadata file next to the logs: file, manoeuvre_id, type, esc."""
    path = Path(path)
    if not path.exists():
        raise DataError(str(path), None, "catalogue file not found next to the logs")
    table = pd.read_csv(path, dtype={"file": str, "manoeuvre_id": str, "type": str, "esc": str})
    missing = [c for c in CATALOGUE_COLUMNS if c not in table.columns]
    if missing:
        raise DataError(str(path), missing[0], f"catalogue columns missing: {missing}")
    duplicated = table["manoeuvre_id"][table["manoeuvre_id"].duplicated()]
    if len(duplicated):
        raise DataError(str(path), "manoeuvre_id", f"duplicated ids: {list(duplicated)[:5]}")
    table["esc"] = [
        _parse_esc(v, str(path)) for v in table["esc"].where(table["esc"].notna(), None)
    ]
    return table.loc[:, list(CATALOGUE_COLUMNS)]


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
    path: Path, channel_map: ChannelMap, rate_hz: float, despike: CleanConfig | None = None
) -> tuple[pd.DataFrame, dict]:
    """One log as a canonical frame, with its per-channel NaN and spike counts for the report."""
    frame = read_log(path, channel_map, rate_hz, despike)
    spikes = frame.attrs.get("spikes_before_resampling", {})
    frame = frame.loc[:, [c for c in ALL_COLUMNS if c in frame.columns]]
    entry = {
        "n_samples": len(frame),
        "nan_samples": {
            c: int(frame[c].isna().sum()) for c in frame.columns if frame[c].isna().any()
        },
        "channels": list(frame.columns),
        "spikes_before_resampling": spikes,
    }
    return frame, entry


def match_catalogue(
    logs: list[Path], catalogue: pd.DataFrame, catalogue_path: str, report: IngestReport
) -> pd.DataFrame:
    """Catalogue rows for the logs present; a listed file that is absent is an error, a log that
    is not listed is ingested with type 'unknown' and a warning."""
    by_name = {p.name: p for p in logs}
    absent = [f for f in catalogue["file"] if f not in by_name]
    if absent:
        raise DataError(
            catalogue_path, "file", f"listed logs not found in the folder: {absent[:5]}"
        )
    listed = set(catalogue["file"])
    extra = [p.name for p in logs if p.name not in listed]
    rows = catalogue
    if extra:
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
