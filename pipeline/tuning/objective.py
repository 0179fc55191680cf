"""The filter-tuning cost: a candidate's parameters -> the filter's beta error on a dataset.

cost = mean over manoeuvres of RMSE(beta) + w_nl * mean over manoeuvres of RMSE_nl(beta),
in degrees (the paper's KPIs, Eq. 7; w_nl weights the non-linear region |ay| >= 4 m/s^2, where
the paper's comparison is decided). A candidate that diverges on any manoeuvre costs NaN.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from pipeline.estimators.filters import (
    ADAPTATION,
    PROCESS_NOISE,
    FilterConfig,
    PackedData,
    candidate_errors,
    candidate_kpis,
)
from pipeline.vehicle import REFERENCE_MASS

# default log-scaled search bounds, for the paper's BMW (REFERENCE_MASS); r_max's upper bound
# is set from the nominal force noise. The bounds in newtons (FORCE_BOUNDS) follow the car:
# search_space scales them by mass / REFERENCE_MASS, since axle forces and their model mismatch
# grow with the axle loads.
# Measured on the 216-manoeuvre set (docs/filters.md, "What the tuning finds"): the training
# cost has an interior minimum in sigma_r near 3e-4 rad/s per step and falls monotonically to a
# plateau as sigma_vy -> 0 (flat below ~1e-5 m/s per step); the former lower bound 1e-4 sat on
# the slope of that plateau. Upper ends above ~1e-2 only give diverging or 3-5x worse filters.
DEFAULT_BOUNDS: dict[str, tuple[float, float]] = {
    "sigma_vy": (1e-7, 0.1),  # m/s per 0.01 s step
    "sigma_r": (1e-6, 0.1),  # rad/s per step
    "tr": (50.0, 5000.0),  # N
    "tr_low_ratio": (0.05, 1.0),  # tr_low / tr
    "r_max": (1.0, 1000.0),  # N, capped below the nominal sigma (see search_space)
    "slope": (20.0, 5000.0),  # N
}
FORCE_BOUNDS = ("tr", "r_max", "slope")  # in N: scaled with the vehicle's mass

# observation noise is fixed from sensor statistics (the paper's method) unless one of these is
# given bounds in params.yaml tune.bounds: then it is tuned too (sigma_fy: both axles; *_tyre
# filters only). An opt-in for studying the sensor-noise R against the model mismatch.
OPTIONAL_NOISE = ("sigma_ay", "sigma_yaw_rate", "sigma_fy")


def default_bounds(mass: float = REFERENCE_MASS) -> dict[str, tuple[float, float]]:
    """DEFAULT_BOUNDS for a car of `mass` kg: the force bounds (FORCE_BOUNDS) times
    mass / REFERENCE_MASS (exactly DEFAULT_BOUNDS for the paper's 1970 kg)."""
    if not (math.isfinite(mass) and mass > 0):
        raise ValueError(f"vehicle mass must be finite and > 0, got {mass}")
    ratio = mass / REFERENCE_MASS
    return {
        k: (lo * ratio, hi * ratio) if k in FORCE_BOUNDS else (lo, hi)
        for k, (lo, hi) in DEFAULT_BOUNDS.items()
    }


def search_space(
    config: FilterConfig, bounds: Mapping[str, Sequence[float]] | None = None
) -> dict[str, tuple[float, float]]:
    """The tuned parameters of this estimator with their log-scaled bounds: `default_bounds`
    for the config's vehicle mass, under the given `bounds` (absolute, not scaled). The
    reduction r_max is capped at 95 % of the smaller nominal force sigma (the lower bound of
    sigma_fy when that is tuned), so that Eq. 6 cannot drive a sigma to zero or below on the
    box."""
    user = {k: tuple(map(float, v)) for k, v in (bounds or {}).items()}
    merged = {**default_bounds(config.vehicle.mass), **user}
    names = PROCESS_NOISE + (ADAPTATION if config.kind.tyre else ())
    names += tuple(k for k in OPTIONAL_NOISE if k in user and (k != "sigma_fy" or config.kind.tyre))
    space = {k: merged[k] for k in names}
    if "r_max" in space:
        nominal = min(config.sigma_fy_front, config.sigma_fy_rear)
        if "sigma_fy" in space:
            nominal = space["sigma_fy"][0]
        cap = 0.95 * nominal
        lo, hi = space["r_max"]
        hi = min(hi, cap)
        space["r_max"] = (min(lo, 0.5 * hi), hi)
    for k, (lo, hi) in space.items():
        if not 0 < lo < hi:
            raise ValueError(f"bounds of '{k}' must satisfy 0 < low < high, got {lo}, {hi}")
    return space


def cost_of(k: Mapping[str, np.ndarray], w_nl: float) -> np.ndarray:
    rmse_nl = np.nan_to_num(k["rmse_nl"], nan=0.0) if w_nl else 0.0
    # a diverged candidate has rmse NaN and so stays NaN
    return k["rmse"] + w_nl * rmse_nl


@dataclass
class FilterObjective:
    """Callable cost of a parameter dict on `data`; `batch` scores many candidates at once.
    `w_nl` weighs the non-linear RMSE (params.yaml tune.cost_nl_weight)."""

    base: FilterConfig
    data: PackedData
    w_nl: float
    n_calls: int = 0

    def config(self, params: Mapping[str, float]) -> FilterConfig:
        return self.base.with_tuned(params)

    def kpis(self, params_list: Sequence[Mapping[str, float]]) -> dict[str, np.ndarray]:
        """rmse, rmse_nl, pooled_me, pooled_me_nl (deg) per candidate (filters.candidate_kpis)."""
        thetas = np.stack([self.config(p).theta() for p in params_list])
        errors = candidate_errors(
            self.base.name, self.base.vehicle, thetas, self.data, self.base.dt
        )
        self.n_calls += len(params_list)
        return candidate_kpis(errors)

    def batch(self, params_list: Sequence[Mapping[str, float]]) -> np.ndarray:
        return cost_of(self.kpis(params_list), self.w_nl)

    def __call__(self, params: Mapping[str, float]) -> float:
        value = float(self.batch([params])[0])
        return value if math.isfinite(value) else math.nan
