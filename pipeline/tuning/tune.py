"""Tuning one filter (ekf, ekf_tyre, ukf, ukf_tyre): the tune stage's whole recipe.

Observation noise from sensor statistics (pipeline.estimators.filters.sensor_noise: robust std
of each signal above the noise cut-off on the training set); the process noise (sigma_vy,
sigma_r) and, for the *_tyre filters, the Eq. 6 adaptation (tr, tr_low_ratio, r_max, slope)
tuned by two-stage BO on log-scaled bounds against the training cost; then every evaluated
candidate scored on the validation set, and the best of the top-k by training cost chosen
there, so that the validation set chooses but does not drive the search.

`tune_filter` is the entry point; `TuneSettings` is params.yaml's `tune:` section.
"""

from __future__ import annotations

import logging
import math
import time
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from tqdm import tqdm

from pipeline.estimators.calibration import fit_calibration
from pipeline.estimators.filters import (
    EQ6_BANDS,
    FilterConfig,
    PackedData,
    SideslipFilter,
    kind_of,
    pack,
    sensor_noise,
)
from pipeline.settings import SettingsError
from pipeline.tuning.objective import (
    COSTS,
    CostSpec,
    FilterObjective,
    search_space,
    signal_scales,
)
from pipeline.tuning.storage import make_storage, study_name
from pipeline.tuning.trials import TrialTracker
from pipeline.tuning.tsbo import tsbo
from pipeline.tuning.tsbo_skopt import skopt_tsbo
from pipeline.tuning.tsbo_types import (
    BACKENDS,
    OnTrial,
    TrialRecord,
    TSBOResult,
    TSBOSettings,
    TwoStageBO,
)
from pipeline.vehicle import Vehicle

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class NoiseSettings:
    """The low-pass whose residual is sensor noise."""

    cutoff_hz: float
    numtaps: int


@dataclass(frozen=True)
class InitialCovariance:
    p0_vy: float  # m/s
    p0_r: float  # rad/s


@dataclass(frozen=True)
class SigmaPoints:
    """The UKF's Merwe sigma-point parameters."""

    alpha: float
    beta: float
    kappa: float


@dataclass(frozen=True)
class TuneSettings(TwoStageBO):
    """params.yaml `tune:`. n_stage1/n_stage2 are the Y1 filters' budgets, the *_tyre ones the
    Y2 filters' (six tuned parameters instead of two)."""

    storage: str | None  # None: the journal file the caller names; or an RDB URL
    backend: str  # optuna | skopt
    n_stage1_tyre: int
    n_stage2_tyre: int
    top_k_validation: int
    max_samples_per_manoeuvre: int | None  # keep only the first n samples of each manoeuvre
    bounds: Mapping[str, Sequence[float]]  # overrides of objective.DEFAULT_BOUNDS
    noise: NoiseSettings
    initial: InitialCovariance
    ukf: SigmaPoints
    log_trials: bool  # one nested tracking run per evaluation (the stage's business)
    cost: str  # beta | beta_innovation (objective.COSTS)
    consistency_weight: float  # weight of the NIS/NEES chi-square penalty (0: none)
    noise_box: float | None  # None: R from sensor statistics; f: tuned in [s / f, s * f]
    eq6_band: str  # literal | clipped (filters.EQ6_BANDS)
    calibrate_std: bool  # fit beta_std = sqrt(a^2 std_P^2 + b^2) on validation after tuning
    mu_box: float | None  # None: the identified friction; f: tuned in [mu / f, mu * f]
    heartbeat_interval_s: int  # shared (RDB) storage: a worker silent for grace_period_s
    grace_period_s: int  # is dead and its trial redone

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.backend not in BACKENDS:
            raise SettingsError(f"params.yaml: tune.backend '{self.backend}' not one of {BACKENDS}")
        if self.cost not in COSTS:
            raise SettingsError(f"params.yaml: tune.cost '{self.cost}' not one of {COSTS}")
        if self.eq6_band not in EQ6_BANDS:
            raise SettingsError(
                f"params.yaml: tune.eq6_band '{self.eq6_band}' not one of {EQ6_BANDS}"
            )
        if not self.consistency_weight >= 0:
            raise SettingsError("params.yaml: tune.consistency_weight must be >= 0")
        if self.mu_box is not None and not self.mu_box > 1:
            raise SettingsError(f"params.yaml: tune.mu_box {self.mu_box} must be > 1 or null")
        if self.noise_box is not None and not self.noise_box > 1:
            raise SettingsError(f"params.yaml: tune.noise_box {self.noise_box} must be > 1 or null")

    def bo(self, tyre: bool, seed: int) -> TSBOSettings:
        if tyre:
            return self.tsbo(seed, self.n_stage1_tyre, self.n_stage2_tyre)
        return self.tsbo(seed)


@dataclass
class FilterTuning:
    """A tuned filter and how it was found: the study, every evaluation with its training and
    validation cost, the chosen one."""

    name: str
    study: str
    settings: TuneSettings
    bo: TSBOSettings
    noise: dict[str, float]
    space: dict[str, tuple[float, float]]
    base: FilterConfig
    result: TSBOResult
    val_kpis: dict[str, np.ndarray]  # per evaluated candidate, in result.evaluated order
    val_cost: np.ndarray
    chosen: int  # index into result.evaluated
    bo_s: float
    seconds: float
    spec: CostSpec | None = None
    # the beta_std calibration fitted on validation (None: the raw covariance is reported)
    calibration: dict[str, Any] | None = None

    @property
    def best(self) -> TrialRecord:
        return self.result.evaluated[self.chosen]

    @property
    def config(self) -> FilterConfig:
        """The chosen filter, with its beta_std calibration when one was fitted."""
        config = self.base.with_tuned(self.best.params)
        if self.calibration is not None:
            config = config.with_tuned(
                {"std_scale": self.calibration["scale"], "std_floor": self.calibration["floor_rad"]}
            )
        return config

    @property
    def validation(self) -> dict[str, float]:
        return {k: float(v[self.chosen]) for k, v in self.val_kpis.items()}

    def trials(self) -> list[dict[str, Any]]:
        return [
            {
                "stage": t.stage,
                "number": t.number,
                "params": t.params,
                "train_cost": t.value,
                "val_cost": float(self.val_cost[i]) if np.isfinite(self.val_cost[i]) else None,
            }
            for i, t in enumerate(self.result.evaluated)
        ]

    def provenance(self) -> dict[str, Any]:
        """What the saved filter says of its tuning."""
        return {
            "study": self.study,
            "backend": self.settings.backend,
            "sampler": self.settings.sampler,
            "tuned": self.best.params,
            "train_cost": self.best.value,
            "validation": self.validation,
            "noise_method": "1.4826 MAD of signal minus zero-phase "
            f"{self.settings.noise.cutoff_hz:g} Hz FIR, train set"
            + (
                ""
                if self.settings.noise_box is None
                else f", tuned within x/{self.settings.noise_box:g}"
            ),
            "cost": self.settings.cost,
            "consistency_weight": self.settings.consistency_weight,
            "beta_std_calibration": self.calibration,
        }

    def params(self, seed: int) -> dict[str, Any]:
        """What the tuning ran with, beyond its settings: for a tracking server."""
        return {
            "estimator": self.name,
            "seed": seed,
            "vehicle": self.base.vehicle.to_dict(),
            "noise": self.noise,
            "space": self.space,
            "bo": asdict(self.bo),
        }

    def metrics(self) -> dict[str, float]:
        return {
            **{f"val_{k}": v for k, v in self.validation.items() if math.isfinite(v)},
            "train_cost": float(self.best.value),
            "val_cost": float(self.val_cost[self.chosen]),
            "n_evaluations": len(self.result.evaluated),
            "tune_s": self.seconds,
        }

    def report(self) -> dict[str, Any]:
        best = self.best
        return {
            "estimator": self.name,
            "study": self.study,
            "space": self.space,
            "box_stage2": self.result.box_stage2,
            "settings": asdict(self.bo),
            "observation_noise": self.noise,
            "n_evaluations": len(self.result.evaluated),
            "n_new_evaluations": self.result.n_evaluations,
            "bo_s": self.bo_s,
            "elapsed_s": self.seconds,
            "best": {
                "stage": best.stage,
                "number": best.number,
                "params": best.params,
                "train_cost": best.value,
                "val_cost": float(self.val_cost[self.chosen]),
            },
            "validation": self.validation,
            "cost": self.settings.cost,
            "signal_scales": None if self.spec is None else self.spec.scales,
            "beta_std_calibration": self.calibration,
            "trials": self.trials(),
        }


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


def interval_summary(
    beta: Sequence[np.ndarray], beta_hat: Sequence[np.ndarray], beta_std: Sequence[np.ndarray]
) -> dict[str, float]:
    """Coverage of the 95 % interval (pooled over samples) and ANEES (mean over manoeuvres of
    the time-averaged NEES), as the evaluate stage defines them (pipeline.metrics)."""
    from pipeline.metrics import manoeuvre_uncertainty

    sums = [manoeuvre_uncertainty(*a) for a in zip(beta, beta_hat, beta_std, strict=True)]
    n = sum(x["n_std"] for x in sums)
    return {
        "coverage_95": sum(x["n_covered"] for x in sums) / n if n else math.nan,
        "anees": float(np.mean([x["nees_sum"] / x["n_std"] for x in sums if x["n_std"]])),
    }


def calibrate_filter_std(
    config: FilterConfig, frames: Mapping[str, pd.DataFrame]
) -> dict[str, Any]:
    """Fit beta_std = sqrt(scale^2 std_P^2 + floor^2) (pipeline.estimators.calibration, the
    networks' fit) to the chosen filter's residuals on `frames` (validation), with the interval
    statistics there before and after."""
    raw = config.with_tuned({"std_scale": 1.0, "std_floor": 0.0})
    flt = SideslipFilter(raw)
    betas, hats, stds = [], [], []
    for frame in frames.values():
        out = flt.predict(frame)
        betas.append(frame["beta"].to_numpy(float))
        hats.append(out["beta_hat"].to_numpy())
        stds.append(out["beta_std"].to_numpy())
    beta, hat, std = (np.concatenate(a) for a in (betas, hats, stds))
    ok = np.isfinite(beta) & np.isfinite(hat) & np.isfinite(std)
    scale, floor, nll = fit_calibration(beta[ok] - hat[ok], std[ok] ** 2)
    cal = raw.with_tuned({"std_scale": scale, "std_floor": floor})
    after = [cal.calibrate_std(x) for x in stds]
    return {
        "method": "gaussian_nll",
        "scale": scale,
        "floor_rad": floor,
        "fitted_on": "validation",
        "n_manoeuvres": len(frames),
        "n_samples": int(ok.sum()),
        "nll": nll,
        "before": interval_summary(betas, hats, stds),
        "after": interval_summary(betas, hats, after),
    }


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
) -> TuningProblem:
    """Filter `name`'s tuning problem on the `train` and `val` manoeuvres (id -> cleaned frame)
    with the identified `vehicle`, as `settings` (params.yaml tune:) define it."""
    kind = kind_of(name)
    noise = sensor_noise(train.values(), settings.noise.cutoff_hz, settings.noise.numtaps)
    log.info(
        "observation noise from sensor statistics: %s",
        ", ".join(f"{k} {v:.4g}" for k, v in noise.items()),
    )
    base = base_config(name, vehicle, noise, settings)
    max_n = settings.max_samples_per_manoeuvre
    train_data = pack(train, tyre=kind.tyre, max_samples=max_n)
    val_data = pack(val, tyre=kind.tyre, max_samples=max_n)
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
    space = search_space(base, bounds)
    return TuningProblem(
        noise, base, space, spec, float(settings.cost_nl_weight), train_data, val_data
    )


def tune_filter(
    name: str,
    train: Mapping[str, pd.DataFrame],
    val: Mapping[str, pd.DataFrame],
    vehicle: Vehicle,
    settings: TuneSettings,
    seed: int,
    study: str | Path,
    on_trial: OnTrial | None = None,
    worker: bool = False,
    tracker: TrialTracker | None = None,
) -> FilterTuning | None:
    """Tune filter `name` on the `train` manoeuvres (id -> cleaned frame), choose on `val`.

    The study lives in `settings.storage`, or (None) in the journal file `study`; the skopt
    backend logs next to it. The study is named by what its evaluations depend on, so a rerun
    resumes it and other settings or data start a fresh one. A `worker` evaluates until the
    study holds its budget and returns None (the run that writes the outputs chooses).
    `tracker` sees every evaluation this process runs, while it runs."""
    start = time.perf_counter()
    kind = kind_of(name)
    problem = tuning_problem(name, train, val, vehicle, settings)
    noise, base, space, spec = problem.noise, problem.base, problem.space, problem.spec
    train_data, val_data, w_nl = problem.train, problem.val, problem.w_nl
    objective = problem.objective()
    bo = settings.bo(kind.tyre, seed)
    log.info(
        "%s: %d train manoeuvres (%d samples), %d val; %d + %d evaluations over %s",
        name,
        len(train_data.ids),
        train_data.n_samples,
        len(val_data.ids),
        bo.n_stage1,
        bo.n_stage2,
        list(space),
    )
    identity = {
        "base": base.to_dict(),
        "space": space,
        "bo": asdict(bo),
        "cost_nl_weight": w_nl,
        "cost": settings.cost,
        "consistency_weight": float(settings.consistency_weight),
        "backend": settings.backend,
        "train": train_data,
    }
    name_of_study = study_name(name, identity)
    progress = tqdm(
        total=bo.n_stage1 + bo.n_stage2, desc=f"tune@{name}", unit="eval", leave=False, disable=None
    )

    def each(rec: TrialRecord) -> None:
        progress.update(1)
        if rec.value is None:
            log.info("stage %d trial %d diverged: %s", rec.stage, rec.number, rec.params)
        if on_trial is not None:
            on_trial(rec)

    t_bo = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # optuna's experimental/greenlet notices, once per ask
        if settings.backend == "skopt":
            log_path = Path(study).with_name(f"{name_of_study}.skopt.jsonl")
            result = skopt_tsbo(
                objective, space, bo, log_path, each, tracker=tracker, study_name=name_of_study
            )
        else:
            storage = make_storage(
                settings.storage,
                study,
                heartbeat_interval=int(settings.heartbeat_interval_s),
                grace_period=int(settings.grace_period_s),
            )
            result = tsbo(objective, space, bo, storage, name_of_study, each, tracker=tracker)
    progress.close()
    bo_s = time.perf_counter() - t_bo
    log.info(
        "%s: %d new evaluations in %.1f s; best train cost %.4f",
        name,
        result.n_evaluations,
        bo_s,
        result.best.value,
    )
    if worker:
        log.info("%s: worker done, the study %s is complete", name, name_of_study)
        return None

    # every evaluated candidate on validation (for the history); the choice among the top-k
    evaluated = result.evaluated
    val_objective = problem.val_objective()
    val_kpis = val_objective.kpis([t.params for t in evaluated])
    val_cost = val_objective.cost(val_kpis)
    top = {id(t) for t in result.top(int(settings.top_k_validation))}
    candidates = [i for i, t in enumerate(evaluated) if id(t) in top and np.isfinite(val_cost[i])]
    if not candidates:
        raise RuntimeError(f"{name}: every top candidate diverged on the validation set")
    chosen = min(candidates, key=lambda i: val_cost[i])
    tuning = FilterTuning(
        name,
        name_of_study,
        settings,
        bo,
        noise,
        space,
        base,
        result,
        val_kpis,
        val_cost,
        chosen,
        bo_s,
        time.perf_counter() - start,
        spec,
    )
    if settings.calibrate_std:
        tuning.calibration = calibrate_filter_std(tuning.config, val)
        c = tuning.calibration
        log.info(
            "%s: beta_std calibrated on validation: scale %.4g, floor %.4g deg; coverage "
            "%.3f -> %.3f, ANEES %.4g -> %.4g",
            name,
            c["scale"],
            math.degrees(c["floor_rad"]),
            c["before"]["coverage_95"],
            c["after"]["coverage_95"],
            c["before"]["anees"],
            c["after"]["anees"],
        )
        tuning.seconds = time.perf_counter() - start
    v = tuning.validation
    log.info(
        "%s: selected stage-%d trial %d; validation rmse %.3f, rmse_nl %.3f, pooled me %.3f, "
        "pooled me_nl %.3f deg",
        name,
        tuning.best.stage,
        tuning.best.number,
        v["rmse"],
        v["rmse_nl"],
        v["pooled_me"],
        v["pooled_me_nl"],
    )
    return tuning
