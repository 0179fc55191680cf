"""tune@<estimator>: two-stage Bayesian optimisation of one filter (ekf, ekf_tyre, ukf,
ukf_tyre) on the training set, selection on the validation set; the test set is never read.

Observation noise comes from sensor statistics (pipeline.estimators.filters.sensor_noise:
robust std of each signal above 5 Hz on the training set); the process noise (sigma_vy,
sigma_r) and, for the *_tyre filters, the Eq. 6 adaptation (tr, tr_low_ratio, r_max, slope)
are tuned on log-scaled bounds. The study is persisted (studies/tune/<estimator>.log, or the
`storage` URL), so a rerun after kill -9 resumes. Writes models/filters/<estimator>.json and
reports/tuning/<estimator>.json; logs an MLflow parent run with one nested run per evaluation.

    python -m stages.tune ukf_tyre [--params params.yaml]
"""

from __future__ import annotations

import json
import logging
import math
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from pipeline import tracking
from pipeline.estimators.filters import (
    KINDS,
    FilterConfig,
    kind_of,
    pack,
    save_filter,
    sensor_noise,
)
from pipeline.io.canonical import read_frames, read_split
from pipeline.schema import tyre_forces_missing
from pipeline.tuning.objective import FilterObjective, cost_of, search_space
from pipeline.tuning.storage import make_storage
from pipeline.tuning.tsbo import TrialRecord, TSBOSettings, skopt_tsbo, tsbo
from pipeline.vehicle import Vehicle
from stages.common import (
    deep_merge,
    load_params,
    setup_logging,
    study_parser,
    write_not_applicable,
)

# Until params.yaml has a `tune:` section these are the defaults; a section there is merged
# over them key by key. Sized for the 216-manoeuvre set on 2 cores: the four stages together
# within 5 minutes (a filter pass over the ~510k training samples takes 0.1-0.3 s, a GP
# proposal 0.3 s in 2-D and ~1 s in 6-D on a shared 2-core machine).
DEFAULTS: dict[str, Any] = {
    "data_dir": "data/clean",
    "split": "data/split.json",
    "vehicle": "models/vehicle.json",
    "models_dir": "models/filters",
    "reports_dir": "reports/tuning",
    "studies_dir": "studies/tune",
    "storage": None,  # None: a journal file per estimator under studies_dir; or an RDB URL
    "backend": "optuna",  # optuna | skopt
    "sampler": "gp",  # gp | tpe | random (optuna backend)
    "n_stage1": 20,
    "n_stage2": 20,
    "n_stage1_tyre": 24,  # six parameters instead of two; a 6-D GP proposal costs ~1 s
    "n_stage2_tyre": 24,
    "shrink": 0.25,
    "n_startup": 8,
    "n_startup_stage2": 3,
    "cost_nl_weight": 0.5,
    "top_k_validation": 5,
    "max_samples_per_manoeuvre": None,  # decimation: keep only the first n samples of each
    "bounds": {},  # overrides of pipeline.tuning.objective.DEFAULT_BOUNDS
    "noise": {"cutoff_hz": 5.0, "numtaps": 51},
    "initial": {"p0_vy": 0.5, "p0_r": 0.05},
    "ukf": {"alpha": 1.0, "beta": 2.0, "kappa": 1.0},
    "log_trials": True,  # one nested MLflow run per evaluation
    # shared (RDB) storage: a worker silent for grace_period_s is dead and its trial redone
    "heartbeat_interval_s": 5,
    "grace_period_s": 20,
}


def settings(params: dict[str, Any]) -> dict[str, Any]:
    return deep_merge(DEFAULTS, params.get("tune"))


def _log_trials(name: str, trials: list[dict[str, Any]]) -> None:
    """Nested runs after the study, not inside it: the objective loop never waits on the
    tracking database, and one log_batch per trial keeps each to a few transactions."""
    import mlflow
    from mlflow.entities import Metric, Param

    client = mlflow.tracking.MlflowClient()
    parent = mlflow.active_run()
    now = int(time.time() * 1000)
    for t in trials:
        run = client.create_run(
            parent.info.experiment_id,
            tags={
                "mlflow.parentRunId": parent.info.run_id,
                "estimator": name,
                "stage": "tune",
                "trial_state": "COMPLETE" if t["train_cost"] is not None else "FAIL",
            },
            run_name=f"{name}-s{t['stage']}-{t['number']:03d}",
        )
        metrics = [
            Metric(k, float(t[k]), now, 0)
            for k in ("train_cost", "val_cost")
            if t[k] is not None and math.isfinite(t[k])
        ]
        params = [Param(k, repr(float(v))) for k, v in t["params"].items()]
        params.append(Param("stage", str(t["stage"])))
        client.log_batch(run.info.run_id, metrics=metrics, params=params)
        client.set_terminated(run.info.run_id)


def main(argv: list[str] | None = None) -> int:
    parser = study_parser(__doc__, KINDS, "tune")
    args = parser.parse_args(argv)
    name = args.estimator
    log = setup_logging(f"tune@{name}")
    logging.getLogger("optuna").setLevel(logging.WARNING)
    started = time.perf_counter()
    params = load_params(args.params)
    cfg = settings(params)
    if args.storage:
        cfg["storage"] = args.storage
    seed = int(params.get("seed", 0))
    kind = kind_of(name)

    split = read_split(cfg["split"])
    data_dir = Path(cfg["data_dir"])
    train_frames = read_frames(data_dir, split["train"])
    val_frames = read_frames(data_dir, split["val"])
    missing = tyre_forces_missing(
        {"train": [*train_frames.values()], "val": [*val_frames.values()]}
    )
    if kind.tyre and missing:
        return write_not_applicable(
            "tune",
            name,
            missing,
            Path(cfg["models_dir"]) / f"{name}.json",
            Path(cfg["reports_dir"]) / f"{name}.json",
            Path(cfg["studies_dir"]) / f"{name}.log",
            log,
        )
    vehicle_path = Path(cfg["vehicle"])
    if not vehicle_path.exists():
        raise FileNotFoundError(f"{vehicle_path}: no identified tyre (run the identify stage)")
    vehicle_blob = json.loads(vehicle_path.read_text())
    vehicle = Vehicle.from_dict(vehicle_blob["vehicle"])

    noise = sensor_noise(train_frames.values(), **cfg["noise"])
    log.info(
        "observation noise from sensor statistics: %s",
        ", ".join(f"{k} {v:.4g}" for k, v in noise.items()),
    )
    base = FilterConfig(
        name,
        vehicle=vehicle,
        **{k: v for k, v in noise.items() if kind.tyre or not k.startswith("sigma_fy")},
        p0_vy=float(cfg["initial"]["p0_vy"]),
        p0_r=float(cfg["initial"]["p0_r"]),
        ukf_alpha=float(cfg["ukf"]["alpha"]),
        ukf_beta=float(cfg["ukf"]["beta"]),
        ukf_kappa=float(cfg["ukf"]["kappa"]),
    )
    max_n = cfg["max_samples_per_manoeuvre"]
    train = pack(train_frames, tyre=kind.tyre, max_samples=max_n)
    val = pack(val_frames, tyre=kind.tyre, max_samples=max_n)
    space = search_space(base, cfg["bounds"])
    objective = FilterObjective(base, train, w_nl=float(cfg["cost_nl_weight"]))
    n1 = int(cfg["n_stage1_tyre" if kind.tyre else "n_stage1"])
    n2 = int(cfg["n_stage2_tyre" if kind.tyre else "n_stage2"])
    bo = TSBOSettings(
        n_stage1=n1,
        n_stage2=n2,
        shrink=float(cfg["shrink"]),
        n_startup=int(cfg["n_startup"]),
        n_startup_stage2=int(cfg["n_startup_stage2"]),
        sampler=cfg["sampler"],
        seed=seed,
    )
    log.info(
        "%s: %d train manoeuvres (%d samples), %d val; %d + %d evaluations over %s",
        name,
        len(train.ids),
        train.n_samples,
        len(val.ids),
        n1,
        n2,
        list(space),
    )

    inputs = [data_dir / f"{i}.parquet" for i in (*train.ids, *val.ids)]
    run_params = {
        "estimator": name,
        "seed": seed,
        "vehicle": vehicle.to_dict(),
        "noise": noise,
        "space": space,
        "bo": vars(bo),
        # not the storage: workers reach one database by different URLs (and a URL may hold
        # a password, which has no place in MLflow)
        **{k: v for k, v in cfg.items() if k not in ("bounds", "storage")},
    }
    # the study is named by what its evaluations depend on: a change starts a fresh study
    fingerprint = tracking.params_digest(
        {"run": run_params, "data": tracking.files_digest(inputs)}
    )[:12]
    study_name = f"{name}-{fingerprint}"
    progress = tqdm(total=n1 + n2, desc=f"tune@{name}", unit="eval", leave=False)

    def on_trial(rec: TrialRecord) -> None:
        progress.update(1)
        if rec.value is None:
            log.info("stage %d trial %d diverged: %s", rec.stage, rec.number, rec.params)

    t_bo = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # optuna's experimental/greenlet notices, once per ask
        if cfg["backend"] == "skopt":
            result = skopt_tsbo(
                objective,
                space,
                bo,
                Path(cfg["studies_dir"]) / f"{study_name}.skopt.jsonl",
                on_trial,
            )
        elif cfg["backend"] == "optuna":
            storage = make_storage(
                cfg["storage"],
                Path(cfg["studies_dir"]) / f"{name}.log",
                heartbeat_interval=int(cfg["heartbeat_interval_s"]),
                grace_period=int(cfg["grace_period_s"]),
            )
            result = tsbo(objective, space, bo, storage, study_name, on_trial)
        else:
            raise ValueError(f"tune backend '{cfg['backend']}' is not optuna or skopt")
    progress.close()
    bo_s = time.perf_counter() - t_bo
    log.info(
        "%s: %d new evaluations in %.1f s; best train cost %.4f deg",
        name,
        result.n_evaluations,
        bo_s,
        result.best.value,
    )

    if args.worker:
        log.info("%s: worker done, the study %s is complete", name, study_name)
        return 0

    # validation: every evaluated candidate (for the history), selection among the top-k by
    # training cost, so the validation set chooses but does not drive the search
    evaluated = result.evaluated
    val_kpis = FilterObjective(base, val).kpis([t.params for t in evaluated])
    val_cost = cost_of(val_kpis, float(cfg["cost_nl_weight"]))
    top = {id(t) for t in result.top(int(cfg["top_k_validation"]))}
    candidates = [i for i, t in enumerate(evaluated) if id(t) in top and np.isfinite(val_cost[i])]
    if not candidates:
        raise RuntimeError(f"{name}: every top candidate diverged on the validation set")
    chosen = min(candidates, key=lambda i: val_cost[i])
    best = evaluated[chosen]
    best_config = base.with_tuned(best.params)
    val_best = {k: float(v[chosen]) for k, v in val_kpis.items()}
    log.info(
        "%s: selected stage-%d trial %d; validation rmse %.3f, rmse_nl %.3f, me %.3f, "
        "me_nl %.3f deg",
        name,
        best.stage,
        best.number,
        val_best["rmse"],
        val_best["rmse_nl"],
        val_best["me"],
        val_best["me_nl"],
    )

    trials = [
        {
            "stage": t.stage,
            "number": t.number,
            "params": t.params,
            "train_cost": t.value,
            "val_cost": float(val_cost[i]) if np.isfinite(val_cost[i]) else None,
        }
        for i, t in enumerate(evaluated)
    ]
    elapsed = time.perf_counter() - started
    provenance = {
        "study": study_name,
        "backend": cfg["backend"],
        "sampler": cfg["sampler"],
        "tuned": best.params,
        "train_cost": best.value,
        "validation": val_best,
        "noise_method": "1.4826 MAD of signal minus zero-phase 5 Hz FIR, train set",
        "vehicle_source": str(vehicle_path),
        "identification": vehicle_blob.get("identification", {}).get("method"),
    }
    model_path = Path(cfg["models_dir"]) / f"{name}.json"
    save_filter(best_config, model_path, provenance)
    report = {
        "estimator": name,
        "study": study_name,
        "space": space,
        "box_stage2": result.box_stage2,
        "settings": vars(bo),
        "observation_noise": noise,
        "n_evaluations": len(evaluated),
        "n_new_evaluations": result.n_evaluations,
        "bo_s": bo_s,
        "elapsed_s": elapsed,
        "best": {
            "stage": best.stage,
            "number": best.number,
            "params": best.params,
            "train_cost": best.value,
            "val_cost": float(val_cost[chosen]),
        },
        "validation": val_best,
        "trials": trials,
    }
    report_path = Path(cfg["reports_dir"]) / f"{name}.json"
    report_path.parent.mkdir(parents=True, exist_ok=True)
    report_path.write_text(json.dumps(report, indent=2) + "\n")

    with tracking.stage_run(
        "tune", run_params, [data_dir, Path(cfg["split"]), vehicle_path], estimator=name
    ):
        import mlflow

        mlflow.log_params({f"best.{k}": repr(v) for k, v in best.params.items()})
        mlflow.log_metrics(
            {
                **{f"val_{k}": v for k, v in val_best.items() if math.isfinite(v)},
                "train_cost": float(best.value),
                "val_cost": float(val_cost[chosen]),
                "n_evaluations": len(evaluated),
                "tune_s": elapsed,
            }
        )
        mlflow.log_artifact(str(model_path))
        mlflow.log_artifact(str(report_path))
        if cfg["log_trials"]:
            _log_trials(name, trials)
    log.info("%s: done in %.1f s -> %s", name, time.perf_counter() - started, model_path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
