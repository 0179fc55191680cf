"""clean: data/canonical -> data/clean, with reports/clean.json counting every removed sample."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
from tqdm import tqdm

from pipeline import tracking
from pipeline.clean import CleanConfig, clean_manoeuvre, exclusion_summary
from pipeline.dataset import dataset_summary, plot_beta_ay
from pipeline.io.canonical import content_hash, read_frames, read_manifest, write_dataset
from pipeline.schema import DataError
from stages.common import load_params, run_stage, setup_logging, write_json

IN_DIR = Path("data/canonical")
OUT_DIR = Path("data/clean")
REPORT = Path("reports/clean.json")
DATASET = Path("reports/dataset.json")
FIGURE = Path("reports/plots/dataset_beta_ay.png")


def main() -> None:
    log = setup_logging("clean")
    params = load_params()
    cfg = CleanConfig(**params["clean"])
    manifest = read_manifest(IN_DIR)
    frames = read_frames(IN_DIR)
    if not frames:
        raise DataError(str(IN_DIR), None, "no manoeuvres to clean (the ingest stage wrote none)")
    cleaned: dict[str, pd.DataFrame] = {}
    per_manoeuvre = {}
    for manoeuvre_id, frame in tqdm(frames.items(), desc="clean"):
        out, report = clean_manoeuvre(frame, cfg)
        per_manoeuvre[manoeuvre_id] = report.to_dict()
        if out is None:
            log.warning("%s excluded: %s", manoeuvre_id, report.excluded)
        else:
            cleaned[manoeuvre_id] = out
    totals: dict[str, dict[str, int]] = {}
    for entry in per_manoeuvre.values():
        for channel, reasons in entry["removed"].items():
            for reason, n in reasons.items():
                totals.setdefault(channel, {}).setdefault(reason, 0)
                totals[channel][reason] += n
    excluded = {i: e["excluded"] for i, e in per_manoeuvre.items() if e["excluded"]}
    n_in = sum(e["n_in"] for e in per_manoeuvre.values())
    n_out = sum(len(f) for f in cleaned.values())
    summary = {
        "n_manoeuvres_in": len(frames),
        "n_manoeuvres_out": len(cleaned),
        "excluded": excluded,
        "n_samples_in": n_in,
        "n_samples_out": n_out,
        "totals": totals,
        "manoeuvres": per_manoeuvre,
    }
    write_json(REPORT, summary)
    if not cleaned:  # the report just written has every manoeuvre's reason
        raise DataError(str(IN_DIR), None, f"{exclusion_summary(excluded)}; details in {REPORT}")
    kept = manifest[manifest["manoeuvre_id"].isin(cleaned)].copy()
    kept["n_samples"] = [len(cleaned[i]) for i in kept["manoeuvre_id"]]
    kept["duration_s"] = kept["n_samples"] / cfg.sample_rate_hz
    kept["content_hash"] = [content_hash(cleaned[i]) for i in kept["manoeuvre_id"]]
    write_dataset(OUT_DIR, kept, cleaned)
    write_json(DATASET, dataset_summary(cleaned, kept))
    plot_beta_ay(cleaned, FIGURE)
    log.info(
        "kept %d/%d manoeuvres, %d/%d samples; %d excluded",
        len(cleaned),
        len(frames),
        n_out,
        n_in,
        len(excluded),
    )
    with tracking.stage_run("clean", params=params["clean"], inputs=[IN_DIR]):
        tracking.log_dataset(kept, "clean", str(OUT_DIR), "clean")
        spikes = sum(r.get("spike_interpolated", 0) for r in totals.values())
        tracking.log_metrics(
            {
                "n_manoeuvres": len(cleaned),
                "n_excluded": len(excluded),
                "n_samples": n_out,
                "n_removed": n_in - n_out,
                "n_spikes_interpolated": spikes,
            }
        )
        tracking.log_artifact(REPORT)


if __name__ == "__main__":
    run_stage(main)
