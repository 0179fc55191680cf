"""Stage simulate@<campaign>: write the synthetic proving-ground logs that `ingest` reads like
real data. dvc.yaml runs one per name in params.data.simulate; `proving_ground` is the built-in
campaign (params.simulate) of the paper's saloon, `proving_ground_hatchback` and
`proving_ground_suv` the same campaign driven by another car (README, "Another car").

Outputs in --out (data/raw/<campaign>): one <manoeuvre_id>.mf4 per manoeuvre, catalogue.csv
(file, manoeuvre_id, type, esc), truth/<manoeuvre_id>.parquet (noise-free, canonical names,
SI) and truth/summary.csv (per manoeuvre: attempts, peak beta, peak ay, ...).

    python -m stages.simulate proving_ground --out data/raw/proving_ground [--params params.yaml]
"""

from __future__ import annotations

from pathlib import Path

from pipeline import tracking
from pipeline.settings import from_params, to_params
from pipeline.sim import SimulateSettings, dataset_metrics, generate_dataset
from pipeline.sim.campaign_cars import VEHICLES
from pipeline.sim.vendor import channel_map_yaml
from stages.common import load_params, run_stage, seed_of, setup_logging, stage_parser

# the simulated campaigns this project knows how to write, by the car that drives them
# (pipeline/sim/campaign_cars.py): the same catalogue and sensors, another car each
CAMPAIGNS = {
    "proving_ground": "saloon",
    "proving_ground_hatchback": "hatchback",
    "proving_ground_suv": "suv",
}
# the map of the saloon's logs is config/channel_maps/proving_ground.yaml; another car's
# steering ratio gives another map, written beside its logs
CHANNEL_MAP_FILE = "channel_map.yaml"
PATHS = {"out": ("data/raw/{campaign}", "the campaign's logs, catalogue and truth")}


def main(argv: list[str] | None = None) -> int:
    parser = stage_parser(__doc__, PATHS)
    parser.add_argument("campaign", choices=sorted(CAMPAIGNS))
    args = parser.parse_args(argv)
    out_dir = Path(str(args.out).format(campaign=args.campaign))
    log = setup_logging(f"simulate@{args.campaign}")
    params = load_params(args.params)
    settings = from_params(SimulateSettings, params.get("simulate"), "simulate")
    seed = seed_of(params)
    specs = settings.catalogue(seed)
    vehicle, front, rear = VEHICLES[CAMPAIGNS[args.campaign]]
    log.info(
        "simulating %d manoeuvres of the %s into %s (RK4 step %.4g s, %d workers, %s sensors)",
        len(specs), CAMPAIGNS[args.campaign], out_dir, settings.step_s, settings.n_workers,
        settings.sensors,
    )  # fmt: skip
    run_params = {"seed": seed, "simulate": to_params(settings)}
    with tracking.stage_run("simulate", params=run_params):
        summary = generate_dataset(
            specs, out_dir, dt=settings.step_s, n_workers=settings.n_workers,
            realism=settings.realism, vehicle=vehicle, tyres=(front, rear),
        )  # fmt: skip
        if CAMPAIGNS[args.campaign] != "saloon":
            (out_dir / CHANNEL_MAP_FILE).write_text(channel_map_yaml(vehicle))
        metrics = dataset_metrics(summary)
        tracking.log_metrics(metrics)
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
    return 0


if __name__ == "__main__":
    run_stage(main)
