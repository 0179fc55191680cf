"""A user's own test campaign, made with the simulator: another car, a user's log layout.

The built-in proving ground writes MDF4 logs with the vendor layout of `vendor.py`. A user who
brings their own logs has another car and another logger: one table per manoeuvre at the
logger's rate with one time column, their own channel names and units, perhaps no wheel force
transducers, perhaps no record of the ESC switch. `write_campaign` makes such a folder (logs,
`catalogue.csv`, `channel_map.yaml`) from the same physics (`catalogue.simulate_manoeuvre`) and
sensor models (`sensors.measure`), so that the "Bring your own logs" path can be exercised and
benchmarked end to end.

The logger: every acquisition group of `sensors.measure` (own clock, jitter) is sampled by
linear interpolation onto one uniform grid at `rate_hz` (point sampling, as the simulator's
sensors do, without anti-aliasing); the logger's time starts at zero. Channels (SI value =
unit factor * raw, ISO 8855 signs throughout, so the map needs no sign flips or scales):

    Time [s], Speed [km/h], AccX, AccY [m/s^2], YawRate [deg/s],
    SteeringWheelAngle [deg] (not mapped), RoadWheelAngle [deg] (= steering wheel / ratio),
    BetaOptical [deg], and where the car carries wheel force transducers
    FxFL, FyFL, FzFL, ..., FzRR [N] (wheel frame).

CLI: `python -m pipeline.sim.campaign --out DIR --n 20 --types j_turn=10,lane_change=10
--format csv --rate-hz 100 --no-forces --esc empty --seed 7`.
"""

from __future__ import annotations

import argparse
import io
import json
import multiprocessing
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.schema import MANOEUVRE_TYPES, WHEELS
from pipeline.sim import sensors
from pipeline.sim.catalogue import (
    ManoeuvreSpec,
    build_catalogue,
    simulate_manoeuvre,
    truth_frame,
    type_counts,
)
from pipeline.sim.tyre import FRONT_TYRE, REAR_TYRE, TyreParams
from pipeline.sim.vehicle import DEFAULT_VEHICLE, VehicleParams

CATALOGUE_FILE = "catalogue.csv"
CHANNEL_MAP_FILE = "channel_map.yaml"
TRUTH_DIR = "truth"  # only with truth=True; ingest reads top-level files only
FORMATS = ("csv", "mat", "parquet")
ESC_COLUMN = ("empty", "missing", "values")

# A light front-heavy hatchback (C-segment, 1.4 l petrol class), chosen to differ from the
# proving ground's saloon in every quantity that shapes the dynamics. The simulator's driveline
# drives the rear axle (model.py), so this is a rear-driven hatchback of the BMW 1-series kind
# with a front-heavy 61/39 weight split. Values are plausible magnitudes, not a measured car.
HATCHBACK = VehicleParams(
    mass=1250.0,  # kg, kerb plus driver and logger
    izz=1800.0,  # kg m^2, about 0.58 m lf lr (dynamic index 0.9)
    lf=1.0,  # m: 61 % of the weight on the front axle
    lr=1.55,  # m, wheelbase 2.55 m
    track_f=1.47,
    track_r=1.46,
    h_cg=0.53,
    unsprung_mass=140.0,
    h_rc_f=0.06,  # McPherson front
    h_rc_r=0.10,  # twist beam rear
    ixx_s=380.0,
    roll_stiffness=70e3,  # N m/rad: about 4.6 deg/g roll gradient
    roll_stiffness_front_share=0.6,
    roll_damping_ratio=0.35,
    wheel_radius=0.30,  # 195/55 R16
    wheel_inertia_f=0.9,
    wheel_inertia_r=0.8,
    relax_lat=0.45,
    relax_lon=0.18,
    cda=0.62,  # Cd 0.30, A 2.07 m^2
    drive_torque_max=2000.0,  # N m at the driven axle
    drive_power_max=80e3,  # W at the wheels
    brake_torque_max_f=2000.0,
    brake_torque_max_r=800.0,
    brake_bias_f=0.72,
    steering_ratio=14.0,
    road_steer_max=0.6,
)
# one tyre on all four wheels (no staggered fitment): K = 2.21e-3 rad/(m/s^2), 1.24 deg/g (the
# saloon: 1.76e-3); nominal load 3000 N <= m g / 4 keeps the total friction at or below mu m g;
# slightly stronger load sensitivity than the saloon's tyre
HATCHBACK_TYRE = TyreParams(fz0=3000.0, pky1=16.0, pky2=1.3, pdy2=-0.1, pdx2=-0.08)

VEHICLES: dict[str, tuple[VehicleParams, TyreParams, TyreParams]] = {
    "hatchback": (HATCHBACK, HATCHBACK_TYRE, HATCHBACK_TYRE),
    "saloon": (DEFAULT_VEHICLE, FRONT_TYRE, REAR_TYRE),  # the proving ground's car
}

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

TIME_CHANNEL = "Time"
# canonical column -> (channel, unit) of the user's logger
CHANNELS: dict[str, tuple[str, str]] = {
    "vx": ("Speed", "km/h"),
    "ax": ("AccX", "m/s^2"),
    "ay": ("AccY", "m/s^2"),
    "yaw_rate": ("YawRate", "deg/s"),
    "delta": ("RoadWheelAngle", "deg"),
}
FORCE_CHANNELS: dict[str, tuple[str, str]] = {
    f"f{axis}_{wheel}": (f"F{axis}{wheel.upper()}", "N")
    for wheel in WHEELS
    for axis in ("x", "y", "z")
}
BETA_CHANNEL = ("beta", ("BetaOptical", "deg"))
EXTRA_CHANNELS = ("SteeringWheelAngle",)  # logged, not mapped
# MAT-file header text (116 bytes): fixed, so that the same seed gives the same bytes
_MAT_HEADER = b"MATLAB 5.0 MAT-file, written by pipeline.sim.campaign"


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


@dataclass(frozen=True)
class _Job:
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


def channel_map(forces: bool = True) -> dict:
    """The user's channel map, in the format pipeline.io.channel_map parses."""
    channels = {c: {"channel": ch, "unit": u} for c, (ch, u) in CHANNELS.items()}
    if forces:
        channels.update({c: {"channel": ch, "unit": u} for c, (ch, u) in FORCE_CHANNELS.items()})
    column, (ch, unit) = BETA_CHANNEL
    channels[column] = {"channel": ch, "unit": unit}
    return {"time": {"channel": TIME_CHANNEL, "unit": "s"}, "channels": channels}


def channel_map_yaml(forces: bool = True, vehicle: VehicleParams = HATCHBACK) -> str:
    cmap = channel_map(forces)
    lines = [
        "# Channel map of a campaign written by pipeline.sim.campaign (a user's own logs).",
        "# SI = sign * scale * unit_to_SI(raw); the logger writes ISO 8855 signs.",
        f"time: {{channel: {TIME_CHANNEL}, unit: s}}",
        "channels:",
    ]
    comments = {
        "delta": f"   # the logger divides the steering wheel angle by {vehicle.steering_ratio:g}",
        "beta": "   # optical sensor, at the CG",
    }
    for column, spec in cmap["channels"].items():
        fields = ", ".join(f"{k}: {v}" for k, v in spec.items())
        lines.append(f"  {column + ':':10s}{{{fields}}}" + comments.get(column, ""))
    return "\n".join(lines) + "\n"


def _logger_table(
    groups: dict[str, dict[str, tuple[np.ndarray, np.ndarray, str]]],
    grid: np.ndarray,
    steering_ratio: float,
    forces: bool,
) -> dict[str, np.ndarray]:
    """The user's channels on the logger grid (model time), in the user's units."""

    def at(group: str, channel: str) -> np.ndarray:
        t, values, _ = groups[group][channel]
        return np.interp(grid, t, values)

    steer_wheel = at("vehicle_can", "SteerWhlAng")
    table = {
        "Speed": at("vehicle_can", "VehSpd"),
        "AccX": at("vehicle_can", "IMU_AccX") * sensors.G_STANDARD,
        "AccY": at("vehicle_can", "IMU_AccY") * sensors.G_STANDARD,
        "YawRate": -at("vehicle_can", "IMU_YawRate"),  # ISO: positive anticlockwise
        "SteeringWheelAngle": steer_wheel,
        "RoadWheelAngle": steer_wheel / steering_ratio,
        "BetaOptical": at("optical", "Corrsys_Beta"),
    }
    if forces:
        for column, (channel, _) in FORCE_CHANNELS.items():
            axis, wheel = column[1], column[3:]
            table[channel] = np.round(at("wft", f"WFT_{wheel.upper()}_F{axis}") * 1000.0)
    return table


def _grid(groups: dict, rate_hz: float, max_duration_s: float | None, truth: dict) -> np.ndarray:
    """Logger instants (model time) that every group covers, cropped around the peak |ay|."""
    start = max(float(ch[0][0]) for g in groups.values() for ch in g.values())
    end = min(float(ch[0][-1]) for g in groups.values() for ch in g.values())
    if max_duration_s is not None and end - start > max_duration_s:
        t, ay = truth["t"], np.abs(truth["ay"])
        t_peak = float(t[int(np.argmax(ay))])
        start = float(np.clip(t_peak - 0.5 * max_duration_s, start, end - max_duration_s))
        end = start + max_duration_s
    k0 = int(np.ceil(start * rate_hz - 1e-9))
    k1 = int(np.floor(end * rate_hz + 1e-9))
    return np.arange(k0, k1 + 1) / rate_hz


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


# a test bench's MATLAB layout (mat_layout="nested"): the channels in the structs of the
# devices that logged them, the time one level deeper; the channel map's bare names resolve
# to these paths (pipeline.io.logs.resolve_channel)
_NESTED = {
    "INS": ("AccX", "AccY", "YawRate"),
    "vehicleCAN": ("Speed", "SteeringWheelAngle", "RoadWheelAngle"),
    "optical": ("BetaOptical",),
}
MAT_LAYOUTS = ("flat", "nested", "nested_v73")


def _nest(table: dict[str, np.ndarray]) -> dict[str, dict]:
    placed = {name for names in _NESTED.values() for name in names}
    tree: dict[str, dict] = {"logger": {"clock": {TIME_CHANNEL: table[TIME_CHANNEL]}}}
    for device, names in _NESTED.items():
        tree[device] = {n: table[n] for n in names if n in table}
    wft = {n: v for n, v in table.items() if n != TIME_CHANNEL and n not in placed}
    if wft:
        tree["WFT"] = wft
    return tree


def _write_mat_v73(path: Path, tree: dict[str, dict]) -> None:
    """MATLAB v7.3: HDF5 with each struct a group (MATLAB stores vectors as 1 x n)."""
    import h5py

    def write(group: h5py.Group, node: dict) -> None:
        for key, value in node.items():
            if isinstance(value, dict):
                write(group.create_group(key), value)
            else:
                group.create_dataset(key, data=np.asarray(value, float)[None, :])

    with h5py.File(path, "w", track_order=True) as handle:
        write(handle, tree)


def _write_table(
    path: Path, table: dict[str, np.ndarray], fmt: str, mat_layout: str = "flat"
) -> None:
    if fmt == "csv":
        pd.DataFrame(table).to_csv(path, index=False, float_format="%.7g")
    elif fmt == "parquet":
        pd.DataFrame(table).to_parquet(path, index=False)
    elif fmt == "mat" and mat_layout == "nested_v73":
        _write_mat_v73(path, _nest(table))
    elif fmt == "mat":
        from scipy.io import savemat

        buffer = io.BytesIO()
        content = _nest(table) if mat_layout == "nested" else table
        savemat(buffer, content, format="5", oned_as="column", do_compression=True)
        raw = bytearray(buffer.getvalue())
        raw[:116] = _MAT_HEADER.ljust(116, b" ")  # scipy stamps the creation time here
        path.write_bytes(bytes(raw))
    else:
        raise ValueError(f"unknown log format '{fmt}'; known: {FORMATS}")


def _drop_out(
    table: dict[str, np.ndarray], n: int, rng: np.random.Generator
) -> tuple[dict[str, np.ndarray], list[list[float]]]:
    """The table without the rows of `n` logger dropouts of 10-100 ms each (none in the first
    and last second), and the dropouts' [start, end] in log time."""
    t = table[TIME_CHANNEL]
    if n <= 0 or t[-1] - t[0] < 4.0:
        return table, []
    starts = np.sort(rng.uniform(t[0] + 1.0, t[-1] - 1.1, n))
    holes = [[float(a), float(a + rng.uniform(0.01, 0.1))] for a in starts]
    keep = np.ones(t.size, bool)
    for a, b in holes:
        keep &= ~((t > a) & (t < b))
    return {k: v[keep] for k, v in table.items()}, holes


def _generate(job: _Job) -> dict:
    spec = job.spec
    t0 = time.perf_counter()
    result = simulate_manoeuvre(spec, job.vehicle, job.front, job.rear)
    t_sim = time.perf_counter() - t0
    groups = sensors.measure(
        result.outputs, np.random.default_rng([spec.seed, 1]), job.vehicle.steering_ratio
    )
    if not job.forces:
        groups = {g: ch for g, ch in groups.items() if g != "wft"}
    glitches = (
        sensors.inject_glitches(groups, np.random.default_rng([spec.seed, 2]))
        if job.glitches
        else []
    )
    grid = _grid(groups, job.rate_hz, job.max_duration_s, result.outputs)
    table = {TIME_CHANNEL: np.arange(grid.size) / job.rate_hz}
    table.update(_logger_table(groups, grid, job.vehicle.steering_ratio, job.forces))
    logged, dropouts = _drop_out(table, job.dropouts, np.random.default_rng([spec.seed, 3]))
    _write_table(job.path, logged, job.fmt, job.mat_layout)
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
    a test bench's) or "nested_v73" (the same as MATLAB v7.3, HDF5).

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
            _Job(
                spec, out_dir / f"run_{k + 1:03d}.{kind}", kind, bool(with_forces[k]), rate_hz,
                max_duration_s, vehicle, front_tyre, rear_tyre, glitches,
                truth_dir / f"{spec.manoeuvre_id}.parquet" if truth_dir is not None else None,
                dropouts, mat_layout,
            )
        )  # fmt: skip
    rows = _run(jobs, n_workers, progress)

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


def _run(jobs: Sequence[_Job], n_workers: int, progress: bool) -> list[dict]:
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
