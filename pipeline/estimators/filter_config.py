"""What a tuned EKF / UKF sideslip estimator is: its kind and its complete configuration.

The four estimators are one implementation in four configurations:

    ekf       EKF, measurement set Y1 (ay, yaw rate)
    ekf_tyre  EKF, Y2 (Y1 plus front and rear axle lateral forces), Eq. 6 adaptation
    ukf       UKF (Merwe scaled sigma points), Y1
    ukf_tyre  UKF, Y2, Eq. 6 adaptation

`FilterConfig` holds everything a tuned filter needs, packs it into the kernels' parameter
vector (`theta`) and round-trips through JSON (models/filters/<name>.json, written and read by
pipeline.estimators.filters); PROCESS_NOISE and ADAPTATION name the parameters the tuning
searches.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np

from pipeline.estimators._kernels.layout import (
    N_THETA,
    T_ADAPT,
    T_BAND_CLIP,
    T_P0_R,
    T_P0_VY,
    T_PSEUDO_SCALE,
    T_R_MAX,
    T_SIGMA_AY,
    T_SIGMA_FY_FRONT,
    T_SIGMA_FY_REAR,
    T_SIGMA_R,
    T_SIGMA_VY,
    T_SIGMA_YAW,
    T_SLOPE,
    T_TR,
    T_TR_LOW,
    T_UKF_ALPHA,
    T_UKF_BETA,
    T_UKF_KAPPA,
)
from pipeline.schema import DT
from pipeline.vehicle import Vehicle


@dataclass(frozen=True)
class FilterKind:
    is_ukf: bool
    tyre: bool

    @property
    def nz(self) -> int:
        return 4 if self.tyre else 2

    @property
    def measurement_set(self) -> str:
        return "Y2" if self.tyre else "Y1"


KINDS: dict[str, FilterKind] = {
    "ekf": FilterKind(is_ukf=False, tyre=False),
    "ekf_tyre": FilterKind(is_ukf=False, tyre=True),
    "ukf": FilterKind(is_ukf=True, tyre=False),
    "ukf_tyre": FilterKind(is_ukf=True, tyre=True),
}

# the parameters the tuning stage searches (process noise; for Y2 also the adaptation)
PROCESS_NOISE = ("sigma_vy", "sigma_r")
ADAPTATION = ("tr", "tr_low_ratio", "r_max", "slope")
EQ6_BANDS = ("literal", "clipped")


def kind_of(name: str) -> FilterKind:
    if name not in KINDS:
        raise ValueError(f"unknown filter '{name}'; known: {tuple(KINDS)}")
    return KINDS[name]


@dataclass(frozen=True)
class FilterConfig:
    """A complete filter: estimator name, vehicle and tyre, noise, adaptation, initial state.

    Noise is per discrete step: Q = diag(sigma_vy^2, sigma_r^2) is added to the predicted
    covariance at every 0.01 s step; R = diag(sigma_ay^2, sigma_yaw_rate^2[, sigma_fy_front^2,
    sigma_fy_rear^2]). The initial state is vy = 0 and the first measured yaw rate, with
    P0 = diag(p0_vy^2, p0_r^2)."""

    name: str
    vehicle: Vehicle = field(default_factory=Vehicle)
    sigma_vy: float = 0.05  # m/s per step
    sigma_r: float = 0.005  # rad/s per step
    sigma_ay: float = 0.3  # m/s^2
    sigma_yaw_rate: float = 0.01  # rad/s
    sigma_fy_front: float = 300.0  # N
    sigma_fy_rear: float = 300.0  # N
    tr: float = 700.0  # N, adaptation threshold (paper)
    tr_low: float = 350.0  # N, hysteresis lower threshold (not in the paper: tuned)
    r_max: float = 12.5  # N, largest reduction (paper)
    slope: float = 800.0  # N, slope steepness (paper)
    p0_vy: float = 0.5  # m/s
    p0_r: float = 0.05  # rad/s
    ukf_alpha: float = 1.0  # Merwe sigma-point spread; with kappa = 3 - n the classic choice
    ukf_beta: float = 2.0
    ukf_kappa: float = 1.0
    dt: float = DT
    # the pseudo-measurement's sigma is this times the given beta_pseudo_std
    pseudo_beta_scale: float = 1.0
    # Eq. 6 inside the hysteresis band: "literal" squares dF - Tr also when dF < Tr (the paper's
    # equation), "clipped" uses max(dF - Tr, 0) (no reduction below Tr)
    eq6_band: str = "literal"
    # post-hoc calibration of beta_std, fitted on validation after the tuning:
    # beta_std = sqrt(scale^2 std_P^2 + floor^2) (floor in rad); (1, 0) is the raw covariance
    std_scale: float = 1.0
    std_floor: float = 0.0

    def __post_init__(self) -> None:
        kind_of(self.name)
        if not 0 < self.tr_low <= self.tr:
            raise ValueError(f"hysteresis needs 0 < tr_low <= tr, got {self.tr_low}, {self.tr}")
        if not (math.isfinite(self.pseudo_beta_scale) and self.pseudo_beta_scale > 0):
            raise ValueError(
                f"pseudo_beta_scale must be finite and > 0, got {self.pseudo_beta_scale}"
            )
        if self.eq6_band not in EQ6_BANDS:
            raise ValueError(f"eq6_band '{self.eq6_band}' not one of {EQ6_BANDS}")
        if not (
            self.std_scale >= 0 and self.std_floor >= 0 and self.std_scale + self.std_floor > 0
        ):
            raise ValueError(
                f"beta_std calibration needs scale, floor >= 0, not both 0: "
                f"{self.std_scale}, {self.std_floor}"
            )

    @property
    def kind(self) -> FilterKind:
        return KINDS[self.name]

    @property
    def adapt(self) -> bool:
        return self.kind.tyre

    def theta(self) -> np.ndarray:
        """The packed vector the kernels take (indices T_* in _kernels.layout)."""
        t = np.zeros(N_THETA)
        t[T_SIGMA_VY] = self.sigma_vy
        t[T_SIGMA_R] = self.sigma_r
        t[T_SIGMA_AY] = self.sigma_ay
        t[T_SIGMA_YAW] = self.sigma_yaw_rate
        t[T_SIGMA_FY_FRONT] = self.sigma_fy_front
        t[T_SIGMA_FY_REAR] = self.sigma_fy_rear
        t[T_ADAPT] = 1.0 if self.adapt else 0.0
        t[T_TR] = self.tr
        t[T_TR_LOW] = self.tr_low
        t[T_R_MAX] = self.r_max
        t[T_SLOPE] = self.slope
        t[T_P0_VY] = self.p0_vy
        t[T_P0_R] = self.p0_r
        t[T_UKF_ALPHA] = self.ukf_alpha
        t[T_UKF_BETA] = self.ukf_beta
        t[T_UKF_KAPPA] = self.ukf_kappa
        t[T_PSEUDO_SCALE] = self.pseudo_beta_scale
        t[T_BAND_CLIP] = 1.0 if self.eq6_band == "clipped" else 0.0
        return t

    @property
    def calibrated(self) -> bool:
        return (self.std_scale, self.std_floor) != (1.0, 0.0)

    def calibrate_std(self, std: np.ndarray) -> np.ndarray:
        """The reported beta_std from the covariance's first-order std (rad)."""
        if not self.calibrated:
            return std
        return np.sqrt((self.std_scale * std) ** 2 + self.std_floor**2)

    def with_tuned(self, values: Mapping[str, float]) -> FilterConfig:
        """A copy with tuned values; `tr_low_ratio` (the searched form of the hysteresis lower
        threshold, tr_low / tr, keeps tr_low <= tr on a box) becomes tr_low, `sigma_fy`
        (an optionally tuned force noise) sets both axles' force noise and `mu` (an optionally
        tuned friction) the vehicle's."""
        values = {k: float(v) for k, v in values.items()}
        mu = values.pop("mu", None)  # a tuned friction (tune.mu_box) is the model tyre's
        if mu is not None:
            values["vehicle"] = replace(self.vehicle, mu=mu)
        fy = values.pop("sigma_fy", None)  # a tuned force noise applies to both axles
        if fy is not None:
            values["sigma_fy_front"] = values["sigma_fy_rear"] = fy
        ratio = values.pop("tr_low_ratio", None)
        if ratio is not None:
            values["tr_low"] = ratio * values.get("tr", self.tr)
        return replace(self, **values)

    def to_dict(self) -> dict[str, Any]:
        kind = self.kind
        return {
            "estimator": self.name,
            "filter": "ukf" if kind.is_ukf else "ekf",
            "measurement_set": kind.measurement_set,
            "model": "single-track, Dugoff axle tyres, static axle loads, explicit Euler",
            "dt": self.dt,
            "vehicle": self.vehicle.to_dict(),
            "process_noise": {"sigma_vy": self.sigma_vy, "sigma_r": self.sigma_r},
            "observation_noise": {
                "sigma_ay": self.sigma_ay,
                "sigma_yaw_rate": self.sigma_yaw_rate,
                "sigma_fy_front": self.sigma_fy_front,
                "sigma_fy_rear": self.sigma_fy_rear,
            },
            "adaptation": {
                "enabled": self.adapt,
                "tr": self.tr,
                "tr_low": self.tr_low,
                "r_max": self.r_max,
                "slope": self.slope,
                "band": self.eq6_band,
            },
            "initial": {
                "vy": 0.0,
                "yaw_rate": "first sample",
                "p0_vy": self.p0_vy,
                "p0_r": self.p0_r,
            },
            "unscented": {"alpha": self.ukf_alpha, "beta": self.ukf_beta, "kappa": self.ukf_kappa},
            "pseudo_measurement": {"beta_std_scale": self.pseudo_beta_scale},
            "beta_std_calibration": {
                "scale": self.std_scale,
                "floor_rad": self.std_floor,
                "fitted_on": "validation" if self.calibrated else None,
            },
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> FilterConfig:
        return cls(
            name=d["estimator"],
            vehicle=Vehicle.from_dict(d["vehicle"]),
            dt=float(d.get("dt", DT)),
            **{k: float(v) for k, v in d["process_noise"].items()},
            **{k: float(v) for k, v in d["observation_noise"].items()},
            **{k: float(d["adaptation"][k]) for k in ("tr", "tr_low", "r_max", "slope")},
            p0_vy=float(d["initial"]["p0_vy"]),
            p0_r=float(d["initial"]["p0_r"]),
            ukf_alpha=float(d["unscented"]["alpha"]),
            ukf_beta=float(d["unscented"]["beta"]),
            ukf_kappa=float(d["unscented"]["kappa"]),
            # files written before the pseudo-measurement existed lack the key
            pseudo_beta_scale=float(d.get("pseudo_measurement", {}).get("beta_std_scale", 1.0)),
            # files written before these options existed: the literal Eq. 6, the raw covariance
            eq6_band=str(d["adaptation"].get("band", "literal")),
            std_scale=float(d.get("beta_std_calibration", {}).get("scale", 1.0)),
            std_floor=float(d.get("beta_std_calibration", {}).get("floor_rad", 0.0)),
        )


def config_dict(config: FilterConfig) -> dict[str, Any]:
    """Flat dict of a config's scalar fields (for logging)."""
    d = asdict(config)
    d.pop("vehicle")
    return d
