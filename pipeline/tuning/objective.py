"""The filter-tuning cost: a candidate's parameters -> the filter's error on a dataset.

Two costs (params.yaml `tune.cost`):

  beta             mean over manoeuvres of RMSE(beta) + w_nl * mean RMSE_nl(beta), in degrees
                   (the paper's KPIs, Eq. 7; w_nl weights the non-linear region |ay| >= evaluate.ay_nl,
                   where the paper's comparison is decided)
  beta_innovation  the TSBO paper's "average sum of the states' and measurements' estimation
                   error": the average of the beta term above and the RMS innovation of each
                   measurement (ay, yaw rate[, Fy front, Fy rear]), each divided by the standard
                   deviation of its signal over the training set so that the terms are
                   dimensionless and comparable (a normalised RMSE)

plus, with `consistency_weight` > 0, a penalty that is zero while the average NIS (normalised
by nz) and the ANEES of beta lie within their chi-square bounds (a manoeuvre is one run, as the
evaluate stage's ANEES) and grows with the log of how far outside they are. A candidate that
diverges on any manoeuvre costs NaN.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from pipeline.estimators._kernels.layout import N_ERR
from pipeline.estimators.filter_batch import PackedData, candidate_errors, candidate_kpis
from pipeline.estimators.filter_config import ADAPTATION, PROCESS_NOISE, FilterConfig
from pipeline.vehicle import REFERENCE_MASS

# The log-scaled search box is params.yaml tune.box, given for the paper's BMW (REFERENCE_MASS).
# Its bounds in newtons (FORCE_BOUNDS) follow the car: scaled_box multiplies them by
# mass / REFERENCE_MASS, since axle forces and their model mismatch grow with the axle loads;
# r_max's upper bound is then capped from the nominal force noise (search_space).
FORCE_BOUNDS = ("tr", "r_max", "slope")
BOX_KEYS = PROCESS_NOISE + ADAPTATION  # what tune.box must bound

# observation noise is fixed from sensor statistics (the paper's method) unless one of these is
# given bounds in params.yaml tune.bounds: then it is tuned too (sigma_fy: both axles; *_tyre
# filters only). An opt-in for studying the sensor-noise R against the model mismatch.
OPTIONAL_NOISE = ("sigma_ay", "sigma_yaw_rate", "sigma_fy")


def scaled_box(box: Mapping[str, Sequence[float]], mass: float) -> dict[str, tuple[float, float]]:
    """The search `box` (params.yaml tune.box, for REFERENCE_MASS) for a car of `mass` kg: the
    force bounds (FORCE_BOUNDS) times mass / REFERENCE_MASS (the box itself at 1970 kg)."""
    if not (math.isfinite(mass) and mass > 0):
        raise ValueError(f"vehicle mass must be finite and > 0, got {mass}")
    missing = [k for k in BOX_KEYS if k not in box]
    if missing:
        raise ValueError(f"the tuning box (params.yaml tune.box) has no bounds for {missing}")
    ratio = mass / REFERENCE_MASS
    return {
        k: (float(lo) * ratio, float(hi) * ratio) if k in FORCE_BOUNDS else (float(lo), float(hi))
        for k, (lo, hi) in box.items()
    }


def search_space(
    config: FilterConfig,
    box: Mapping[str, Sequence[float]],
    bounds: Mapping[str, Sequence[float]] | None = None,
) -> dict[str, tuple[float, float]]:
    """The tuned parameters of this estimator with their log-scaled bounds: the `box`
    (params.yaml tune.box) scaled to the config's vehicle mass, under the given `bounds`
    (params.yaml tune.bounds: absolute, not scaled). The
    reduction r_max is capped at 95 % of the smaller nominal force sigma (the lower bound of
    sigma_fy when that is tuned), so that Eq. 6 cannot drive a sigma to zero or below on the
    box."""
    user = {k: tuple(map(float, v)) for k, v in (bounds or {}).items()}
    merged = {**scaled_box(box, config.vehicle.mass), **user}
    names = PROCESS_NOISE + (ADAPTATION if config.kind.tyre else ())
    names += tuple(k for k in OPTIONAL_NOISE if k in user and (k != "sigma_fy" or config.kind.tyre))
    # the model tyre's friction, tuned on the limit manoeuvres of the training set (tune.mu_box)
    names += ("mu",) if "mu" in user else ()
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


COSTS = ("beta", "beta_innovation")
MEASUREMENTS = ("ay", "yaw_rate", "fy_front", "fy_rear")
# the two-sided probability of the chi-square bounds of the consistency penalty
CONSISTENCY_CONFIDENCE = 0.95


@dataclass(frozen=True)
class CostSpec:
    """What a candidate's cost is made of (params.yaml tune.cost, tune.consistency_weight);
    `scales` are the normalisers of the beta_innovation cost (signal_scales of the training
    set), `nz` the filter's number of measurements."""

    kind: str = "beta"
    scales: Mapping[str, float] | None = None
    consistency_weight: float = 0.0
    nz: int = 2

    def __post_init__(self) -> None:
        if self.kind not in COSTS:
            raise ValueError(f"cost '{self.kind}' not one of {COSTS}")
        if self.kind == "beta_innovation" and self.scales is None:
            raise ValueError("the beta_innovation cost needs the signal scales")
        if not self.consistency_weight >= 0:
            raise ValueError(f"consistency_weight must be >= 0, got {self.consistency_weight}")


def signal_scales(data: PackedData) -> dict[str, float]:
    """Standard deviation over the packed samples of the reference beta (deg) and of each
    measurement (its units; the forces only with forces): the beta_innovation normalisers."""
    out = {"beta_deg": float(np.degrees(np.std(data.beta)))}
    arrays = {"ay": data.ay, "yaw_rate": data.yaw_rate}
    if data.has_forces:
        arrays |= {"fy_front": data.fy_front, "fy_rear": data.fy_rear}
    out |= {k: float(np.std(v)) for k, v in arrays.items()}
    for k, v in out.items():
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"signal '{k}' has no spread ({v}) to normalise the cost with")
    return out


def _excess(value: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """0 inside [lo, hi], else the log-distance to the nearer bound."""
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.maximum(np.log(value / hi), 0.0) + np.maximum(np.log(lo / value), 0.0)


def consistency_excess(k: Mapping[str, np.ndarray], nz: int, n_manoeuvres: int) -> np.ndarray:
    """The consistency penalty before its weight: how far (log) the normalised ANIS and the
    ANEES of beta lie outside their chi-square bounds over n_manoeuvres runs."""
    from pipeline.metrics import nees_bounds

    # the mean of n runs of a chi-square(nz) / nz lies within chi2(n nz) / (n nz)
    nis_lo, nis_hi = nees_bounds(n_manoeuvres * nz, CONSISTENCY_CONFIDENCE)
    nees_lo, nees_hi = nees_bounds(n_manoeuvres, CONSISTENCY_CONFIDENCE)
    return _excess(k["anis"] / nz, nis_lo, nis_hi) + _excess(k["anees"], nees_lo, nees_hi)


def cost_of(
    k: Mapping[str, np.ndarray],
    w_nl: float,
    spec: CostSpec | None = None,
    n_manoeuvres: int | None = None,
) -> np.ndarray:
    """The cost per candidate from candidate_kpis; without `spec` the beta cost (deg)."""
    rmse_nl = np.nan_to_num(k["rmse_nl"], nan=0.0) if w_nl else 0.0
    # a diverged candidate has rmse NaN and so stays NaN
    beta = k["rmse"] + w_nl * rmse_nl
    if spec is None:
        return beta
    if spec.kind == "beta_innovation":
        scales = spec.scales or {}
        terms = [beta / scales["beta_deg"]]
        terms += [k[f"rms_innov_{m}"] / scales[m] for m in MEASUREMENTS[: spec.nz]]
        cost = sum(terms) / len(terms)
    else:
        cost = beta
    if spec.consistency_weight:
        if n_manoeuvres is None:
            raise ValueError("the consistency penalty needs the number of manoeuvres")
        cost = cost + spec.consistency_weight * consistency_excess(k, spec.nz, n_manoeuvres)
    return cost


@dataclass
class FilterObjective:
    """Callable cost of a parameter dict on `data`; `batch` scores many candidates at once.
    `w_nl` weighs the non-linear RMSE (params.yaml tune.cost_nl_weight); `spec` (None: the
    beta cost) says what else the cost holds."""

    base: FilterConfig
    data: PackedData
    w_nl: float
    spec: CostSpec | None = None
    n_calls: int = 0

    def config(self, params: Mapping[str, float]) -> FilterConfig:
        return self.base.with_tuned(params)

    def kpis(self, params_list: Sequence[Mapping[str, float]]) -> dict[str, np.ndarray]:
        """rmse, rmse_nl, pooled_me, pooled_me_nl (deg) per candidate (filter_batch.candidate_kpis)."""
        configs = [self.config(p) for p in params_list]
        errors = np.empty((len(configs), len(self.data.ids), N_ERR))
        # the batch kernel takes one vehicle: a tuned friction makes one group per vehicle
        for vehicle in dict.fromkeys(c.vehicle for c in configs):
            rows = [i for i, c in enumerate(configs) if c.vehicle == vehicle]
            thetas = np.stack([configs[i].theta() for i in rows])
            errors[rows] = candidate_errors(
                self.base.name, vehicle, thetas, self.data, self.base.dt
            )
        self.n_calls += len(params_list)
        return candidate_kpis(errors)

    def cost(self, kpis: Mapping[str, np.ndarray]) -> np.ndarray:
        return cost_of(kpis, self.w_nl, self.spec, len(self.data.ids))

    def batch(self, params_list: Sequence[Mapping[str, float]]) -> np.ndarray:
        return self.cost(self.kpis(params_list))

    def __call__(self, params: Mapping[str, float]) -> float:
        value = float(self.batch([params])[0])
        return value if math.isfinite(value) else math.nan
