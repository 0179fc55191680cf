"""Stage simulate@<campaign>: write the synthetic proving-ground logs that `ingest` reads like
real data. dvc.yaml runs one per name in params.data.simulate; `proving_ground` is the built-in
campaign (params.simulate).

Outputs in data/raw/<campaign>: one <manoeuvre_id>.mf4 per manoeuvre, catalogue.csv
(file, manoeuvre_id, type, esc), truth/<manoeuvre_id>.parquet (noise-free, canonical names,
SI) and truth/summary.csv (per manoeuvre: attempts, peak beta, peak ay, ...).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from pipeline import tracking
from pipeline.sim import build_catalogue, dataset_metrics, generate_dataset
from pipeline.sim.model import DEFAULT_STEP
from stages.common import load_params, run_stage, setup_logging

CAMPAIGNS = ("proving_ground",)  # the simulated campaigns this project knows how to write


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("campaign", choices=CAMPAIGNS)
    campaign = parser.parse_args(argv).campaign
    log = setup_logging(f"simulate@{campaign}")
    params = load_params()
    sim = params["simulate"]
    seed = int(params["seed"])
    specs = build_catalogue(
        n_manoeuvres=int(sim["n_manoeuvres"]),
        type_mix=sim["type_mix"],
        esc_on_fraction=float(sim["esc_on_fraction"]),
        mu_mean=float(sim["mu_mean"]),
        mu_spread=float(sim["mu_spread"]),
        seed=seed,
    )
    out_dir = Path("data/raw") / campaign
    step = float(sim.get("step_s", DEFAULT_STEP))
    n_workers = int(sim.get("n_workers", 2))
    log.info(
        "simulating %d manoeuvres into %s (RK4 step %.4g s, %d workers)",
        len(specs), out_dir, step, n_workers,
    )  # fmt: skip
    with tracking.stage_run("simulate", params={"seed": seed, "simulate": sim}) as _:
        summary = generate_dataset(specs, out_dir, dt=step, n_workers=n_workers)
        metrics = dataset_metrics(summary)
        import mlflow

        mlflow.log_metrics(metrics)
    log.info(
        "%d manoeuvres, %.2f h; peak |beta| %.1f deg (%d runs >= 8 deg); |ay| >= 4 m/s^2 in "
        "%.1f %% of samples; %d runs backed off after a spin or leaving the course",
        int(metrics["n_manoeuvres"]),
        metrics["total_duration_h"],
        metrics["peak_beta_deg"],
        int(metrics["n_peak_beta_ge_8deg"]),
        100.0 * metrics["share_ay_ge_4"],
        int(metrics["n_backed_off"]),
    )


if __name__ == "__main__":
    run_stage(main)
