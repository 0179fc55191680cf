"""Tuning one filter (ekf, ekf_tyre, ukf, ukf_tyre): the tune stage's whole recipe.

Observation noise from sensor statistics (pipeline.tuning.tune_problem.sensor_noise: robust std
of each signal above the noise cut-off on the training set); the process noise (sigma_vy,
sigma_r) and, for the *_tyre filters, the Eq. 6 adaptation (tr, tr_low_ratio, r_max, slope)
tuned by two-stage BO on log-scaled bounds against the training cost; then every evaluated
candidate scored on the validation set, and the best of the top-k by training cost chosen
there, so that the validation set chooses but does not drive the search.

`tune_filter` is the entry point; `TuneSettings` (tune_settings) is params.yaml's `tune:`
section. The recipe's parts: the problem it searches (tune_problem), the beta_std calibration
on validation (tune_calibration) and the record of the result (tune_result.FilterTuning).
"""

from __future__ import annotations

import logging
import math
import time
import warnings
from collections.abc import Mapping
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm import tqdm

from pipeline.estimators.filter_config import kind_of
from pipeline.tuning.storage import make_storage, study_name
from pipeline.tuning.trials import TrialTracker
from pipeline.tuning.tsbo import tsbo
from pipeline.tuning.tsbo_skopt import skopt_tsbo
from pipeline.tuning.tsbo_types import OnTrial, TrialRecord
from pipeline.tuning.tune_calibration import calibrate_filter_std
from pipeline.tuning.tune_problem import tuning_problem
from pipeline.tuning.tune_result import FilterTuning
from pipeline.tuning.tune_settings import TuneSettings
from pipeline.vehicle import Vehicle

log = logging.getLogger(__name__)


def tune_filter(
    name: str,
    train: Mapping[str, pd.DataFrame],
    val: Mapping[str, pd.DataFrame],
    vehicle: Vehicle,
    settings: TuneSettings,
    seed: int,
    study: str | Path,
    ay_nl: float,
    on_trial: OnTrial | None = None,
    worker: bool = False,
    tracker: TrialTracker | None = None,
) -> FilterTuning | None:
    """Tune filter `name` on the `train` manoeuvres (id -> cleaned frame), choose on `val`.

    The study lives in `settings.storage`, or (None) in the journal file `study`; the skopt
    backend logs next to it. The study is named by what its evaluations depend on, so a rerun
    resumes it and other settings or data start a fresh one. The cost's _nl errors are over
    |ay| >= `ay_nl` [m/s^2] (params.yaml evaluate.ay_nl, as evaluate scores them). A `worker` evaluates until the
    study holds its budget and returns None (the run that writes the outputs chooses).
    `tracker` sees every evaluation this process runs, while it runs."""
    start = time.perf_counter()
    kind = kind_of(name)
    problem = tuning_problem(name, train, val, vehicle, settings, ay_nl)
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
