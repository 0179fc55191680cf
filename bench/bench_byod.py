"""byod_repro_s: the whole default `dvc repro` on a user's own campaign, from a fresh state.

The campaign is generated (pipeline.sim.campaign): another car (the 1250 kg hatchback), the
default 20-manoeuvre mix of all eight types (about 10 minutes of driving), IMU only (no wheel
forces), CSV at 100 Hz, an empty esc column. params.yaml gets `data.simulate: []` and the
campaign's folder and channel map, as the README's "Bring your own logs" says; the budgets are
the default profile's. Target: byod_repro_s <= 240 s on the 2-core machine.

Baseline for the ratio: the duration of the driving, so byod_realtime_factor says how many
seconds of driving the whole pipeline handles per wall second.

A whole repro per repeat: one by default (bench_pipeline's REPRO_REPEATS, so the figures say
"repeats": 1); `python -m bench --repeats N bench_byod` runs N, each from a fresh copy.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pandas as pd

from bench.bench_pipeline import REPRO_REPEATS, _repro
from bench.measure import Figure, plain, repeat
from bench.project import init_repos, scratch_project
from pipeline.sim.campaign import USER_MIX, write_campaign

CAMPAIGN = Path("data/raw/my_campaign")


def _one_repro(facts: dict[str, float]) -> dict[str, float]:
    """One repeat: a fresh scratch project and campaign, its whole repro from a clean state."""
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
        # the same campaign (seed 7) every repeat: recorded once
        facts |= {"byod_driving_s": float(files.duration_s), "byod_n_manoeuvres": len(manifest)}
        return {"byod_repro_s": total, "byod_realtime_factor": driving / total}
    finally:
        shutil.rmtree(root, ignore_errors=True)


def run(repeats: int = REPRO_REPEATS) -> dict[str, Figure | float]:
    facts: dict[str, float] = {}
    figures = repeat(lambda: _one_repro(facts), repeats)
    return {**figures, **{k: float(v) for k, v in facts.items()}}


if __name__ == "__main__":
    print(json.dumps(plain(run()), indent=2))
