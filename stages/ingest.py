"""ingest: vendor logs + catalogue + channel map -> data/canonical (Parquet + manifest)."""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import pandas as pd
from tqdm import tqdm

from pipeline import tracking
from pipeline.clean import CleanConfig
from pipeline.ingest import (
    IngestReport,
    file_warnings,
    ingest_file,
    list_logs,
    manifest_row,
    match_catalogue,
    read_catalogue,
)
from pipeline.io.canonical import write_dataset
from pipeline.io.channel_map import load_channel_map
from pipeline.schema import DataError
from stages.common import load_params, run_stage, setup_logging, write_json

OUT_DIR = Path("data/canonical")
REPORT = Path("reports/ingest.json")


def _ingest_one(args: tuple) -> tuple[str, pd.DataFrame | None, dict, DataError | None]:
    path, channel_map, rate_hz, despike, max_gap_s, lenient = args
    try:
        frame, entry = ingest_file(path, channel_map, rate_hz, despike, max_gap_s, lenient)
        return path.name, frame, entry, None
    except DataError as err:  # comes back whole (DataError pickles its fields)
        return path.name, None, {"error": str(err)}, err


def main() -> None:
    log = setup_logging("ingest")
    params = load_params()
    cfg = params["ingest"]
    source = params["data"]
    log_dir = Path(source["log_dir"])
    channel_map = load_channel_map(source["channel_map"])
    catalogue_path = log_dir / source["catalogue"]
    catalogue = read_catalogue(catalogue_path)
    logs = list_logs(log_dir, source["catalogue"])
    report = IngestReport()
    rows = match_catalogue(logs, catalogue, str(catalogue_path), report)
    rate_hz = float(cfg["sample_rate_hz"])
    on_error = cfg.get("on_error", "fail")
    if on_error not in ("fail", "skip"):
        raise DataError("params.yaml", None, f"ingest.on_error is '{on_error}', not fail or skip")
    log.info("ingesting %d logs from %s with %s", len(rows), log_dir, source["channel_map"])

    # channels logged faster than 100 Hz are despiked at their own rate, with clean's thresholds
    despike = CleanConfig(**params["clean"]) if cfg.get("despike_fast_channels", True) else None
    # a hole in time longer than clean.max_gap_s is left invalid, never interpolated; skip
    # mode also keeps the complete rows of a CSV cut short (each repair is a warning)
    max_gap_s = float(params["clean"]["max_gap_s"])
    lenient = on_error == "skip"
    jobs = [(log_dir / f, channel_map, rate_hz, despike, max_gap_s, lenient) for f in rows["file"]]
    frames: dict[str, pd.DataFrame] = {}
    manifest = []
    with ProcessPoolExecutor(max_workers=int(cfg.get("workers", 2))) as pool:
        results = list(
            tqdm(pool.map(_ingest_one, jobs, chunksize=4), total=len(jobs), desc="ingest")
        )
    errors = []
    for (_, row), (name, frame, entry, error) in zip(rows.iterrows(), results, strict=True):
        report.files[name] = entry
        if error is not None:
            if on_error == "fail":
                raise error
            errors.append(error)
            report.warn(f"skipped: {error}")
            continue
        for message in file_warnings(log_dir / name, entry):
            report.warn(message)
        frames[row["manoeuvre_id"]] = frame
        manifest.append(manifest_row(row, frame, rate_hz))
    manifest_df = pd.DataFrame(manifest)
    n_skipped = len(rows) - len(frames)
    spikes = {}
    for entry in report.files.values():
        for column, n in entry.get("spikes_before_resampling", {}).items():
            spikes[column] = spikes.get(column, 0) + n
    write_json(
        REPORT,
        {
            "n_logs": len(rows),
            "n_ingested": len(frames),
            "n_skipped": n_skipped,
            "spikes_before_resampling": spikes,
            "warnings": report.warnings,
            "files": report.files,
        },
    )
    if not frames:  # the report above says why for every log
        raise DataError(
            str(log_dir),
            None,
            f"nothing ingested: all {len(rows)} logs skipped (ingest.on_error: skip), e.g. "
            f"{errors[0]}; every reason is in {REPORT}",
        )
    write_dataset(OUT_DIR, manifest_df, frames)
    log.info(
        "wrote %d manoeuvres (%.1f min) to %s; %d skipped",
        len(frames),
        manifest_df["duration_s"].sum() / 60,
        OUT_DIR,
        n_skipped,
    )
    with tracking.stage_run(
        "ingest", params={**source, **cfg}, inputs=[log_dir, Path(source["channel_map"])]
    ):
        tracking.log_dataset(manifest_df, "canonical", str(OUT_DIR), "ingest")
        tracking.log_metrics(
            {
                "n_manoeuvres": len(frames),
                "n_skipped": n_skipped,
                "n_spikes_before_resampling": sum(spikes.values()),
                "duration_min": float(manifest_df["duration_s"].sum() / 60),
                "n_warnings": len(report.warnings),
            }
        )
        tracking.log_artifact(REPORT)


if __name__ == "__main__":
    run_stage(main)
