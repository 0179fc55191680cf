"""One manoeuvre of a user's campaign (pipeline.sim.campaign) as a job: simulated, measured by
the sensor models, sampled by the logger, written as a log, with its truth at the logger's
instants; and the jobs run in turn or in a process pool."""

from __future__ import annotations

import json
import multiprocessing
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.sim import realism
from pipeline.sim.campaign_files import write_table
from pipeline.sim.campaign_logger import TIME_CHANNEL, drop_out, logger_grid, logger_table
from pipeline.sim.catalogue import ManoeuvreSpec, simulate_manoeuvre, truth_frame
from pipeline.sim.realism import IDEAL, SensorRealism
from pipeline.sim.tyre import TyreParams
from pipeline.sim.vehicle import VehicleParams


@dataclass(frozen=True)
class Job:
    spec: ManoeuvreSpec
    path: Path
    fmt: str
    forces: bool
    rate_hz: float
    max_duration_s: float | None
    vehicle: VehicleParams
    front: TyreParams
    rear: TyreParams
    glitches: bool
    truth_path: Path | None
    dropouts: int = 0
    mat_layout: str = "flat"
    realism: SensorRealism = IDEAL


def _truth_at(
    outputs: Mapping[str, np.ndarray], grid: np.ndarray, log_time: np.ndarray
) -> pd.DataFrame:
    """The noise-free truth (truth_frame's columns) at the logger instants, on the log's time."""
    t = np.asarray(outputs["t"])
    # truth_frame decimates its input by two; give it the values at the instants, each twice
    sampled = {name: np.repeat(np.interp(grid, t, values), 2) for name, values in outputs.items()}
    frame = truth_frame(sampled)
    frame["t"] = log_time
    return frame


def _generate(job: Job) -> dict:
    spec = job.spec
    t0 = time.perf_counter()
    result = simulate_manoeuvre(spec, job.vehicle, job.front, job.rear)
    t_sim = time.perf_counter() - t0
    # the logger's own dropouts (job.dropouts) take rows out of its table; the profile's,
    # made in the groups, the table's interpolation onto its grid would bridge
    profile = replace(job.realism, dropouts_per_min=0.0)
    groups, glitches, _ = realism.record(
        result.outputs, spec.seed, job.vehicle.steering_ratio, job.vehicle.wheel_radius,
        profile, forces=job.forces, glitches=job.glitches,
    )  # fmt: skip
    grid = logger_grid(groups, job.rate_hz, job.max_duration_s, result.outputs)
    table = {TIME_CHANNEL: np.arange(grid.size) / job.rate_hz}
    table.update(logger_table(groups, grid, job.vehicle.steering_ratio, job.forces))
    logged, dropouts = drop_out(table, job.dropouts, np.random.default_rng([spec.seed, 3]))
    write_table(job.path, logged, job.fmt, job.mat_layout)
    truth = _truth_at(result.outputs, grid, table[TIME_CHANNEL])
    if job.truth_path is not None:
        truth.to_parquet(job.truth_path, index=False)
        job.truth_path.with_suffix(".glitches.json").write_text(
            json.dumps([{**g, "t": g["t"] - float(grid[0])} for g in glitches])
        )
    return {
        "file": job.path.name,
        "manoeuvre_id": spec.manoeuvre_id,
        "type": spec.type,
        "esc": spec.esc,
        "mu": spec.mu,
        "format": job.fmt,
        "forces": job.forces,
        "status": result.status,
        "attempts": result.attempts,
        "duration_s": float(table[TIME_CHANNEL][-1]),
        "n_samples": int(grid.size),
        "peak_beta_deg": float(np.degrees(np.abs(truth["beta"]).max())),
        "peak_ay": float(np.abs(truth["ay"]).max()),
        "n_glitches": len(glitches),
        "dropouts": json.dumps(dropouts),
        "n_rows_dropped": int(grid.size - logged[TIME_CHANNEL].size),
        "simulate_s": t_sim,
        "total_s": time.perf_counter() - t0,
    }


def run_jobs(jobs: Sequence[Job], n_workers: int, progress: bool) -> list[dict]:
    from tqdm import tqdm

    bar = tqdm(
        total=len(jobs), desc="campaign", unit="manoeuvre", disable=None if progress else True
    )
    rows: list[dict] = []
    try:
        if n_workers <= 1 or len(jobs) <= 1:
            for job in jobs:
                rows.append(_generate(job))
                bar.update()
        else:
            # compile (or load the cached) integrator once before forking
            simulate_manoeuvre(ManoeuvreSpec("warm_up", "j_turn", True, 1.0, 0))
            ctx = multiprocessing.get_context("fork")
            with ctx.Pool(n_workers) as pool:
                for row in pool.imap(_generate, jobs, chunksize=1):
                    rows.append(row)
                    bar.update()
    finally:
        bar.close()
    return rows
