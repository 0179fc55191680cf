"""EKF and UKF sideslip estimators on the single-track Dugoff model (paper section 2).

The four estimators are one implementation in four configurations:

    ekf       EKF, measurement set Y1 (ay, yaw rate)
    ekf_tyre  EKF, Y2 (Y1 plus front and rear axle lateral forces), Eq. 6 adaptation
    ukf       UKF (Merwe scaled sigma points), Y1
    ukf_tyre  UKF, Y2, Eq. 6 adaptation

`FilterConfig` holds everything a tuned filter needs and round-trips through JSON
(models/filters/<name>.json). `SideslipFilter.predict` runs a whole manoeuvre; `FilterStep` is
the causal one-sample-at-a-time form of a deployed 100 Hz filter; `candidate_errors` runs many
candidate parameter sets on many manoeuvres at once on all cores (the tuning inner loop).

Each of them optionally fuses a pseudo-measurement of sideslip per sample (beta_pseudo and its
standard deviation, e.g. a network's estimate): the network-informed EKF/UKF. Its noise is
(pseudo_beta_scale * beta_pseudo_std)^2, so the scale is what the tuning adjusts when the
network's own uncertainty is too confident or too timid.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numba as nb
import numpy as np
import pandas as pd

from pipeline.estimators import _kernels as K
from pipeline.estimators.catalogue import NotApplicableError
from pipeline.metrics import NL_AY_THRESHOLD
from pipeline.schema import DT, DataError, axle_lateral_forces, has_tyre_forces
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
        """The packed vector the kernels take (indices T_* in _kernels)."""
        t = np.zeros(K.N_THETA)
        t[K.T_SIGMA_VY] = self.sigma_vy
        t[K.T_SIGMA_R] = self.sigma_r
        t[K.T_SIGMA_AY] = self.sigma_ay
        t[K.T_SIGMA_YAW] = self.sigma_yaw_rate
        t[K.T_SIGMA_FY_FRONT] = self.sigma_fy_front
        t[K.T_SIGMA_FY_REAR] = self.sigma_fy_rear
        t[K.T_ADAPT] = 1.0 if self.adapt else 0.0
        t[K.T_TR] = self.tr
        t[K.T_TR_LOW] = self.tr_low
        t[K.T_R_MAX] = self.r_max
        t[K.T_SLOPE] = self.slope
        t[K.T_P0_VY] = self.p0_vy
        t[K.T_P0_R] = self.p0_r
        t[K.T_UKF_ALPHA] = self.ukf_alpha
        t[K.T_UKF_BETA] = self.ukf_beta
        t[K.T_UKF_KAPPA] = self.ukf_kappa
        t[K.T_PSEUDO_SCALE] = self.pseudo_beta_scale
        t[K.T_BAND_CLIP] = 1.0 if self.eq6_band == "clipped" else 0.0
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


def _inputs(frame: pd.DataFrame, tyre: bool, source: str = "frame"):
    for col in ("vx", "ay", "yaw_rate", "delta"):
        if col not in frame.columns:
            raise DataError(source, col, "missing")
    arrays = [
        np.ascontiguousarray(frame[c].to_numpy(dtype=np.float64))
        for c in ("delta", "vx", "ay", "yaw_rate")
    ]
    if tyre:
        if not has_tyre_forces(frame):
            raise DataError(source, "fy_fl..fy_rr", "tyre forces needed by a *_tyre filter")
        fy_front, fy_rear = axle_lateral_forces(frame)
        arrays += [
            np.ascontiguousarray(fy_front, dtype=np.float64),
            np.ascontiguousarray(fy_rear, dtype=np.float64),
        ]
    else:
        n = len(frame)
        arrays += [np.zeros(n), np.zeros(n)]
    return arrays


def _pseudo_arrays(
    beta_pseudo: Any, beta_pseudo_std: Any, n: int, source: str = "frame"
) -> tuple[np.ndarray, np.ndarray] | None:
    """The pseudo-measurement as two float64 arrays of length n, or None for the plain filter."""
    if beta_pseudo is None and beta_pseudo_std is None:
        return None
    if beta_pseudo is None or beta_pseudo_std is None:
        raise ValueError(f"{source}: beta_pseudo and beta_pseudo_std go together; one is missing")
    out = []
    for name, values in (("beta_pseudo", beta_pseudo), ("beta_pseudo_std", beta_pseudo_std)):
        arr = np.ascontiguousarray(np.asarray(values, dtype=np.float64).reshape(-1))
        if arr.shape[0] != n:
            raise DataError(source, name, f"{arr.shape[0]} samples, the manoeuvre has {n}")
        out.append(arr)
    return out[0], out[1]


# SideslipFilter.predict's innovation columns, in the kernels' D_INNOV order
INNOVATION_COLUMNS = ("innov_ay", "innov_yaw_rate", "innov_fy_front", "innov_fy_rear", "innov_beta")


class SideslipFilter:
    """A configured EKF/UKF: runs whole manoeuvres (`predict`) or steps causally (`stepper`)."""

    def __init__(self, config: FilterConfig, extras: Mapping[str, Any] | None = None) -> None:
        self.config = config
        self.name = config.name
        self.needs_tyre_forces = config.kind.tyre
        self.extras = dict(extras or {})
        self._p = config.vehicle.packed()
        self._theta = config.theta()

    def predict(
        self,
        frame: pd.DataFrame,
        beta_pseudo: np.ndarray | pd.Series | None = None,
        beta_pseudo_std: np.ndarray | pd.Series | None = None,
    ) -> pd.DataFrame:
        """beta_hat, beta_std [rad] and diagnostics, one row per row of `frame`: the estimated
        states and axle forces, the adaptation flags and the innovations (measurement minus the
        prior's prediction; innov_fy_* NaN for Y1). With beta_pseudo and beta_pseudo_std [rad]
        (one per row, NaN where there is none) the filter fuses them as a pseudo-measurement
        after each update; innov_beta is its innovation (NaN where none was fused)."""
        kind = self.config.kind
        n = len(frame)
        delta, vx, ay, yaw_rate, fyf, fyr = _inputs(frame, kind.tyre)
        pseudo = _pseudo_arrays(beta_pseudo, beta_pseudo_std, n)
        beta = np.empty(n)
        diag = np.empty((n, K.N_DIAG))
        if n:
            args = (
                kind.is_ukf,
                kind.nz,
                self._p,
                self._theta,
                self.config.dt,
                delta,
                vx,
                ay,
                yaw_rate,
                fyf,
                fyr,
                beta,
                diag,
            )
            # without pseudo data the arguments are omitted, which compiles the plain filter
            K.run_manoeuvre(*args, *(pseudo or ()))
        out = pd.DataFrame(
            {
                "beta_hat": beta,
                "beta_std": self.config.calibrate_std(diag[:, K.D_BETA_STD]),
                "vy_hat": diag[:, K.D_VY],
                "yaw_rate_hat": diag[:, K.D_YAW_RATE],
                "fy_front_hat": diag[:, K.D_FY_FRONT],
                "fy_rear_hat": diag[:, K.D_FY_REAR],
                "adapt_front": diag[:, K.D_ADAPT_FRONT],
                "adapt_rear": diag[:, K.D_ADAPT_REAR],
                **{col: diag[:, K.D_INNOV + j] for j, col in enumerate(INNOVATION_COLUMNS)},
            },
            index=frame.index,
        )
        return out

    def stepper(self) -> FilterStep:
        return FilterStep(self.config)

    def save(self, path: str | Path) -> None:
        save_filter(self.config, path, self.extras)


class FilterStep:
    """The causal form: one call per 100 Hz sample, as the filter would run in a car."""

    def __init__(self, config: FilterConfig) -> None:
        self.config = config
        kind = config.kind
        self._is_ukf = kind.is_ukf
        self._nz = kind.nz
        self._p = config.vehicle.packed()
        self._theta = config.theta()
        self.reset()

    def reset(self) -> None:
        self.x = np.zeros(2)
        self.P = np.zeros((2, 2))
        self._aux = np.zeros(K.N_AUX)
        self._work = np.zeros((K.WORK_ROWS, K.WORK_COLS))

    @property
    def adapt_flags(self) -> tuple[float, float]:
        return float(self._aux[K.A_FLAG_FRONT]), float(self._aux[K.A_FLAG_REAR])

    @property
    def innovations(self) -> dict[str, float]:
        """The last step's innovations, keyed as predict's columns (all NaN before a step)."""
        if self._aux[K.A_STEP] == 0.0:
            return dict.fromkeys(INNOVATION_COLUMNS, math.nan)
        values = K.innovations(self._is_ukf, self._nz, self._work)
        return {col: float(v) for col, v in zip(INNOVATION_COLUMNS, values, strict=True)}

    def step(
        self,
        delta: float,
        vx: float,
        ay: float,
        yaw_rate: float,
        fy_front: float = 0.0,
        fy_rear: float = 0.0,
        beta_pseudo: float = math.nan,
        beta_pseudo_std: float = math.nan,
    ) -> tuple[float, float]:
        """Feed one sample, optionally with a pseudo-measurement beta_pseudo +- beta_pseudo_std
        [rad] (NaN: none); returns (beta_hat, beta_std) [rad]. Raises on divergence."""
        ok, beta, std = K.causal_step(
            self._is_ukf,
            self._nz,
            self._p,
            self._theta,
            self.config.dt,
            self.x,
            self.P,
            self._aux,
            self._work,
            delta,
            vx,
            ay,
            yaw_rate,
            fy_front,
            fy_rear,
            float(beta_pseudo),
            float(beta_pseudo_std),
        )
        if not ok:
            raise FloatingPointError("filter diverged: covariance not positive definite")
        return beta, float(self.config.calibrate_std(np.float64(std)))


def save_filter(
    config: FilterConfig, path: str | Path, extras: Mapping[str, Any] | None = None
) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    blob = config.to_dict()
    if extras:
        blob["provenance"] = dict(extras)
    path.write_text(json.dumps(blob, indent=2, sort_keys=False, default=float) + "\n")


def load_filter(path: Path) -> SideslipFilter:
    """models/filters/<name>.json -> a ready-to-run filter (the registry's entry point)."""
    blob = json.loads(Path(path).read_text())
    if "not_applicable" in blob:
        raise NotApplicableError(
            f"{path}: '{blob.get('estimator')}' was not tuned: {blob['not_applicable']}"
        )
    return SideslipFilter(FilterConfig.from_dict(blob), blob.get("provenance"))


# ---------------------------------------------------------------- batch evaluation


@dataclass(frozen=True)
class PackedData:
    """Manoeuvres concatenated into contiguous arrays for the compiled batch kernel."""

    ids: tuple[str, ...]
    offsets: np.ndarray
    delta: np.ndarray
    vx: np.ndarray
    ay: np.ndarray
    yaw_rate: np.ndarray
    fy_front: np.ndarray
    fy_rear: np.ndarray
    beta: np.ndarray
    nonlinear: np.ndarray
    has_forces: bool
    # pseudo-measurements of beta and their std per sample (NaN arrays when there are none)
    beta_pseudo: np.ndarray
    beta_pseudo_std: np.ndarray
    has_pseudo: bool

    @property
    def n_samples(self) -> int:
        return int(self.offsets[-1])

    @property
    def lengths(self) -> np.ndarray:
        return np.diff(self.offsets)


def pack(
    frames: Mapping[str, pd.DataFrame] | Sequence[tuple[str, pd.DataFrame]],
    tyre: bool = True,
    max_samples: int | None = None,
    pseudo: Mapping[str, tuple[np.ndarray, np.ndarray]] | None = None,
    ay_threshold: float = NL_AY_THRESHOLD,
) -> PackedData:
    """Concatenate manoeuvres; `tyre` keeps the axle forces when every frame has them.
    Samples with |ay| >= `ay_threshold` [m/s^2] are the non-linear range of the _nl errors
    (params.yaml evaluate.ay_nl; the default is the paper's value).
    `max_samples` keeps only the first samples of each manoeuvre (tuning-time decimation:
    the filter must run at its own sample rate, so data are shortened, never resampled).
    `pseudo` maps every manoeuvre id to its (beta_pseudo, beta_pseudo_std) arrays, one value
    per sample of the frame (NaN where there is none), for the network-informed filters."""
    items = list(frames.items()) if isinstance(frames, Mapping) else list(frames)
    if not items:
        raise ValueError("no manoeuvres to pack")
    with_forces = tyre and all(has_tyre_forces(f) for _, f in items)
    cols: dict[str, list[np.ndarray]] = {
        c: [] for c in ("delta", "vx", "ay", "yaw_rate", "fyf", "fyr", "beta", "bp", "bps")
    }
    lengths = []
    for mid, frame in items:
        if pseudo is None:
            bp = bps = np.full(len(frame), np.nan)
        elif mid not in pseudo:
            raise DataError(mid, "beta_pseudo", "no pseudo-measurement for this manoeuvre")
        else:
            bp, bps = _pseudo_arrays(*pseudo[mid], len(frame), mid)
        if max_samples is not None:
            frame = frame.iloc[:max_samples]
            bp, bps = bp[:max_samples], bps[:max_samples]
        cols["bp"].append(bp)
        cols["bps"].append(bps)
        if "beta" not in frame.columns:
            raise DataError(mid, "beta", "reference sideslip needed to score a filter")
        delta, vx, ay, yaw_rate, fyf, fyr = _inputs(frame, with_forces, mid)
        for key, arr in zip(
            ("delta", "vx", "ay", "yaw_rate", "fyf", "fyr"),
            (delta, vx, ay, yaw_rate, fyf, fyr),
            strict=True,
        ):
            cols[key].append(arr)
        cols["beta"].append(frame["beta"].to_numpy(dtype=np.float64))
        lengths.append(len(frame))
    cat = {k: np.ascontiguousarray(np.concatenate(v)) for k, v in cols.items()}
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
    return PackedData(
        ids=tuple(mid for mid, _ in items),
        offsets=offsets,
        delta=cat["delta"],
        vx=cat["vx"],
        ay=cat["ay"],
        yaw_rate=cat["yaw_rate"],
        fy_front=cat["fyf"],
        fy_rear=cat["fyr"],
        beta=cat["beta"],
        nonlinear=np.abs(cat["ay"]) >= ay_threshold,
        has_forces=with_forces,
        beta_pseudo=cat["bp"],
        beta_pseudo_std=cat["bps"],
        has_pseudo=pseudo is not None,
    )


def candidate_errors(
    name: str, vehicle: Vehicle, thetas: np.ndarray, data: PackedData, dt: float = DT
) -> np.ndarray:
    """Error statistics (n_sets, n_manoeuvres, 6) of each candidate (theta row) on each
    manoeuvre, columns E_* of _kernels (sums of squared beta error, counts, maxima; all and in
    the non-linear range the data were packed with);
    NaN rows where a filter diverged. Runs on all numba threads. Data packed with `pseudo`
    are filtered with the pseudo update, its noise scaled by each theta's T_PSEUDO_SCALE."""
    kind = kind_of(name)
    if kind.tyre and not data.has_forces:
        raise DataError("dataset", "fy_*", f"'{name}' needs tyre forces; the data have none")
    thetas = np.ascontiguousarray(np.atleast_2d(thetas), dtype=np.float64)
    n_sets = thetas.shape[0]
    n_man = len(data.ids)
    task_lengths = np.tile(
        data.lengths, n_sets
    )  # task t: candidate t // n_man, manoeuvre t % n_man
    order = balanced_order(task_lengths, nb.get_num_threads())
    out = np.empty((n_sets, n_man, K.N_ERR))
    # without pseudo data the arguments are omitted, which compiles the plain filter's kernel
    pseudo = (data.beta_pseudo, data.beta_pseudo_std) if data.has_pseudo else ()
    K.batch_errors(
        kind.is_ukf,
        kind.nz,
        vehicle.packed(),
        thetas,
        dt,
        data.offsets,
        order,
        data.delta,
        data.vx,
        data.ay,
        data.yaw_rate,
        data.fy_front,
        data.fy_rear,
        data.beta,
        data.nonlinear,
        out,
        *pseudo,
    )
    return out


def balanced_order(lengths: np.ndarray, n_threads: int) -> np.ndarray:
    """The tasks (their lengths, the work each takes) in an order whose contiguous equal-count
    blocks, one per thread, carry nearly equal work. numba gives each thread one contiguous
    block of a prange's iterations (measured: parallel_chunksize changed nothing), so the
    longest-first order handed one core all the long manoeuvres (two-thread speedup 1.47 on
    bench_filters' problem). Longest first, dealt to the blocks in a snake (0, 1, .., n-1,
    n-1, .., 0, ...), each block then longest first."""
    lengths = np.asarray(lengths)
    n = len(lengths)
    by_length = np.argsort(-lengths, kind="stable")
    n_threads = max(1, min(int(n_threads), n))
    period = np.r_[np.arange(n_threads), np.arange(n_threads)[::-1]]
    block = period[np.arange(n) % (2 * n_threads)]
    return np.concatenate([by_length[block == b] for b in range(n_threads)]).astype(np.int64)


def candidate_kpis(errors: np.ndarray) -> dict[str, np.ndarray]:
    """The tuning's KPIs in degrees per candidate (rows of `errors`): rmse and rmse_nl, the
    means over manoeuvres (rmse_nl over those that reach the non-linear range), as
    pipeline.kpi's "mean" aggregate; pooled_me and pooled_me_nl, the largest absolute error
    over the whole set, as pipeline.kpi's "pooled" aggregate of me and me_nl (not the mean of
    the per-manoeuvre maxima that Tables 1 and 2 call ME). NaN for a candidate that diverged
    on any manoeuvre. Also the consistency statistics anis (NIS, not divided by nz) and anees
    (of beta, the covariance's own std), and rms_innov_<measurement> (signal units; 0 for the
    forces of a Y1 filter)."""
    errors = np.atleast_3d(errors)
    with np.errstate(invalid="ignore", divide="ignore"):
        rmse = np.sqrt(errors[..., K.E_SSE] / errors[..., K.E_N])
        has_nl = errors[..., K.E_N_NL] > 0
        rmse_nl = np.where(has_nl, np.sqrt(errors[..., K.E_SSE_NL] / errors[..., K.E_N_NL]), np.nan)
    diverged = np.isnan(errors[..., K.E_SSE]).any(axis=1)
    deg = 180.0 / math.pi
    out = {
        "rmse": rmse.mean(axis=1) * deg,
        "rmse_nl": np.array(
            [
                np.nanmean(row[m]) if m.any() else np.nan
                for row, m in zip(rmse_nl, has_nl, strict=True)
            ]
        )
        * deg,
        "pooled_me": errors[..., K.E_MAX].max(axis=1) * deg,
        "pooled_me_nl": np.where(
            has_nl.any(axis=1), np.where(has_nl, errors[..., K.E_MAX_NL], 0.0).max(axis=1), np.nan
        )
        * deg,
    }
    with np.errstate(invalid="ignore", divide="ignore"):
        n = errors[..., K.E_N]
        # consistency: each manoeuvre's time-averaged NIS (divide by nz for the normalised
        # one) and NEES of beta, averaged over manoeuvres (a manoeuvre is one run, as
        # pipeline.consistency's ANEES); RMS innovation per measurement, mean over manoeuvres
        out["anis"] = (errors[..., K.E_NIS] / n).mean(axis=1)
        out["anees"] = (errors[..., K.E_NEES] / n).mean(axis=1)
        for j, col in enumerate(INNOVATION_COLUMNS[:4]):
            out[f"rms_{col}"] = np.sqrt(errors[..., K.E_SSI + j] / n).mean(axis=1)
    for key in out:
        out[key] = np.where(diverged, np.nan, out[key])
    return out


# ---------------------------------------------------------------- observation noise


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


def config_dict(config: FilterConfig) -> dict[str, Any]:
    """Flat dict of a config's scalar fields (for logging)."""
    d = asdict(config)
    d.pop("vehicle")
    return d
