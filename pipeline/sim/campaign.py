"""A user's own test campaign, made with the simulator: another car, a user's log layout.

The built-in proving ground writes MDF4 logs with the vendor layout of `vendor.py`. A user who
brings their own logs has another car and another logger: one table per manoeuvre at the
logger's rate with one time column, their own channel names and units, perhaps no wheel force
transducers, perhaps no record of the ESC switch. `write_campaign` makes such a folder (logs,
`catalogue.csv`, `channel_map.yaml`) from the same physics (`catalogue.simulate_manoeuvre`) and
sensor models (`sensors.measure`), so that the "Bring your own logs" path can be exercised and
benchmarked end to end.

The parts: the cars (`campaign_cars.py`), the logger's channels, sampling and dropouts
(`campaign_logger.py`), the log files (`campaign_files.py`), one manoeuvre as a job and the
pool that runs the jobs (`campaign_jobs.py`); here the campaign and its command line.

CLI: `python -m pipeline.sim.campaign --out DIR --n 20 --types j_turn=10,lane_change=10
--format csv --rate-hz 100 --no-forces --esc empty --seed 7`.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.schema import MANOEUVRE_TYPES
from pipeline.sim.campaign_cars import HATCHBACK, HATCHBACK_TYRE, VEHICLES
from pipeline.sim.campaign_files import FORMATS, MAT_LAYOUTS
from pipeline.sim.campaign_jobs import Job, run_jobs
from pipeline.sim.campaign_logger import channel_map_yaml
from pipeline.sim.catalogue import build_catalogue, type_counts
from pipeline.sim.realism import PROFILES
from pipeline.sim.tyre import TyreParams
from pipeline.sim.vehicle import VehicleParams

CATALOGUE_FILE = "catalogue.csv"
CHANNEL_MAP_FILE = "channel_map.yaml"
TRUTH_DIR = "truth"  # only with truth=True; ingest reads top-level files only
ESC_COLUMN = ("empty", "missing", "values")

# a user's campaign of 20 manoeuvres, about 10 minutes of driving (10.2 min with seed 7)
USER_MIX: dict[str, int] = {
    "lane_change": 4,
    "slalom": 3,
    "j_turn": 4,
    "random_steer": 3,
    "spiral": 2,
    "braking_in_turn": 2,
    "skidpad": 1,
    "track_lap": 1,
}


@dataclass(frozen=True)
class CampaignFiles:
    """What write_campaign wrote; `summary` has one row per log (file, type, duration ...)."""

    out_dir: Path
    logs: tuple[Path, ...]
    catalogue: Path
    channel_map: Path
    summary: pd.DataFrame = field(repr=False)
    truth_dir: Path | None = None

    @property
    def n_logs(self) -> int:
        return len(self.logs)

    @property
    def duration_s(self) -> float:
        return float(self.summary["duration_s"].sum())


def _force_flags(n: int, forces: bool | float, rng: np.random.Generator) -> np.ndarray:
    if isinstance(forces, bool):
        return np.full(n, forces)
    share = float(forces)
    if not 0.0 <= share <= 1.0:
        raise ValueError(f"forces must be a bool or a share in [0, 1], not {forces}")
    flags = np.zeros(n, bool)
    flags[rng.permutation(n)[: int(round(share * n))]] = True
    return flags


def write_campaign(
    out_dir: str | Path,
    *,
    types: Mapping[str, int],
    seed: int,
    vehicle: VehicleParams = HATCHBACK,
    front_tyre: TyreParams = HATCHBACK_TYRE,
    rear_tyre: TyreParams = HATCHBACK_TYRE,
    fmt: str = "csv",
    rate_hz: float = 100.0,
    forces: bool | float = False,
    esc_column: str = "values",
    esc_on_fraction: float = 0.5,
    mu_mean: float = 1.0,
    mu_spread: float = 0.05,
    max_duration_s: float | None = None,
    glitches: bool = True,
    truth: bool = False,
    dropouts: int = 0,
    mat_layout: str = "flat",
    sensors: str = "ideal",
    n_workers: int = 1,
    progress: bool = False,
) -> CampaignFiles:
    """Simulate a campaign of `sum(types.values())` manoeuvres and write it as a user would.

    types: manoeuvre counts per type (the simulator's types). fmt: "csv", "mat" (v5),
    "parquet" or "mixed" (the three in turn). forces: False (no wheel-force channels, and none
    in the map), True (every log), or a share in (0, 1): that share of the logs carries them
    (the map maps them; the other logs lack the columns). esc_column: "values" (on/off),
    "empty" (the column with empty cells) or "missing" (no esc column). max_duration_s: crop
    longer logs to a window of that length around the peak lateral acceleration (default:
    the whole run as the simulator's driver drives it). truth=True also writes the noise-free
    truth at the logger's instants to truth/<manoeuvre_id>.parquet (time as in the log).
    dropouts: logger dropouts per log, 10-100 ms each, whose rows the log lacks (the summary's
    `dropouts` holds their [start, end] in log time, `n_rows_dropped` the rows). mat_layout:
    the MAT logs' layout, "flat" (one variable per channel), "nested" (v5 structs per device,
    a test bench's) or "nested_v73" (the same as MATLAB v7.3, HDF5). sensors: the sensor
    profile of pipeline.sim.realism.PROFILES.

    Logs are numbered run_001... in driving order, the types interleaved; run_* logs of an
    earlier campaign in out_dir are removed first. The result does not
    depend on n_workers: every manoeuvre draws from its own seed.
    """
    if fmt not in (*FORMATS, "mixed"):
        raise ValueError(f"unknown format '{fmt}'; known: {[*FORMATS, 'mixed']}")
    if esc_column not in ESC_COLUMN:
        raise ValueError(f"esc_column must be one of {ESC_COLUMN}, not '{esc_column}'")
    if not rate_hz > 0:
        raise ValueError(f"rate_hz must be positive, not {rate_hz}")
    if mat_layout not in MAT_LAYOUTS:
        raise ValueError(f"mat_layout must be one of {MAT_LAYOUTS}, not '{mat_layout}'")
    if sensors not in PROFILES:
        raise ValueError(f"sensors must be one of {sorted(PROFILES)}, not '{sensors}'")
    n = sum(int(v) for v in types.values())
    specs = build_catalogue(n, types, esc_on_fraction, mu_mean, mu_spread, seed)
    rng = np.random.default_rng([seed, 1])
    order = rng.permutation(len(specs))  # driving order
    with_forces = _force_flags(len(specs), forces, rng)
    maps_forces = bool(with_forces.any())

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    for old in out_dir.glob("run_*.*"):  # a previous campaign's logs would be ingested too
        if old.is_file() and old.suffix.lstrip(".") in FORMATS:
            old.unlink()
    truth_dir = out_dir / TRUTH_DIR if truth else None
    if truth_dir is not None:
        truth_dir.mkdir(exist_ok=True)
    jobs = []
    for k, i in enumerate(order):
        kind = fmt if fmt != "mixed" else FORMATS[k % len(FORMATS)]
        spec = specs[i]
        jobs.append(
            Job(
                spec, out_dir / f"run_{k + 1:03d}.{kind}", kind, bool(with_forces[k]), rate_hz,
                max_duration_s, vehicle, front_tyre, rear_tyre, glitches,
                truth_dir / f"{spec.manoeuvre_id}.parquet" if truth_dir is not None else None,
                dropouts, mat_layout, PROFILES[sensors],
            )
        )  # fmt: skip
    rows = run_jobs(jobs, n_workers, progress)

    summary = pd.DataFrame(rows)
    catalogue = summary[["file", "manoeuvre_id", "type"]].copy()
    if esc_column == "values":
        catalogue["esc"] = summary["esc"].map({True: "on", False: "off"})
    elif esc_column == "empty":
        catalogue["esc"] = ""
    catalogue.to_csv(out_dir / CATALOGUE_FILE, index=False)
    (out_dir / CHANNEL_MAP_FILE).write_text(channel_map_yaml(maps_forces, vehicle))
    if truth_dir is not None:
        summary.drop(columns=["simulate_s", "total_s"]).to_csv(
            truth_dir / "summary.csv", index=False
        )
    return CampaignFiles(
        out_dir,
        tuple(job.path for job in jobs),
        out_dir / CATALOGUE_FILE,
        out_dir / CHANNEL_MAP_FILE,
        summary,
        truth_dir,
    )


def parse_types(text: str) -> dict[str, int]:
    """'j_turn=10,lane_change=10' -> {'j_turn': 10, 'lane_change': 10}."""
    mix: dict[str, int] = {}
    for item in text.split(","):
        item = item.strip()
        if not item:
            continue
        name, sep, count = item.partition("=")
        name = name.strip()
        if name not in MANOEUVRE_TYPES:
            raise argparse.ArgumentTypeError(f"unknown type '{name}'; known: {MANOEUVRE_TYPES}")
        try:
            mix[name] = int(count) if sep else 1
        except ValueError:
            raise argparse.ArgumentTypeError(f"'{item}': the count must be an integer") from None
    if not mix or sum(mix.values()) <= 0:
        raise argparse.ArgumentTypeError("give at least one type with a positive count")
    return mix


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m pipeline.sim.campaign",
        description="Write a simulated campaign as a user's own logs: logs, catalogue.csv and "
        "channel_map.yaml (the README's 'Bring your own logs').",
    )
    parser.add_argument("--out", required=True, type=Path, help="output folder")
    parser.add_argument("--n", type=int, default=None, help="manoeuvres (default: sum of --types)")
    parser.add_argument(
        "--types",
        type=parse_types,
        default=dict(USER_MIX),
        help="type mix, e.g. j_turn=10,lane_change=10, scaled to --n (default: 20 manoeuvres "
        "of all types, about 10 minutes)",
    )
    parser.add_argument("--format", choices=[*FORMATS, "mixed"], default="csv")
    parser.add_argument("--rate-hz", type=float, default=100.0, help="logger rate")
    forces = parser.add_mutually_exclusive_group()
    forces.add_argument(
        "--forces",
        nargs="?",
        type=float,
        const=1.0,
        default=0.0,
        metavar="SHARE",
        help="wheel force transducers in every log, or in SHARE of them (0..1)",
    )
    forces.add_argument("--no-forces", dest="forces", action="store_const", const=0.0)
    parser.add_argument("--esc", choices=ESC_COLUMN, default="values", help="catalogue esc column")
    parser.add_argument("--esc-on-fraction", type=float, default=0.5)
    parser.add_argument("--vehicle", choices=sorted(VEHICLES), default="hatchback")
    parser.add_argument(
        "--max-duration", type=float, default=None, help="crop logs to this many seconds"
    )
    parser.add_argument("--no-glitches", dest="glitches", action="store_false")
    parser.add_argument("--truth", action="store_true", help="also write the truth in truth/")
    parser.add_argument(
        "--dropouts", type=int, default=0, help="logger dropouts of 10-100 ms per log"
    )
    parser.add_argument(
        "--mat-layout", choices=MAT_LAYOUTS, default="flat", help="the MAT logs' layout"
    )
    parser.add_argument(
        "--sensors", choices=sorted(PROFILES), default="ideal",
        help="sensor profile (pipeline/sim/realism.py): test_track adds vibration, a lever-arm "
        "IMU, bias drift, CAN latency and the ABS speed",
    )  # fmt: skip
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args(argv)

    mix = args.types if args.n is None else type_counts(args.n, args.types)
    share = float(args.forces)
    if not 0.0 <= share <= 1.0:
        parser.error(f"--forces SHARE must be in [0, 1], not {share}")
    forces_arg: bool | float = share if 0.0 < share < 1.0 else share == 1.0
    vehicle, front, rear = VEHICLES[args.vehicle]
    t0 = time.perf_counter()
    files = write_campaign(
        args.out,
        types=mix,
        seed=args.seed,
        vehicle=vehicle,
        front_tyre=front,
        rear_tyre=rear,
        fmt=args.format,
        rate_hz=args.rate_hz,
        forces=forces_arg,
        esc_column=args.esc,
        esc_on_fraction=args.esc_on_fraction,
        max_duration_s=args.max_duration,
        glitches=args.glitches,
        truth=args.truth,
        dropouts=args.dropouts,
        mat_layout=args.mat_layout,
        sensors=args.sensors,
        n_workers=args.workers,
        progress=True,
    )
    n_forces = int(files.summary["forces"].sum())
    formats = ", ".join(sorted(set(files.summary["format"])))
    extra = f" and {TRUTH_DIR}/" if files.truth_dir is not None else ""
    print(
        f"wrote {files.n_logs} logs ({files.duration_s / 60:.1f} min of driving, {formats} at "
        f"{args.rate_hz:g} Hz, wheel forces in {n_forces}) to {files.out_dir}: "
        f"{files.logs[0].name}..{files.logs[-1].name}, {files.catalogue.name}, "
        f"{files.channel_map.name}{extra} in {time.perf_counter() - t0:.1f} s"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
