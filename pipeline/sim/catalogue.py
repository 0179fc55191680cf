"""The manoeuvre catalogue and the generation of the proving-ground dataset.

A catalogue is a list of ManoeuvreSpec, fully determined by its counts and a seed: the type of
each manoeuvre, whether ESC is on, the road friction and a per-manoeuvre seed from which the
driver's choices and the sensor noise are drawn. Generation simulates each manoeuvre (backing
off the severity when a run spins or leaves the course, as a test driver would), samples the
sensors and writes one MDF4 log and one noise-free truth Parquet file per manoeuvre.
"""

from __future__ import annotations

import json
import logging
import multiprocessing
from collections.abc import Mapping
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.schema import MANOEUVRE_TYPES, POWERED_TEST, WHEEL_FORCES
from pipeline.settings import SettingsError
from pipeline.sim import drivers, model, sensors, vendor
from pipeline.sim import realism as sensor_realism
from pipeline.sim.esc import esc_params
from pipeline.sim.realism import IDEAL, PROFILES, SensorRealism
from pipeline.sim.tyre import FRONT_TYRE, REAR_TYRE, TyreParams
from pipeline.sim.vehicle import DEFAULT_VEHICLE, VehicleParams, understeer_gradient

log = logging.getLogger(__name__)

CATALOGUE_FILE = "catalogue.csv"
TRUTH_DIR = "truth"
SUMMARY_FILE = "summary.csv"  # in truth/: ingest takes every top-level .csv for a log
BACKOFF = 0.88  # severity factor per repeated attempt
MAX_ATTEMPTS = 6


@dataclass(frozen=True)
class ManoeuvreSpec:
    manoeuvre_id: str
    type: str
    esc: bool
    mu: float
    seed: int
    set: str = ""  # schema.POWERED_TEST: the held-out campaign that only evaluate reads

    @property
    def file(self) -> str:
        return f"{self.manoeuvre_id}.mf4"


@dataclass(frozen=True)
class SimulateSettings:
    """params.yaml `simulate:`, the built-in proving ground (read with
    pipeline.settings.from_params)."""

    n_manoeuvres: int
    type_mix: Mapping[str, int]  # counts per type, scaled to n_manoeuvres (type_counts)
    esc_on_fraction: float
    mu_mean: float
    mu_spread: float  # mu uniform in mu_mean +- mu_spread
    step_s: float  # the RK4 step (model.DEFAULT_STEP outside the pipeline)
    n_workers: int  # processes; the results do not depend on it
    # an independent campaign of this many manoeuvres (the same type mix, its own seed),
    # held out for evaluate only; 0: none
    powered_test_manoeuvres: int
    sensors: str  # a profile of pipeline.sim.realism.PROFILES: "ideal", "test_track"

    def __post_init__(self) -> None:
        for key in ("n_manoeuvres", "n_workers", "powered_test_manoeuvres"):
            object.__setattr__(self, key, int(getattr(self, key)))
        for key in ("esc_on_fraction", "mu_mean", "mu_spread", "step_s"):
            object.__setattr__(self, key, float(getattr(self, key)))
        if not isinstance(self.type_mix, Mapping):
            raise SettingsError(
                f"params.yaml: 'simulate.type_mix' must be a mapping, got {self.type_mix!r}"
            )
        if self.sensors not in PROFILES:
            raise SettingsError(
                f"params.yaml: simulate.sensors must be one of {sorted(PROFILES)}, "
                f"got {self.sensors!r}"
            )
        if not self.step_s > 0:
            raise SettingsError(f"params.yaml: simulate.step_s must be positive: {self.step_s}")

    @property
    def realism(self) -> SensorRealism:
        return PROFILES[self.sensors]

    def catalogue(self, seed: int) -> list[ManoeuvreSpec]:
        """The campaign, then the powered test campaign: the same mix scaled to its size,
        drawn from a seed of its own (so the first part does not depend on it), its ids
        prefixed `pt_`."""
        mix = (self.type_mix, self.esc_on_fraction, self.mu_mean, self.mu_spread)
        specs = build_catalogue(self.n_manoeuvres, *mix, seed)
        if self.powered_test_manoeuvres > 0:
            powered_seed = int(np.random.SeedSequence([seed, 1]).generate_state(1)[0])
            specs += [
                replace(s, manoeuvre_id=f"pt_{s.manoeuvre_id}", set=POWERED_TEST)
                for s in build_catalogue(self.powered_test_manoeuvres, *mix, powered_seed)
            ]
        return specs


def type_counts(n_manoeuvres: int, type_mix: Mapping[str, int]) -> dict[str, int]:
    """Counts per type summing to n_manoeuvres: the mix itself, or scaled by largest remainder."""
    unknown = [t for t in type_mix if t not in MANOEUVRE_TYPES]
    if unknown:
        raise ValueError(f"unknown manoeuvre types {unknown}; known: {MANOEUVRE_TYPES}")
    total = sum(int(v) for v in type_mix.values())
    if total <= 0:
        raise ValueError("type_mix counts must sum to more than zero")
    if total == n_manoeuvres:
        return {t: int(v) for t, v in type_mix.items()}
    exact = {t: n_manoeuvres * int(v) / total for t, v in type_mix.items()}
    counts = {t: int(np.floor(x)) for t, x in exact.items()}
    by_remainder = sorted(exact, key=lambda t: (counts[t] - exact[t], t))
    for t in by_remainder[: n_manoeuvres - sum(counts.values())]:
        counts[t] += 1
    return counts


def build_catalogue(
    n_manoeuvres: int,
    type_mix: Mapping[str, int],
    esc_on_fraction: float,
    mu_mean: float,
    mu_spread: float,
    seed: int,
) -> list[ManoeuvreSpec]:
    """The manoeuvres, in type order; mu uniform in mu_mean +- mu_spread.

    ESC is on in round(esc_on_fraction * count) manoeuvres of every type, so both settings
    cover every type.
    """
    counts = type_counts(n_manoeuvres, type_mix)
    # one stream per type, so a type's manoeuvres do not depend on the other types' counts
    streams = np.random.SeedSequence(seed).spawn(len(MANOEUVRE_TYPES))
    specs = []
    for type_index, kind in enumerate(MANOEUVRE_TYPES):
        n = counts.get(kind, 0)
        if n == 0:
            continue
        rng = np.random.default_rng(streams[type_index])
        esc = np.zeros(n, bool)
        esc[rng.permutation(n)[: int(round(esc_on_fraction * n))]] = True
        mu = rng.uniform(mu_mean - mu_spread, mu_mean + mu_spread, n)
        seeds = rng.integers(0, 2**31 - 1, n)
        for i in range(n):
            specs.append(
                ManoeuvreSpec(f"{kind}_{i:03d}", kind, bool(esc[i]), float(mu[i]), int(seeds[i]))
            )
    return specs


@dataclass
class SimResult:
    spec: ManoeuvreSpec
    outputs: dict[str, np.ndarray]  # 200 Hz model outputs, model.OUTPUT_COLUMNS
    status: int
    severity: float
    attempts: int


def simulate_manoeuvre(
    spec: ManoeuvreSpec,
    vehicle: VehicleParams = DEFAULT_VEHICLE,
    front: TyreParams = FRONT_TYRE,
    rear: TyreParams = REAR_TYRE,
    dt: float = model.DEFAULT_STEP,
) -> SimResult:
    """Drive one manoeuvre; repeat at lower severity while it ends in a spin or off course."""
    steps = model.CONTROL_DT / dt
    if abs(steps - round(steps)) > 1e-9 or round(steps) % 2:
        raise ValueError(
            f"step {dt} s must divide the 10 ms control period an even number of times"
        )
    vp = vehicle.pack()
    k_us = understeer_gradient(vehicle, front, rear)
    ep = esc_params(k_us, vehicle.wheelbase)
    tf, tr = front.pack(), rear.pack()
    builder = drivers.BUILDERS[spec.type]
    severity = 1.0
    for attempt in range(1, MAX_ATTEMPTS + 1):
        inputs = builder(np.random.default_rng([spec.seed, 0]), severity, vehicle.wheelbase, k_us)
        x0 = model.initial_state(vp, inputs.x0, inputs.y0, inputs.psi0, inputs.v0)
        out, status = model.simulate(
            vp, tf, tr, spec.mu, dt, x0,
            inputs.steer_ol, inputs.vref, inputs.axref, inputs.lat_mode, inputs.lon_mode,
            inputs.path, inputs.closed, drivers.PATH_DS, inputs.driver, spec.esc, ep,
        )  # fmt: skip
        backs_off = status == model.STATUS_SPUN or (
            status == model.STATUS_LEFT_PATH and spec.type != "skidpad"
        )
        if not backs_off or attempt == MAX_ATTEMPTS:
            break
        severity *= BACKOFF
    outputs = {name: out[:, i].copy() for i, name in enumerate(model.OUTPUT_COLUMNS)}
    return SimResult(spec, outputs, int(status), severity, attempt)


def truth_frame(outputs: Mapping[str, np.ndarray]) -> pd.DataFrame:
    """Noise-free truth at 100 Hz in canonical names and SI units, plus diagnostics."""
    keep = slice(None, None, 2)  # the 200 Hz outputs start on the 100 Hz grid
    frame = {name: np.asarray(outputs[name])[keep] for name in model.OUTPUT_COLUMNS}
    frame["beta"] = np.arctan2(frame["vy"], frame["vx"])
    # what a perfect accelerometer on the rolled body would read
    frame["ay_imu"] = frame["ay"] * np.cos(frame["roll"]) + sensors.G_STANDARD * np.sin(
        frame["roll"]
    )
    canonical = ["t", "vx", "vy", "ax", "ay", "yaw_rate", "delta", "beta", *WHEEL_FORCES]
    rest = [c for c in frame if c not in canonical]
    return pd.DataFrame({c: frame[c] for c in [*canonical, *rest]})


def generate_one(
    spec: ManoeuvreSpec,
    out_dir: str | Path,
    vehicle: VehicleParams = DEFAULT_VEHICLE,
    dt: float = model.DEFAULT_STEP,
    realism: SensorRealism = IDEAL,
    tyres: tuple[TyreParams, TyreParams] = (FRONT_TYRE, REAR_TYRE),
) -> dict:
    """Simulate, measure and write one manoeuvre; return its summary row."""
    out_dir = Path(out_dir)
    result = simulate_manoeuvre(spec, vehicle, *tyres, dt=dt)
    groups, glitches, drawn = sensor_realism.record(
        result.outputs, spec.seed, vehicle.steering_ratio, vehicle.wheel_radius, realism
    )
    vendor.write_mdf4(
        out_dir / spec.file,
        groups,
        comment=f"synthetic proving ground: {spec.manoeuvre_id} ({spec.type}), "
        f"ESC {'on' if spec.esc else 'off'}",
    )
    truth = truth_frame(result.outputs)
    truth.to_parquet(out_dir / TRUTH_DIR / f"{spec.manoeuvre_id}.parquet", index=False)
    (out_dir / TRUTH_DIR / f"{spec.manoeuvre_id}.glitches.json").write_text(json.dumps(glitches))
    ay_meas = groups["vehicle_can"]["IMU_AccY"][1] * sensors.G_STANDARD
    return {
        **asdict(spec),
        "file": spec.file,
        "status": result.status,
        "attempts": result.attempts,
        "severity": result.severity,
        "duration_s": float(truth["t"].iloc[-1]),
        "n_samples": len(truth),
        "peak_beta_deg": float(np.degrees(np.abs(truth["beta"]).max())),
        "peak_ay": float(np.abs(truth["ay"]).max()),
        "n_ay_ge_4": int(np.sum(np.abs(ay_meas) >= 4.0)),
        "n_ay_meas": int(ay_meas.size),
        "n_glitches": len(glitches),
        "share_vx_below_2p5": float(np.mean(truth["vx"] < 2.5)),
        **drawn,
    }


def _generate_star(args: tuple) -> dict:
    return generate_one(*args)


def warm_up() -> None:
    """Compile (or load from the numba cache) the integrator before forking workers."""
    spec = ManoeuvreSpec("warm_up", "j_turn", True, 1.0, 0)
    simulate_manoeuvre(spec)


def generate_dataset(
    specs: list[ManoeuvreSpec],
    out_dir: str | Path,
    *,
    n_workers: int,
    vehicle: VehicleParams = DEFAULT_VEHICLE,
    dt: float = model.DEFAULT_STEP,
    realism: SensorRealism = IDEAL,
    tyres: tuple[TyreParams, TyreParams] = (FRONT_TYRE, REAR_TYRE),
    progress: bool = True,
) -> pd.DataFrame:
    """Write every manoeuvre's log and truth plus catalogue.csv; return the summary table.

    Results do not depend on n_workers: every manoeuvre draws from its own seed.
    """
    from tqdm import tqdm

    out_dir = Path(out_dir)
    (out_dir / TRUTH_DIR).mkdir(parents=True, exist_ok=True)
    for old in [*out_dir.glob("*.mf4"), *(out_dir / TRUTH_DIR).glob("*.parquet")]:
        old.unlink()
    warm_up()
    jobs = [(spec, out_dir, vehicle, dt, realism, tyres) for spec in specs]
    # longest first, so the last worker does not finish long after the others
    order = sorted(range(len(jobs)), key=lambda i: _expected_cost(specs[i].type), reverse=True)
    rows: list[dict | None] = [None] * len(jobs)
    bar = tqdm(
        total=len(jobs), desc="simulate", unit="manoeuvre", disable=None if progress else True
    )
    if n_workers <= 1:
        for i in order:
            rows[i] = generate_one(*jobs[i])
            bar.update()
    else:
        ctx = multiprocessing.get_context("fork")
        with ctx.Pool(n_workers) as pool:
            results = pool.imap(_generate_star, [jobs[i] for i in order], chunksize=1)
            for i, row in zip(order, results, strict=True):
                rows[i] = row
                bar.update()
    bar.close()
    summary = pd.DataFrame(rows)
    catalogue = summary[["file", "manoeuvre_id", "type", "esc", "set"]].copy()
    catalogue["esc"] = catalogue["esc"].map({True: "true", False: "false"})
    catalogue.to_csv(out_dir / CATALOGUE_FILE, index=False)
    summary.to_csv(out_dir / TRUTH_DIR / SUMMARY_FILE, index=False)
    return summary


def _expected_cost(kind: str) -> float:
    return {"skidpad": 90.0, "track_lap": 120.0, "random_steer": 60.0, "spiral": 40.0}.get(
        kind, 20.0
    )


def dataset_metrics(summary: pd.DataFrame) -> dict[str, float]:
    """The figures the simulate stage reports (and issue 3's done-when checks)."""
    return {
        "n_manoeuvres": float(len(summary)),
        "total_duration_s": float(summary["duration_s"].sum()),
        "total_duration_h": float(summary["duration_s"].sum() / 3600.0),
        "peak_beta_deg": float(summary["peak_beta_deg"].max()),
        "n_peak_beta_ge_8deg": float((summary["peak_beta_deg"] >= 8.0).sum()),
        "peak_ay": float(summary["peak_ay"].max()),
        "share_ay_ge_4": float(summary["n_ay_ge_4"].sum() / summary["n_ay_meas"].sum()),
        "n_backed_off": float((summary["attempts"] > 1).sum()),
        "n_spun": float((summary["status"] == model.STATUS_SPUN).sum()),
    }
