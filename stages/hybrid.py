"""hybrid@<name>: the hybrid estimators (hybrid: IMU only, hybrid_tyre: with tyre forces).

Builds both candidates of pipeline.estimators.hybrids from what the earlier stages trained on
the train ids, and chooses between them on the val ids; the test set is never read.

- ukf_informed_network: the tuned UKF (models/filters/ukf[_tyre].json, tuned on train) runs
  causally over every train and val manoeuvre of data/clean; its beta, std and innovations,
  low-passed like the other inputs, join the data/filtered channels; a Bayesian search of the
  network (the search stage's machinery and budget profile) trains on train, selects on val;
  the best network's MC dropout is calibrated on val.
- network_informed_ukf: the better (on val) of the searched networks of the same measurement
  set gives the pseudo-measurement; the fused UKF's sigma_vy, sigma_r and the pseudo-noise
  scale are tuned by two-stage BO on val (the network's errors on train are in-sample and far
  too small to weigh it by); its covariance std is then recalibrated on val.

Writes models/hybrids/<name>/ and reports/hybrid/<name>.json; logs an MLflow parent run with
one nested run per search trial.

    python -m stages.hybrid hybrid [--params params.yaml] [--storage URL] [--worker]
"""

from __future__ import annotations

import json
import math
import shutil
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pipeline import kpi, tracking
from pipeline.estimators.filters import SideslipFilter, load_filter, pack
from pipeline.estimators.hybrids import (
    COMBINATIONS,
    NetworkInformedFilter,
    UKFInformedNetwork,
    hybrid_variant,
    save_hybrid,
    selection_score,
    with_ukf_features,
)
from pipeline.estimators.networks import (
    configure_torch,
    default_device,
    load_network,
    n_parameters,
)
from pipeline.estimators.uncertainty import calibrate_uncertainty
from pipeline.evaluate import evaluate
from pipeline.io.canonical import read_dataset, read_split
from pipeline.schema import tyre_forces_missing
from pipeline.signal import LowPass
from pipeline.tuning.objective import FilterObjective
from pipeline.tuning.search import run_search
from pipeline.tuning.storage import make_storage
from pipeline.tuning.tsbo import TSBOSettings, tsbo
from stages import search as search_stage
from stages.common import (
    deep_merge,
    load_params,
    setup_logging,
    study_parser,
    write_json,
    write_not_applicable,
)

DEFAULTS: dict[str, Any] = {
    "clean_dir": "data/clean",
    "filtered_dir": "data/filtered",
    "split": "data/split.json",
    "filters_dir": "models/filters",
    "networks_dir": "models/networks",
    "search_reports_dir": "reports/search",
    "models_dir": "models/hybrids",
    "reports_dir": "reports/hybrid",
    "studies_dir": "studies/hybrid",
    "storage": None,  # the UKF-informed network's search study: None = a journal file
    # the fused UKF's two-stage BO on the validation set
    "fusion": {
        "n_stage1": 14,
        "n_stage2": 10,
        "n_startup": 6,
        "n_startup_stage2": 3,
        "shrink": 0.25,
        "sampler": "gp",
        "cost_nl_weight": 0.5,
        "bounds": {
            "sigma_vy": [1.0e-7, 0.1],
            "sigma_r": [1.0e-6, 0.1],
            "pseudo_beta_scale": [0.01, 10.0],
        },
    },
}


def settings(params: dict[str, Any]) -> dict[str, Any]:
    return deep_merge(DEFAULTS, params.get("hybrid"))


def val_scores(estimator, manoeuvres, confidence: float = 0.95) -> dict[str, float]:
    """The four KPIs (mean over manoeuvres, deg) and the pooled 95 % interval coverage and
    width of an estimator run end to end on cleaned manoeuvres, as evaluate runs it."""
    table = evaluate(
        {estimator.name: estimator}, manoeuvres, progress=False, interval_confidence=confidence
    ).per_manoeuvre
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # no non-linear samples: NaN
        scores = {k: float(np.nanmean(table[k])) for k in kpi.KPIS}
    n = table["n_std"].sum()
    scores["coverage"] = float(table["n_covered"].sum() / n) if n else math.nan
    scores["mean_width_deg"] = float(table["width_sum"].sum() / n) if n else math.nan
    return scores


def pick_network(combo, cfg: dict[str, Any], log) -> str:
    """The searched network of this measurement set with the better validation score."""
    scored = {}
    for name in combo.networks:
        report = Path(cfg["search_reports_dir"]) / f"{name}.json"
        if not report.exists():
            continue
        blob = json.loads(report.read_text())
        if "val_kpis_deg" in blob:
            scored[name] = selection_score(blob["val_kpis_deg"], kpi.KPIS)
    if not scored:
        raise FileNotFoundError(
            f"no searched network among {combo.networks} in {cfg['search_reports_dir']}"
        )
    best = min(scored, key=scored.get)
    log.info("pseudo-measurement network: %s (val scores %s)", best, scored)
    return best


def main(argv: list[str] | None = None) -> int:
    parser = study_parser(__doc__, COMBINATIONS, "hybrid")
    args = parser.parse_args(argv)
    name = args.estimator
    combo = hybrid_variant(name)
    log = setup_logging(f"hybrid@{name}")
    params = load_params(args.params)
    cfg = settings(params)
    search_cfg = search_stage.settings(params)
    if args.storage:
        cfg["storage"] = args.storage
    seed = int(params.get("seed", 0))
    lowpass = LowPass(**(params.get("filter") or {}))
    budget = search_stage.budget_for(name, search_cfg)
    unc_cfg = search_cfg["uncertainty"]
    model_dir = Path(cfg["models_dir"]) / name
    report_path = Path(cfg["reports_dir"]) / f"{name}.json"
    report_path.parent.mkdir(parents=True, exist_ok=True)

    split = read_split(cfg["split"])
    clean_dir, filtered_dir = Path(cfg["clean_dir"]), Path(cfg["filtered_dir"])
    clean_train = read_dataset(clean_dir, split["train"])
    clean_val = read_dataset(clean_dir, split["val"])
    missing = tyre_forces_missing(
        {"train": [m.data for m in clean_train], "val": [m.data for m in clean_val]}
    )
    if combo.tyre and missing:
        study = Path(cfg["studies_dir"]) / name
        return write_not_applicable("hybrid", name, missing, model_dir, report_path, study, log)
    filter_path = Path(cfg["filters_dir"]) / f"{combo.filter_name}.json"
    ukf = load_filter(filter_path)
    filtered_train = read_dataset(filtered_dir, split["train"])
    filtered_val = read_dataset(filtered_dir, split["val"])

    threads = configure_torch(search_cfg["threads"])
    device = (
        default_device() if search_cfg["device"] == "auto" else torch.device(search_cfg["device"])
    )
    start = time.perf_counter()

    def informed(filtered, clean):
        return [
            with_ukf_features(f.data, ukf, lowpass, clean=c.data, source=c.manoeuvre_id)
            for f, c in zip(filtered, clean, strict=True)
        ]

    merged_train = informed(filtered_train, clean_train)
    merged_val = informed(filtered_val, clean_val)
    log.info(
        "%s: UKF features of %s on %d + %d manoeuvres in %.1f s",
        name,
        combo.filter_name,
        len(merged_train),
        len(merged_val),
        time.perf_counter() - start,
    )

    inputs = [clean_dir / f"{i}.parquet" for i in (*split["train"], *split["val"])]
    inputs += [filtered_dir / f"{i}.parquet" for i in (*split["train"], *split["val"])]
    inputs.append(filter_path)
    run_params = {
        "estimator": name,
        "seed": seed,
        "filter": lowpass.to_dict(),
        "ukf": combo.filter_name,
        "budget": vars(budget),
        "sampler": search_cfg["sampler"],
        "profile": search_cfg["profile"],
        **{k: v for k, v in cfg.items() if k != "storage"},
    }
    # the network study depends on its data and search settings, not on the fused filter's
    study_params = {k: v for k, v in run_params.items() if k != "fusion"}
    fingerprint = tracking.params_digest(
        {"run": study_params, "data": tracking.files_digest(inputs), "device": device.type}
    )
    storage = cfg["storage"] or str(Path(cfg["studies_dir"]) / name / "study.journal")

    with tracking.stage_run(
        "hybrid", run_params, inputs=[cfg["split"], str(clean_dir)], estimator=name
    ):
        import mlflow

        # ---- candidate 1: the UKF-informed network
        result = run_search(
            name,
            merged_train,
            merged_val,
            lowpass,
            budget,
            storage_url=storage,
            trials_dir=Path(cfg["studies_dir"]) / name / "trials",
            fingerprint=fingerprint,
            seed=seed,
            sampler=search_cfg["sampler"],
            tracker=search_stage.MlflowTracker(name),
            device=device,
        )
        if args.worker:
            log.info("%s: worker done, the study %s holds its budget", name, result.study_name)
            return 0
        network = calibrate_uncertainty(
            load_network(result.best_model_dir),
            merged_val,
            prefiltered=True,
            passes=int(unc_cfg["passes_ffnn"]),
            seed=int(unc_cfg["seed"]),
            stride=int(unc_cfg["stride"]),
        )
        ukf_informed = UKFInformedNetwork(name, ukf, network)

        # ---- candidate 2: the network-informed UKF, its noise tuned on val
        net_name = pick_network(combo, cfg, log)
        pseudo_net = load_network(Path(cfg["networks_dir"]) / net_name)
        untuned = NetworkInformedFilter(name, ukf, pseudo_net)
        pseudo = {}
        for m in clean_val:
            out = untuned.pseudo_measurement(m.data, m.manoeuvre_id)
            pseudo[m.manoeuvre_id] = (out["beta_hat"].to_numpy(), out["beta_std"].to_numpy())
        val_data = pack(
            [(m.manoeuvre_id, m.data) for m in clean_val], tyre=combo.tyre, pseudo=pseudo
        )
        fusion = cfg["fusion"]
        objective = FilterObjective(ukf.config, val_data, w_nl=float(fusion["cost_nl_weight"]))
        space = {k: (float(lo), float(hi)) for k, (lo, hi) in fusion["bounds"].items()}
        bo = TSBOSettings(
            n_stage1=int(fusion["n_stage1"]),
            n_stage2=int(fusion["n_stage2"]),
            shrink=float(fusion["shrink"]),
            n_startup=int(fusion["n_startup"]),
            n_startup_stage2=int(fusion["n_startup_stage2"]),
            sampler=fusion["sampler"],
            seed=seed,
        )
        fusion_fp = tracking.params_digest(
            {
                "fusion": fusion,
                "network": net_name,
                "ukf": ukf.config.to_dict(),
                "data": tracking.files_digest([*inputs, Path(cfg["networks_dir"]) / net_name]),
            }
        )[:12]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # optuna's experimental notices, once per ask
            tuned = tsbo(
                objective,
                space,
                bo,
                make_storage(None, Path(cfg["studies_dir"]) / name / "fusion.log"),
                f"{name}-fusion-{fusion_fp}",
            )
        fused_config = ukf.config.with_tuned(tuned.best.params)
        fused = NetworkInformedFilter(
            name,
            SideslipFilter(fused_config, {"pseudo_network": net_name, "tuned_on": "val"}),
            pseudo_net,
        )
        # its covariance std, recalibrated on val (hybrids.NetworkInformedFilter says why)
        raw = [fused.fused(m.data, m.manoeuvre_id) for m in clean_val]
        residual = np.concatenate(
            [
                o["beta_hat"].to_numpy() - m.data["beta"].to_numpy()
                for o, m in zip(raw, clean_val, strict=True)
            ]
        )
        fused = fused.with_std_calibration(
            residual, np.concatenate([o["filter_beta_std"].to_numpy() for o in raw])
        )

        # ---- choose on the validation set, end to end as evaluate will run them
        candidates = {"ukf_informed_network": ukf_informed, "network_informed_ukf": fused}
        scores = {c: val_scores(e, clean_val) for c, e in candidates.items()}
        ranking = {c: selection_score(s, kpi.KPIS) for c, s in scores.items()}
        choice = min(ranking, key=ranking.get)
        seconds = time.perf_counter() - start
        selection = {
            "selected_by": "geometric mean of the four validation KPIs",
            "val_scores": scores,
            "val_selection_score": ranking,
            "pseudo_network": net_name,
            "ukf": combo.filter_name,
        }
        if model_dir.exists():
            shutil.rmtree(model_dir)
        save_hybrid(name, candidates, choice, model_dir, selection)
        mlflow.set_tag("hybrid_choice", choice)
        mlflow.log_metrics(
            {f"val_{c}_{k}": v for c, s in scores.items() for k, v in s.items() if math.isfinite(v)}
            | {"best_val_loss": result.best_value, "hybrid_seconds": seconds}
        )
        mlflow.log_params({f"fusion.{k}": v for k, v in tuned.best.params.items()})
        mlflow.log_artifacts(str(model_dir), artifact_path=f"{name}_hybrid")

    report = {
        "estimator": name,
        "choice": choice,
        **selection,
        "ukf_informed_network": {
            "study": result.study_name,
            "best_trial": result.best_number,
            "best_val_loss": result.best_value,
            "params": result.best_params,
            "n_parameters": n_parameters(network.module),
            "uncertainty": network.spec.uncertainty,
            "trials": result.trials,
        },
        "network_informed_ukf": {
            "network": net_name,
            "tuned": tuned.best.params,
            "best_val_cost": tuned.best.value,
            "n_evaluations": len(tuned.evaluated),
            "box_stage2": tuned.box_stage2,
            "std_calibration": fused.std_calibration,
        },
        "device": str(device),
        "threads": threads,
        "seconds": seconds,
    }
    write_json(report_path, report)
    log.info(
        "%s: chose %s; val rmse %s, %.0f s",
        name,
        choice,
        {c: round(s["rmse"], 4) for c, s in scores.items()},
        seconds,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
