"""What a filter's tuning searches (`TuningProblem`, built by `tuning_problem`): the untuned
filter with its observation noise from sensor statistics (`sensor_noise`), the log-scaled
search box (with the optional noise and friction boxes), the cost and the packed training and
validation manoeuvres."""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np
import pandas as pd

from pipeline.estimators.filter_batch import PackedData, pack
from pipeline.estimators.filter_config import FilterConfig, kind_of
from pipeline.schema import axle_lateral_forces, has_tyre_forces
from pipeline.tuning.objective import (
    CostSpec,
    FilterObjective,
    search_space,
    signal_scales,
)
from pipeline.tuning.tune_settings import TuneSettings
from pipeline.vehicle import Vehicle

log = logging.getLogger(__name__)


def sensor_noise(
    frames: Iterable[pd.DataFrame], cutoff_hz: float = 5.0, numtaps: int = 51
) -> dict[str, float]:
    """Observation noise from sensor statistics: the robust standard deviation
    (1.4826 x median absolute deviation) of each measured signal minus its zero-phase 5 Hz FIR
    low-pass, pooled over manoeuvres. The vehicle's own motion lies below 5 Hz (the band the
    paper keeps for its networks), so what is above it is sensor noise; the MAD keeps the
    estimate from being inflated by the occasional transient edge."""
    from pipeline.signal import LowPass, lowpass

    spec = LowPass(cutoff_hz=cutoff_hz, numtaps=numtaps, mode="zero_phase")
    residuals: dict[str, list[np.ndarray]] = {
        "ay": [],
        "yaw_rate": [],
        "fy_front": [],
        "fy_rear": [],
    }
    for frame in frames:
        if len(frame) < 3 * numtaps:
            continue
        signals = {"ay": frame["ay"].to_numpy(float), "yaw_rate": frame["yaw_rate"].to_numpy(float)}
        if has_tyre_forces(frame):
            signals["fy_front"], signals["fy_rear"] = axle_lateral_forces(frame)
        for key, x in signals.items():
            residuals[key].append(x - lowpass(x, spec))
    out = {}
    for key, parts in residuals.items():
        if parts:
            r = np.concatenate(parts)
            out[f"sigma_{key}"] = float(1.4826 * np.median(np.abs(r - np.median(r))))
    return out


def base_config(
    name: str, vehicle: Vehicle, noise: Mapping[str, float], settings: TuneSettings
) -> FilterConfig:
    """The untuned filter: the vehicle, the measured observation noise (the force noise only
    for the *_tyre filters), the initial covariance and the UKF's sigma points."""
    tyre = kind_of(name).tyre
    return FilterConfig(
        name,
        vehicle=vehicle,
        **{k: v for k, v in noise.items() if tyre or not k.startswith("sigma_fy")},
        p0_vy=float(settings.initial.p0_vy),
        p0_r=float(settings.initial.p0_r),
        ukf_alpha=float(settings.ukf.alpha),
        ukf_beta=float(settings.ukf.beta),
        ukf_kappa=float(settings.ukf.kappa),
        eq6_band=settings.eq6_band,
    )


def noise_box_bounds(noise: Mapping[str, float], factor: float, tyre: bool) -> dict[str, tuple]:
    """Bounds [s / factor, s * factor] around each sensor-statistics noise s (a departure from
    the paper, which takes R from the sensor statistics): one force noise for both axles,
    around the geometric mean of the two."""
    out = {
        "sigma_ay": (noise["sigma_ay"] / factor, noise["sigma_ay"] * factor),
        "sigma_yaw_rate": (noise["sigma_yaw_rate"] / factor, noise["sigma_yaw_rate"] * factor),
    }
    if tyre:
        fy = math.sqrt(noise["sigma_fy_front"] * noise["sigma_fy_rear"])
        out["sigma_fy"] = (fy / factor, fy * factor)
    return out


@dataclass
class TuningProblem:
    """What a filter's tuning searches: the filter with its observation noise from sensor
    statistics (`base`), the log-scaled box (`space`), the cost (`spec`, `w_nl`) and the
    packed training and validation manoeuvres. tune_filter and bench/bench_tuning.py build
    it here, so the benchmark's landscape is the stage's."""

    noise: dict[str, float]
    base: FilterConfig
    space: dict[str, tuple[float, float]]
    spec: CostSpec
    w_nl: float
    train: PackedData
    val: PackedData

    def objective(self) -> FilterObjective:
        return FilterObjective(self.base, self.train, w_nl=self.w_nl, spec=self.spec)

    def val_objective(self) -> FilterObjective:
        return FilterObjective(self.base, self.val, self.w_nl, self.spec)


def tuning_problem(
    name: str,
    train: Mapping[str, pd.DataFrame],
    val: Mapping[str, pd.DataFrame],
    vehicle: Vehicle,
    settings: TuneSettings,
    ay_nl: float,
) -> TuningProblem:
    """Filter `name`'s tuning problem on the `train` and `val` manoeuvres (id -> cleaned frame)
    with the identified `vehicle`, as `settings` (params.yaml tune:) define it; the cost's
    non-linear range is |ay| >= `ay_nl` [m/s^2], evaluate's (params.yaml evaluate.ay_nl)."""
    kind = kind_of(name)
    noise = sensor_noise(train.values(), settings.noise.cutoff_hz, settings.noise.numtaps)
    log.info(
        "observation noise from sensor statistics: %s",
        ", ".join(f"{k} {v:.4g}" for k, v in noise.items()),
    )
    base = base_config(name, vehicle, noise, settings)
    max_n = settings.max_samples_per_manoeuvre
    train_data = pack(train, ay_nl, tyre=kind.tyre, max_samples=max_n)
    val_data = pack(val, ay_nl, tyre=kind.tyre, max_samples=max_n)
    bounds = dict(settings.bounds)
    if settings.noise_box is not None:
        bounds = {**noise_box_bounds(noise, float(settings.noise_box), kind.tyre), **bounds}
    if settings.mu_box is not None:
        f = float(settings.mu_box)
        bounds = {"mu": (vehicle.mu / f, vehicle.mu * f), **bounds}
    spec = CostSpec(
        settings.cost,
        scales=signal_scales(train_data) if settings.cost == "beta_innovation" else None,
        consistency_weight=float(settings.consistency_weight),
        nz=kind.nz,
    )
    space = search_space(base, settings.box, bounds)
    return TuningProblem(
        noise, base, space, spec, float(settings.cost_nl_weight), train_data, val_data
    )
