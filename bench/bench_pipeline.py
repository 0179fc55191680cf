"""The whole default `dvc repro` from a clean state, in a scratch copy of the project.

Figures: repro_total_s (target <= 25 min on 2 cores), repro_noop_s (a second repro with
nothing changed, target <= 5 s), and from the run's own reports: tune_total_s (the four tune
stages), search_total_s (the four searches), hybrid_total_s (the two hybrid stages),
evaluate_s (wall time of the evaluate stage).
Baseline for the ratio: the duration of the simulated driving, so repro_realtime_factor says
how many seconds of driving the whole pipeline handles per wall second.

Long (the whole pipeline): `python -m bench bench_pipeline` runs it alone. One repro by default
(REPRO_REPEATS), each no-op repro three times; `--repeats N` runs N repros, each from a fresh
scratch copy, and the figures are their medians with min and max.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd

from bench.measure import REPEATS, Figure, plain, repeat
from bench.project import init_repos, scratch_project
from stages.common import read_timings


def _repro(root: Path) -> tuple[float, str]:
    env = {
        **os.environ,
        "PYTHONPATH": str(root),
        "MLFLOW_TRACKING_URI": f"sqlite:///{root}/mlflow.db",
        "PATH": f"{Path(sys.executable).parent}:{os.environ['PATH']}",
    }
    start = time.perf_counter()
    proc = subprocess.run(
        [str(Path(sys.executable).parent / "dvc"), "repro"],
        cwd=root,
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    return time.perf_counter() - start, proc.stdout + proc.stderr


# a whole repro from a clean state takes 10-25 min on 2 cores: one by default (the figures'
# "repeats" says 1), more only when asked (python -m bench --repeats N bench_pipeline)
REPRO_REPEATS = 1


def _one_repro(noop_repeats: int, noops: list[float], logs: list[str]) -> dict[str, float]:
    """One repeat: a fresh scratch project, its repro from a clean state, then no-op repros."""
    root = scratch_project()
    try:
        init_repos(root)
        total, log = _repro(root)
        noops.extend(_repro(root)[0] for _ in range(noop_repeats))
        # the reports' wall-clock figures lie beside them (stages.common.write_json)
        tune = sum(read_timings(p)["elapsed_s"] for p in (root / "reports/tuning").glob("*.json"))
        search = sum(
            read_timings(p).get("seconds", 0.0) for p in (root / "reports/search").glob("*.json")
        )
        hybrid = sum(
            read_timings(p).get("seconds", 0.0) for p in (root / "reports/hybrid").glob("*.json")
        )
        evaluate = re.findall(r"wrote reports/ in ([0-9.]+) s", log)
        driving = float(
            pd.read_parquet(root / "data/canonical/manifest.parquet")["duration_s"].sum()
        )
        logs.append(log)
        figures = {
            "repro_total_s": total,
            "repro_realtime_factor": driving / total,
            "tune_total_s": tune,
            "search_total_s": search,
            "hybrid_total_s": hybrid,
        }
        if evaluate:
            figures["evaluate_s"] = float(evaluate[-1])
        return figures
    finally:
        shutil.rmtree(root, ignore_errors=True)


def run(repeats: int = REPRO_REPEATS, noop_repeats: int = REPEATS) -> dict[str, Figure]:
    noops: list[float] = []
    logs: list[str] = []
    figures = repeat(lambda: _one_repro(noop_repeats, noops, logs), repeats)
    if "evaluate_s" in figures and figures["evaluate_s"].repeats != repeats:
        del figures["evaluate_s"]  # not found in every repeat's log: no median of the others
    # every no-op repro of every repeat: a short figure, so it gets its own repeats
    figures["repro_noop_s"] = Figure.of(noops, figures["repro_total_s"].load_1min)
    (Path("reports") / "bench_repro.log").write_text(logs[-1][-200_000:])
    return figures


if __name__ == "__main__":
    print(json.dumps(plain(run()), indent=2))
