"""identify: Dugoff axle tyre parameters (C_front, C_rear, mu) from the training set.

Reads data/clean and data/split.json (train ids only), the `vehicle:` and `identify:` sections
of params.yaml; writes models/vehicle.json (chassis, identified tyre, method, fit statistics)
and logs it to MLflow. `vehicle.izz: null` takes the approximation m lf lr; `vehicle.cf`, `cr`,
`mu` (when set) replace the identified values, which are still identified and reported.

    python -m stages.identify [--params params.yaml]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from pipeline import tracking
from pipeline.identify import IdentifySettings, identify
from pipeline.io.canonical import read_frames, read_split
from pipeline.vehicle import Vehicle, vehicle_from_params
from stages.common import load_params, setup_logging

# until params.yaml has an `identify:` section these are the defaults (merged key by key)
DEFAULTS: dict[str, Any] = {
    "data_dir": "data/clean",
    "split": "data/split.json",
    "out": "models/vehicle.json",
    "method": "auto",
    "vx_min": 5.0,
    "ax_max": 3.0,
    "decimate": 5,
    "yaw_acc_max": 0.1,
    "lowpass_hz": 5.0,
    "mu_bounds": [0.2, 2.0],
    "c_bounds": [1.0e4, 1.0e6],
}


def settings(params: dict[str, Any]) -> dict[str, Any]:
    return {**DEFAULTS, **(params.get("identify") or {})}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--params", type=Path, default=Path("params.yaml"))
    args = parser.parse_args(argv)
    log = setup_logging("identify")
    params = load_params(args.params)
    cfg = settings(params)
    car = vehicle_from_params(params.get("vehicle"))
    chassis = car.chassis
    if car.izz_approximated:
        log.info(
            "vehicle.izz is null: yaw inertia approximated as mass lf lr = %.0f kg m^2 "
            "(dynamic index 1; docs/filters.md, 'Another car')",
            chassis.izz,
        )
    split = read_split(cfg["split"])
    data_dir = Path(cfg["data_dir"])
    log.info("identifying tyres on %d training manoeuvres in %s", len(split["train"]), data_dir)
    frames = read_frames(data_dir, split["train"])
    fit_settings = IdentifySettings(
        method=cfg["method"],
        vx_min=float(cfg["vx_min"]),
        ax_max=float(cfg["ax_max"]),
        decimate=int(cfg["decimate"]),
        yaw_acc_max=float(cfg["yaw_acc_max"]),
        lowpass_hz=float(cfg["lowpass_hz"]),
        mu_bounds=tuple(cfg["mu_bounds"]),
        c_bounds=tuple(cfg["c_bounds"]),
    )
    vehicle, report = identify(frames.items(), chassis, fit_settings, car.overrides)
    identified = report.get("overrides", {}).get("identified") or {
        k: getattr(vehicle, k) for k in ("c_front", "c_rear", "mu")
    }
    log.info(
        "method %s on %d samples: C_front %.0f N/rad, C_rear %.0f N/rad, mu %.3f; "
        "R2 front %.3f rear %.3f",
        report["method"],
        report["n_samples"],
        identified["c_front"],
        identified["c_rear"],
        identified["mu"],
        report["front"]["r2"],
        report["rear"]["r2"],
    )
    if car.overrides:
        used = report["overrides"]
        log.info(
            "params vehicle overrides %s: using C_front %.0f N/rad, C_rear %.0f N/rad, mu %.3f "
            "(refitted: %s); R2 front %.3f rear %.3f",
            ", ".join(f"{k} {v:g}" for k, v in car.overrides.items()),
            vehicle.c_front,
            vehicle.c_rear,
            vehicle.mu,
            ", ".join(used["refitted"]) or "none",
            used["front"]["r2"],
            used["rear"]["r2"],
        )
    out = Path(cfg["out"])
    out.parent.mkdir(parents=True, exist_ok=True)
    blob = {
        "vehicle": vehicle.to_dict(),
        "izz_source": "approximation mass lf lr" if car.izz_approximated else "params",
        "identification": report,
        "train_manoeuvres": len(split["train"]),
    }
    out.write_text(json.dumps(blob, indent=2) + "\n")
    inputs = [data_dir, Path(cfg["split"])]
    with tracking.stage_run(
        "identify", {"vehicle": params.get("vehicle"), "identify": cfg}, inputs
    ):
        import mlflow

        mlflow.log_metrics(
            {
                "c_front": vehicle.c_front,
                "c_rear": vehicle.c_rear,
                "mu": vehicle.mu,
                **{f"identified_{k}": v for k, v in identified.items()},
                "izz": vehicle.izz,
                "r2_front": report["front"]["r2"],
                "r2_rear": report["rear"]["r2"],
                "rmse_front_n": report["front"]["rmse_n"],
                "rmse_rear_n": report["rear"]["rmse_n"],
                "n_samples": report["n_samples"],
            }
        )
        mlflow.set_tag("identify_method", report["method"])
        mlflow.log_artifact(str(out))
    return 0


def load_vehicle(path: str | Path) -> Vehicle:
    """models/vehicle.json -> Vehicle (what the tune stage and the filters use)."""
    return Vehicle.from_dict(json.loads(Path(path).read_text())["vehicle"])


if __name__ == "__main__":
    raise SystemExit(main())
