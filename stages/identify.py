"""identify: Dugoff axle tyre parameters (C_front, C_rear, mu) from the training set.

Reads the train ids of the split and their cleaned manoeuvres, the `vehicle:` and `identify:`
sections of params.yaml; writes the vehicle file (chassis, identified tyre, method, fit
statistics) and logs it to MLflow. `vehicle.izz: null` takes the approximation m lf lr;
`vehicle.cf`, `cr`, `mu` (when set) replace the identified values, which are still identified
and reported.

    python -m stages.identify --data data/clean --split data/split.json \
        --out models/vehicle.json [--params params.yaml]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from pipeline import tracking
from pipeline.identify import IdentifySettings, identify_tyres
from pipeline.io.canonical import read_frames, read_split
from pipeline.settings import from_params, to_params
from pipeline.vehicle import vehicle_from_params
from stages.common import PARAMS_FILE, load_params, run_stage, setup_logging


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, required=True, help="cleaned manoeuvres")
    parser.add_argument("--split", type=Path, required=True, help="split.json (train ids)")
    parser.add_argument("--out", type=Path, required=True, help="the vehicle file to write")
    parser.add_argument("--params", type=Path, default=PARAMS_FILE)
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    setup_logging("identify")
    params = load_params(args.params)
    settings = from_params(IdentifySettings, params.get("identify"), "identify")
    car = vehicle_from_params(params.get("vehicle"))
    frames = read_frames(args.data, read_split(args.split)["train"])
    result = identify_tyres(frames, car, settings)

    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result.to_dict(), indent=2) + "\n")

    run_params = {"vehicle": params.get("vehicle"), "identify": to_params(settings)}
    with tracking.stage_run("identify", run_params, [args.data, args.split]):
        tracking.log_metrics(result.metrics())
        tracking.set_tag("identify_method", result.report["method"])
        tracking.log_artifact(args.out)
    return 0


if __name__ == "__main__":
    run_stage(main)
