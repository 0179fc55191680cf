"""Identification of the Dugoff axle tyre parameters (cornering stiffnesses, friction).

Two methods, both least squares of axle lateral forces against axle slip angles computed with
the reference sideslip (vy = vx tan(beta)) and the measured yaw rate, on the training set:

``forces``  the axle forces measured by the wheel force transducers (fy_fl + fy_fr,
            fy_rl + fy_rr).
``imu``     for data without force transducers: the axle forces that the single-track model's
            own equations (Eq. 4) require, from the measured lateral acceleration and yaw
            acceleration,
                Fyf cos(delta) = (m ay lr + Izz r') / L,   Fyr = (m ay lf - Izz r') / L,
            restricted to quasi-steady cornering (|r'| below a threshold): r' is the derivative
            of the low-passed yaw rate and is noisy, so the steady samples, where it is
            negligible, are the ones where the reconstruction is trustworthy.

The model is fitted as the filters use it: static axle loads and one friction coefficient for
both axles. Normalising each axle's residuals by its load weights the axles equally, and a
soft-L1 loss keeps kerb strikes and sensor spikes from pulling the fit.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from scipy.optimize import least_squares

from pipeline.schema import DataError, axle_lateral_forces, has_tyre_forces
from pipeline.settings import SettingsError
from pipeline.signal import LowPass, lowpass
from pipeline.vehicle import Vehicle, VehicleParams, dugoff_array, dugoff_saturated

log = logging.getLogger(__name__)

METHODS = ("auto", "forces", "imu")
TYRE_FIELDS = ("c_front", "c_rear", "mu")  # the identified Vehicle fields


@dataclass(frozen=True)
class IdentifySettings:
    """params.yaml `identify:` (read with pipeline.settings.from_params)."""

    method: str  # auto: forces when every training manoeuvre has them, else imu
    vx_min: float  # m/s; slip angles from vy / vx are unreliable at walking speed
    ax_max: float  # m/s^2; Dugoff pure lateral slip: leave hard braking/traction out
    decimate: int  # every n-th sample: neighbours at 100 Hz carry little new information
    yaw_acc_max: float  # rad/s^2, quasi-steady threshold of the imu method
    lowpass_hz: float  # smoothing of ay and yaw rate before the imu reconstruction
    mu_bounds: tuple[float, float]
    c_bounds: tuple[float, float]  # N/rad per axle
    # identify the accelerometer's gain over the force-based ay (roll-gravity leakage) from
    # the measured axle forces (method forces only; otherwise 1)
    ay_gain: bool

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise SettingsError(
                f"params.yaml: identify.method '{self.method}' is not one of {METHODS}"
            )
        for key in ("vx_min", "ax_max", "yaw_acc_max", "lowpass_hz"):
            object.__setattr__(self, key, float(getattr(self, key)))
        object.__setattr__(self, "decimate", int(self.decimate))
        if self.decimate < 1:
            raise SettingsError("params.yaml: identify.decimate must be >= 1")
        for key in ("mu_bounds", "c_bounds"):
            bounds = tuple(float(v) for v in getattr(self, key))
            if len(bounds) != 2 or not 0 < bounds[0] < bounds[1]:
                raise SettingsError(
                    f"params.yaml: identify.{key} must be [low, high], 0 < low < high"
                )
            object.__setattr__(self, key, bounds)


@dataclass
class AxleSamples:
    tan_front: list[np.ndarray] = field(default_factory=list)
    tan_rear: list[np.ndarray] = field(default_factory=list)
    fy_front: list[np.ndarray] = field(default_factory=list)
    fy_rear: list[np.ndarray] = field(default_factory=list)
    # the measured ay and the single-track ay of the (measured) forces, for the ay gain
    ay: list[np.ndarray] = field(default_factory=list)
    ay_forces: list[np.ndarray] = field(default_factory=list)

    def arrays(self) -> tuple[np.ndarray, ...]:
        return tuple(
            np.concatenate(x) if x else np.zeros(0)
            for x in (self.tan_front, self.tan_rear, self.fy_front, self.fy_rear)
        )


def slip_tangents(frame: pd.DataFrame, vehicle: Vehicle) -> tuple[np.ndarray, np.ndarray]:
    """tan(alpha_f), tan(alpha_r) from the reference sideslip and the measured yaw rate."""
    vx = frame["vx"].to_numpy(float)
    vy = vx * np.tan(frame["beta"].to_numpy(float))
    r = frame["yaw_rate"].to_numpy(float)
    delta = frame["delta"].to_numpy(float)
    alpha_f = delta - np.arctan((vy + vehicle.lf * r) / vx)
    alpha_r = -np.arctan((vy - vehicle.lr * r) / vx)
    return np.tan(alpha_f), np.tan(alpha_r)


def forces_from_imu(
    frame: pd.DataFrame, vehicle: Vehicle, lowpass_hz: float = 5.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Axle forces from ay and yaw acceleration (Eq. 4 solved for the forces), and r'."""
    spec = LowPass(cutoff_hz=lowpass_hz, mode="zero_phase")
    ay = frame["ay"].to_numpy(float)
    r = frame["yaw_rate"].to_numpy(float)
    t = frame["t"].to_numpy(float)
    if len(frame) > 3 * spec.numtaps:
        ay = lowpass(ay, spec)
        r = lowpass(r, spec)
    yaw_acc = np.gradient(r, t) if len(t) > 1 else np.zeros_like(r)
    L = vehicle.wheelbase
    cos_d = np.cos(frame["delta"].to_numpy(float))
    fy_front = (vehicle.mass * ay * vehicle.lr + vehicle.izz * yaw_acc) / L / cos_d
    fy_rear = (vehicle.mass * ay * vehicle.lf - vehicle.izz * yaw_acc) / L
    return fy_front, fy_rear, yaw_acc


def collect(
    frames: Iterable[tuple[str, pd.DataFrame]],
    vehicle: Vehicle,
    settings: IdentifySettings,
    method: str,
) -> tuple[AxleSamples, dict[str, int]]:
    samples = AxleSamples()
    counts = {"manoeuvres": 0, "samples_total": 0, "samples_used": 0}
    for mid, frame in frames:
        if "beta" not in frame.columns:
            raise DataError(mid, "beta", "reference sideslip needed to identify the tyres")
        tan_f, tan_r = slip_tangents(frame, vehicle)
        keep = (frame["vx"].to_numpy(float) >= settings.vx_min) & (
            np.abs(frame["ax"].to_numpy(float)) <= settings.ax_max
        )
        if method == "forces":
            fy_f, fy_r = axle_lateral_forces(frame)
        else:
            fy_f, fy_r, yaw_acc = forces_from_imu(frame, vehicle, settings.lowpass_hz)
            keep &= np.abs(yaw_acc) <= settings.yaw_acc_max
        keep &= np.isfinite(tan_f) & np.isfinite(tan_r) & np.isfinite(fy_f) & np.isfinite(fy_r)
        idx = np.flatnonzero(keep)[:: settings.decimate]
        counts["manoeuvres"] += 1
        counts["samples_total"] += len(frame)
        counts["samples_used"] += len(idx)
        samples.tan_front.append(tan_f[idx])
        samples.tan_rear.append(tan_r[idx])
        samples.fy_front.append(np.asarray(fy_f)[idx])
        samples.fy_rear.append(np.asarray(fy_r)[idx])
        cos_d = np.cos(frame["delta"].to_numpy(float))
        samples.ay.append(frame["ay"].to_numpy(float)[idx])
        samples.ay_forces.append(((np.asarray(fy_f) * cos_d + fy_r) / vehicle.mass)[idx])
    return samples, counts


def fit_ay_gain(samples: AxleSamples) -> dict[str, float]:
    """The least-squares gain of the measured ay over the single-track ay of the measured
    axle forces, (Fyf cos delta + Fyr) / m, through the origin: a body that rolls by
    k_roll ay adds g sin(roll) ~ g k_roll ay to a body-fixed accelerometer, so the gain is
    ~1 + g k_roll. Also the RMS residual before and after (m/s^2)."""
    ay = np.concatenate(samples.ay)
    a_f = np.concatenate(samples.ay_forces)
    ok = np.isfinite(ay) & np.isfinite(a_f)
    ay, a_f = ay[ok], a_f[ok]
    if not np.any(a_f != 0):
        raise DataError("training set", "fy_*", "no lateral force to identify the ay gain on")
    gain = float(np.dot(a_f, ay) / np.dot(a_f, a_f))
    return {
        "gain": gain,
        "roll_gradient_deg_per_g": math.degrees(gain - 1.0),
        "rms_residual_unit_gain": float(np.sqrt(np.mean((ay - a_f) ** 2))),
        "rms_residual": float(np.sqrt(np.mean((ay - gain * a_f) ** 2))),
        "n_samples": int(ok.sum()),
    }


def _axle_stats(t: np.ndarray, f: np.ndarray, c: float, mu_fz: float) -> dict[str, float]:
    pred = dugoff_array(t, c, mu_fz)
    err = pred - f
    ss_tot = float(np.sum((f - f.mean()) ** 2))
    return {
        "rmse_n": float(np.sqrt(np.mean(err**2))),
        "r2": float(1.0 - np.sum(err**2) / ss_tot) if ss_tot > 0 else math.nan,
        "saturated_fraction": float(np.mean(dugoff_saturated(t, c, mu_fz))),
        "max_abs_slip_deg": float(np.degrees(np.arctan(np.max(np.abs(t))))),
    }


def fit(
    samples: AxleSamples,
    vehicle: Vehicle,
    settings: IdentifySettings,
    fixed: Mapping[str, float] | None = None,
) -> tuple[Vehicle, dict[str, Any]]:
    """Least-squares (C_front, C_rear, mu) of the Dugoff axle model; fit statistics. The
    fields in `fixed` (of TYRE_FIELDS) are held at the given values and only the others are
    fitted (all fixed: only the statistics of those values)."""
    fixed = {k: float(v) for k, v in (fixed or {}).items()}
    unknown = sorted(set(fixed) - set(TYRE_FIELDS))
    if unknown:
        raise ValueError(f"fixed tyre parameter '{unknown[0]}' is not one of {TYRE_FIELDS}")
    tan_f, tan_r, fy_f, fy_r = samples.arrays()
    if tan_f.size < 20:
        raise DataError(
            "training set", None, f"only {tan_f.size} samples usable for tyre identification"
        )
    fz_f, fz_r = vehicle.fz_front, vehicle.fz_rear

    # start from the initial slope through the origin on the small-slip samples
    def slope(t, f):
        small = np.abs(t) < 0.02
        return (
            float(np.sum(t[small] * f[small]) / max(np.sum(t[small] ** 2), 1e-12))
            if small.sum() > 10
            else 1e5
        )

    lo_c, hi_c = settings.c_bounds
    lo_mu, hi_mu = settings.mu_bounds
    x0 = np.array(
        [
            np.clip(slope(tan_f, fy_f), lo_c * 1.01, hi_c * 0.99),
            np.clip(slope(tan_r, fy_r), lo_c * 1.01, hi_c * 0.99),
            np.clip(
                max(np.max(np.abs(fy_f)) / fz_f, np.max(np.abs(fy_r)) / fz_r),
                lo_mu * 1.01,
                hi_mu * 0.99,
            ),
        ]
    )
    scale = np.array([1e5, 1e5, 1.0])
    lower = np.array([lo_c, lo_c, lo_mu])
    upper = np.array([hi_c, hi_c, hi_mu])
    free = np.array([k not in fixed for k in TYRE_FIELDS])
    held = np.array([fixed.get(k, 0.0) for k in TYRE_FIELDS])

    def unpack(z: np.ndarray) -> np.ndarray:
        values = held.copy()
        values[free] = z * scale[free]
        return values

    def residuals(z: np.ndarray) -> np.ndarray:
        c_f, c_r, mu = unpack(z)
        return np.concatenate(
            [
                (dugoff_array(tan_f, c_f, mu * fz_f) - fy_f) / fz_f,
                (dugoff_array(tan_r, c_r, mu * fz_r) - fy_r) / fz_r,
            ]
        )

    std = np.full(3, np.nan)
    if free.any():
        result = least_squares(
            residuals,
            x0[free] / scale[free],
            loss="soft_l1",
            f_scale=0.05,
            bounds=(lower[free] / scale[free], upper[free] / scale[free]),
        )
        c_f, c_r, mu = unpack(result.x)
        converged = bool(result.success)
        # parameter standard errors from the Gauss-Newton covariance of the (robust) fit
        dof = max(result.fun.size - int(free.sum()), 1)
        s2 = 2.0 * result.cost / dof
        try:
            cov = np.linalg.inv(result.jac.T @ result.jac) * s2
            std[free] = np.sqrt(np.clip(np.diag(cov), 0, None)) * scale[free]
        except np.linalg.LinAlgError:
            pass
    else:
        c_f, c_r, mu = held
        converged = True

    identified = replace(vehicle, c_front=float(c_f), c_rear=float(c_r), mu=float(mu))
    stats = {
        "n_samples": int(tan_f.size),
        "converged": converged,
        "front": _axle_stats(tan_f, fy_f, c_f, mu * fz_f),
        "rear": _axle_stats(tan_r, fy_r, c_r, mu * fz_r),
        # held parameters have no standard error
        "std": {k: float(std[i]) for i, k in enumerate(TYRE_FIELDS) if free[i]},
    }
    return identified, stats


def identify(
    frames: Iterable[tuple[str, pd.DataFrame]],
    vehicle: Vehicle,
    settings: IdentifySettings,
    overrides: Mapping[str, float] | None = None,
) -> tuple[Vehicle, dict[str, Any]]:
    """Identify (C_front, C_rear, mu) on training manoeuvres; returns the vehicle with them and
    a report (method, sample counts, fit statistics).

    `overrides` (Vehicle fields c_front, c_rear, mu -> value, e.g. from a tyre test) replace
    the identified values in the returned vehicle. The free identification still runs and
    stays the report's top level; report["overrides"] has the given, identified and used
    values, the parameters refitted with the overrides held (a friction given, the cornering
    stiffnesses are refitted for it) and the fit statistics of the used values."""
    overrides = {k: float(v) for k, v in (overrides or {}).items()}
    frames = list(frames)
    if not frames:
        raise DataError("training set", None, "no manoeuvres to identify the tyres on")
    method = settings.method
    if method == "auto":
        method = "forces" if all(has_tyre_forces(f) for _, f in frames) else "imu"
    elif method == "forces":
        missing = [mid for mid, f in frames if not has_tyre_forces(f)]
        if missing:
            raise DataError(missing[0], "fy_*", "method 'forces' needs wheel force transducers")
    samples, counts = collect(frames, vehicle, settings, method)
    identified, stats = fit(samples, vehicle, settings)
    used = identified
    if overrides:
        used, used_stats = fit(samples, vehicle, settings, fixed=overrides)
    ay_gain = fit_ay_gain(samples) if settings.ay_gain and method == "forces" else None
    if ay_gain is not None:
        used = replace(used, ay_gain=ay_gain["gain"])
    description = {
        "forces": "least squares of measured axle lateral forces (fy_fl+fy_fr, fy_rl+fy_rr) "
        "against slip angles from the reference beta and measured yaw rate",
        "imu": "least squares of axle forces reconstructed from ay and yaw acceleration "
        "(Eq. 4 solved for the forces) in quasi-steady cornering against slip angles "
        "from the reference beta and measured yaw rate",
    }[method]
    report = {
        "method": method,
        "description": description,
        **counts,
        **stats,
        "ay_gain": ay_gain,
        "settings": {
            k: (list(v) if isinstance(v, tuple) else v) for k, v in settings.__dict__.items()
        },
    }
    if overrides:
        report["overrides"] = {
            "given": overrides,
            "identified": {k: getattr(identified, k) for k in TYRE_FIELDS},
            "used": {k: getattr(used, k) for k in TYRE_FIELDS},
            "refitted": [k for k in TYRE_FIELDS if k not in overrides],
            **{k: used_stats[k] for k in ("converged", "front", "rear", "std")},
        }
    return used, report


@dataclass(frozen=True)
class Identification:
    """The identify stage's result: the vehicle the filters use and how it was found."""

    vehicle: Vehicle  # the chassis with the identified tyre, overrides applied
    report: dict[str, Any]  # method, sample counts, fit statistics (and the overrides)
    izz_approximated: bool
    n_train: int  # training manoeuvres

    @property
    def identified(self) -> dict[str, float]:
        """The freely identified tyre (before any override)."""
        return self.report.get("overrides", {}).get("identified") or {
            k: getattr(self.vehicle, k) for k in TYRE_FIELDS
        }

    def to_dict(self) -> dict[str, Any]:
        """models/vehicle.json."""
        return {
            "vehicle": self.vehicle.to_dict(),
            "izz_source": "approximation mass lf lr" if self.izz_approximated else "params",
            "identification": self.report,
            "train_manoeuvres": self.n_train,
        }

    def metrics(self) -> dict[str, float]:
        """The MLflow metrics of the identify run."""
        return {
            **{k: getattr(self.vehicle, k) for k in TYRE_FIELDS},
            **{f"identified_{k}": v for k, v in self.identified.items()},
            "izz": self.vehicle.izz,
            "r2_front": self.report["front"]["r2"],
            "r2_rear": self.report["rear"]["r2"],
            "rmse_front_n": self.report["front"]["rmse_n"],
            "rmse_rear_n": self.report["rear"]["rmse_n"],
            "n_samples": self.report["n_samples"],
        }


def identify_tyres(
    frames: Mapping[str, pd.DataFrame], car: VehicleParams, settings: IdentifySettings
) -> Identification:
    """The identify stage's work: the tyre of `car` (params.yaml `vehicle:`) identified on the
    training manoeuvres, its overrides applied, with what it did logged."""
    if car.izz_approximated:
        log.info(
            "vehicle.izz is null: yaw inertia approximated as mass lf lr = %.0f kg m^2 "
            "(dynamic index 1; docs/filters.md, 'Another car')",
            car.chassis.izz,
        )
    log.info("identifying tyres on %d training manoeuvres", len(frames))
    vehicle, report = identify(frames.items(), car.chassis, settings, car.overrides)
    result = Identification(vehicle, report, car.izz_approximated, len(frames))
    identified = result.identified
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
    return result


def load_vehicle(path: str | Path) -> Vehicle:
    """models/vehicle.json -> Vehicle (what the tune stage and the filters use)."""
    return Vehicle.from_dict(json.loads(Path(path).read_text())["vehicle"])
