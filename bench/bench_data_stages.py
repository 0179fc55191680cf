"""data_stages_s: ingest + clean + filter + split of the full default (216-manoeuvre) dataset.

The logs are simulated first (not timed); the four stages run in turn `repeats` times (default
3) and each stage's seconds and their sum are medians with their min and max. Baseline for the
ratio: the duration of the data itself, so `data_stages_realtime_factor` says how many seconds
of driving are prepared per wall second (per repeat).
"""

from __future__ import annotations

import json
import shutil

import pandas as pd

from bench.measure import REPEATS, Figure, plain, repeat
from bench.project import run_stage, scratch_project

STAGES = ("ingest", "clean", "filter", "split")


def run(repeats: int = REPEATS) -> dict[str, Figure | float]:
    root = scratch_project()
    try:
        run_stage(root, "simulate", "proving_ground")

        def once() -> dict[str, float]:
            times = {f"{stage}_s": run_stage(root, stage) for stage in STAGES}
            return times | {"data_stages_s": sum(times.values())}

        timings = repeat(once, repeats)
        manifest = pd.read_parquet(root / "data/canonical/manifest.parquet")
        data_s = float(manifest["duration_s"].sum())
        return {
            **timings,
            "data_stages_realtime_factor": timings["data_stages_s"].map(lambda s: data_s / s),
            "data_stages_n_manoeuvres": float(len(manifest)),
        }
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    print(json.dumps(plain(run()), indent=2))
