"""data_stages_s: ingest + clean + filter + split of the full default (216-manoeuvre) dataset.

The logs are simulated first (not timed); each stage runs three times and the medians are
reported. Baseline for the ratio: the duration of the data itself, so
`data_stages_realtime_factor` says how many seconds of driving are prepared per wall second.
"""

from __future__ import annotations

import json
import shutil
import statistics

import pandas as pd

from bench.project import run_stage, scratch_project

STAGES = ("ingest", "clean", "filter", "split")


def run(repeats: int = 3) -> dict[str, float]:
    root = scratch_project()
    try:
        run_stage(root, "simulate", "proving_ground")
        runs = [{stage: run_stage(root, stage) for stage in STAGES} for _ in range(repeats)]
        manifest = pd.read_parquet(root / "data/canonical/manifest.parquet")
        data_s = float(manifest["duration_s"].sum())
        total = statistics.median(sum(r.values()) for r in runs)
        figures = {f"{stage}_s": statistics.median(r[stage] for r in runs) for stage in STAGES}
        figures.update(
            data_stages_s=total,
            data_stages_realtime_factor=data_s / total,
            data_stages_n_manoeuvres=float(len(manifest)),
        )
        return figures
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    print(json.dumps(run(), indent=2))
