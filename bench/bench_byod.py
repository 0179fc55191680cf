"""byod_repro_s: the whole default `dvc repro` on a user's own campaign, from a fresh state.

The campaign is generated (pipeline.sim.campaign): another car (the 1250 kg hatchback), the
default 20-manoeuvre mix of all eight types (about 10 minutes of driving), IMU only (no wheel
forces), CSV at 100 Hz, an empty esc column. params.yaml gets `data.simulate: []` and the
campaign's folder and channel map, as the README's "Bring your own logs" says; the budgets are
the default profile's. Target: byod_repro_s <= 240 s on the 2-core machine.

Baseline for the ratio: the duration of the driving, so byod_realtime_factor says how many
seconds of driving the whole pipeline handles per wall second.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pandas as pd

from bench.bench_pipeline import _repro
from bench.project import init_repos, scratch_project
from pipeline.sim.campaign import USER_MIX, write_campaign

CAMPAIGN = Path("data/raw/my_campaign")


def run() -> dict[str, float]:
    root = scratch_project(
        {
            "data": {
                "simulate": [],
                "log_dir": str(CAMPAIGN),
                "channel_map": str(CAMPAIGN / "channel_map.yaml"),
            },
            "vehicle": {"mass": 1250.0, "izz": None, "lf": 1.0, "lr": 1.55},
        }
    )
    try:
        files = write_campaign(
            root / CAMPAIGN, types=USER_MIX, seed=7, forces=False, esc_column="empty", n_workers=2
        )
        init_repos(root)
        total, log = _repro(root)
        manifest = pd.read_parquet(root / "data/clean/manifest.parquet")
        driving = float(manifest["duration_s"].sum())
        (Path("reports") / "bench_byod.log").write_text(log[-200_000:])
        return {
            "byod_repro_s": total,
            "byod_realtime_factor": driving / total,
            "byod_driving_s": float(files.duration_s),
            "byod_n_manoeuvres": float(len(manifest)),
        }
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    print(json.dumps(run(), indent=2))
