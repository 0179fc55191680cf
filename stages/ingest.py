"""ingest: vendor logs + catalogue + channel map -> data/canonical (Parquet + manifest).

The logs, their catalogue and the channel map are the user's choice, params.yaml `data:`
(README, "Bring your own logs"); `ingest:` says how, `clean:` the thresholds of the despiking
before resampling and the longest hole in time that is interpolated. Writes the canonical
dataset (--out) and the report (--report: per log its samples, NaNs, spikes, time gaps and
repairs, and every warning); logs an MLflow run with the dataset.

    python -m stages.ingest --out data/canonical --report reports/ingest.json \
        [--params params.yaml]
"""

from __future__ import annotations

from pathlib import Path

from pipeline import tracking
from pipeline.clean import CleanConfig
from pipeline.ingest import DataSettings, IngestSettings, ingest_campaign
from pipeline.io.canonical import write_dataset
from pipeline.settings import from_params, to_params
from stages.common import load_params, run_stage, setup_logging, stage_parser, write_json

PATHS = {
    "out": ("data/canonical", "the canonical dataset"),
    "report": ("reports/ingest.json", "the ingest report"),
}


def main(argv: list[str] | None = None) -> int:
    args = stage_parser(__doc__, PATHS).parse_args(argv)
    log = setup_logging("ingest")
    params = load_params(args.params)
    data = from_params(DataSettings, params.get("data"), "data")
    settings = from_params(IngestSettings, params.get("ingest"), "ingest")
    clean = from_params(CleanConfig, params.get("clean"), "clean")

    result = ingest_campaign(data, settings, clean)
    write_json(args.report, result.report())
    if not result.frames:  # the report just written says why for every log
        raise result.nothing_ingested(args.report)
    write_dataset(args.out, result.manifest, result.frames)
    log.info(
        "wrote %d manoeuvres (%.1f min) to %s; %d skipped",
        len(result.frames), result.duration_min, args.out, result.n_skipped,
    )  # fmt: skip

    run_params = {**to_params(data), **to_params(settings)}
    with tracking.stage_run("ingest", run_params, [Path(data.log_dir), Path(data.channel_map)]):
        tracking.log_dataset(result.manifest, "canonical", str(args.out), "ingest")
        tracking.log_metrics(result.metrics())
        tracking.log_artifact(args.report)
    return 0


if __name__ == "__main__":
    run_stage(main)
