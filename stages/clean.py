"""clean: data/canonical -> data/clean, with reports/clean.json counting every removed sample.

Reads the canonical dataset (--canonical) and params.yaml `clean:` and `compensate:` (the
sensor compensations applied after cleaning, pipeline.compensation); writes the cleaned dataset
(--out), the report of every removed or replaced sample per manoeuvre, channel and reason and
of the compensations (--report), the dataset summary (--dataset, DVC metrics) and beta over ay, the paper's Fig. 1
(--plot); logs an MLflow run with the dataset.

    python -m stages.clean --canonical data/canonical --out data/clean \
        --report reports/clean.json --dataset reports/dataset.json \
        --plot reports/plots/dataset_beta_ay.png [--params params.yaml]
"""

from __future__ import annotations

import dataclasses

from pipeline import tracking
from pipeline.clean import CleanConfig, clean_dataset, exclusion_summary
from pipeline.compensation import CompensationConfig, compensate_campaign
from pipeline.dataset import dataset_summary, plot_beta_ay
from pipeline.io.canonical import read_frames, read_manifest, write_dataset
from pipeline.schema import DataError
from pipeline.settings import from_params, to_params
from stages.common import load_params, run_stage, setup_logging, stage_parser, write_json

PATHS = {
    "canonical": ("data/canonical", "the canonical dataset"),
    "out": ("data/clean", "the cleaned dataset"),
    "report": ("reports/clean.json", "every removed sample"),
    "dataset": ("reports/dataset.json", "the dataset summary"),
    "plot": ("reports/plots/dataset_beta_ay.png", "beta over ay"),
}


def main(argv: list[str] | None = None) -> int:
    args = stage_parser(__doc__, PATHS).parse_args(argv)
    log = setup_logging("clean")
    params = load_params(args.params)
    cfg = from_params(CleanConfig, params.get("clean"), "clean")
    compensation = from_params(CompensationConfig, params.get("compensate"), "compensate")
    manifest = read_manifest(args.canonical)
    frames = read_frames(args.canonical, truth=True)  # carried through, never cleaned
    if not frames:
        raise DataError(
            str(args.canonical), None, "no manoeuvres to clean (the ingest stage wrote none)"
        )

    result = clean_dataset(frames, cfg)
    # the summary's HF noise is the sensors' own, measured before any compensation
    summary_frames = result.cleaned
    compensated, done = compensate_campaign(result.cleaned, compensation, cfg.sample_rate_hz)
    result = dataclasses.replace(result, cleaned=compensated)
    write_json(args.report, {**result.report(), **({"compensation": done} if done else {})})
    if not result.cleaned:  # the report just written has every manoeuvre's reason
        why = exclusion_summary(result.excluded)
        raise DataError(str(args.canonical), None, f"{why}; details in {args.report}")
    kept = result.manifest(manifest)
    write_dataset(args.out, kept, result.cleaned)
    write_json(args.dataset, dataset_summary(summary_frames, kept))
    plot_beta_ay(result.cleaned, args.plot)
    log.info(
        "kept %d/%d manoeuvres, %d/%d samples; %d excluded",
        len(result.cleaned), len(frames), result.n_samples_out, result.n_samples_in,
        len(result.excluded),
    )  # fmt: skip

    if done:
        log.info("compensated %s; CAN latency %s s", done["applied"], done["can_latency_s"])
    run_params = {
        **to_params(cfg),
        **{f"compensate.{k}": v for k, v in to_params(compensation).items()},
    }
    with tracking.stage_run("clean", params=run_params, inputs=[args.canonical]):
        tracking.log_dataset(kept, "clean", str(args.out), "clean")
        tracking.log_metrics(result.metrics())
        tracking.log_artifact(args.report)
    return 0


if __name__ == "__main__":
    run_stage(main)
