"""search@<estimator>: Bayesian hyper-parameter search of one network (ffnn, ffnn_tyre, rnn,
rnn_tyre), trained on the train ids of data/filtered, selected on the val ids; test is never
read. The best network's MC-dropout uncertainty is calibrated on the val ids too. Writes
models/networks/<name>/ (the best network) and reports/search/<name>.json, and logs an MLflow
parent run with one nested run per trial and the best model.

    python -m stages.search ffnn [--params params.yaml]
"""

from __future__ import annotations

import json
import logging
import shutil
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch

from pipeline import tracking
from pipeline.estimators.networks import (
    VARIANTS,
    TrainedNetwork,
    configure_torch,
    default_device,
    load_network,
    n_parameters,
    padded_windows,
    save_spec,
    variant,
)
from pipeline.estimators.uncertainty import calibrate_uncertainty
from pipeline.io.canonical import read_dataset, read_split
from pipeline.schema import tyre_forces_missing
from pipeline.signal import LowPass
from pipeline.tuning.search import SearchBudget, network_kpis, run_search
from stages.common import (
    deep_merge,
    load_params,
    setup_logging,
    study_parser,
    write_not_applicable,
)

# Until params.yaml has a `search:` section these are the defaults; a section there is
# merged over them key by key.
DEFAULTS: dict[str, Any] = {
    "data_dir": "data/filtered",
    "split": "data/split.json",
    "models_dir": "models/networks",
    "reports_dir": "reports/search",
    "studies_dir": "studies/search",
    "storage": None,  # None: a journal file per estimator under studies_dir; or an RDB URL
    "sampler": "tpe",
    "device": "auto",  # auto: CUDA when present, else CPU
    "threads": None,  # None: all cores this process may use
    "profile": "default",
    # MC-dropout passes of the beta_std calibration (docs/networks.md, "Uncertainty"): sized
    # so that evaluate's 23 test manoeuvres with the four networks take <= ~30 s on 2 cores.
    # Not part of the study's identity: it acts on the best network after the search.
    "uncertainty": {"passes_ffnn": 50, "passes_lstm": 20, "stride": 10, "seed": 0},
    "profiles": {
        # <= 12 min for the four searches on a 2-core CPU with the 216-manoeuvre dataset
        # (~540k training samples): random windows per epoch instead of all of them
        "default": {
            "ffnn": {
                "n_trials": 6,
                "max_epochs": 12,
                "epoch_samples": 100000,
                "val_stride": 4,
                "n_startup_trials": 3,
                "pruner_startup_trials": 2,
                "pruner_warmup_epochs": 3,
            },
            "lstm": {
                "n_trials": 4,
                "max_epochs": 6,
                "epoch_samples": 20000,
                "val_stride": 20,
                "n_startup_trials": 2,
                "pruner_startup_trials": 2,
                "pruner_warmup_epochs": 2,
            },
        },
        # the end-to-end smoke test (profiles/tiny.yaml: search.profile: tiny)
        "tiny": {
            "ffnn": {
                "n_trials": 2,
                "max_epochs": 2,
                "epoch_samples": 5000,
                "val_stride": 10,
                "n_startup_trials": 1,
                "pruner_startup_trials": 1,
                "pruner_warmup_epochs": 1,
            },
            "lstm": {
                "n_trials": 1,
                "max_epochs": 1,
                "epoch_samples": 2000,
                "val_stride": 20,
                "n_startup_trials": 1,
                "pruner_startup_trials": 1,
                "pruner_warmup_epochs": 1,
            },
        },
        # the paper's training (every window, every epoch, patience-driven stop) with a real
        # search: hours on a CPU, minutes per trial on a GPU
        "paper": {
            "ffnn": {
                "n_trials": 60,
                "max_epochs": 400,
                "epoch_samples": None,
                "val_stride": 1,
                "n_startup_trials": 10,
                "pruner_startup_trials": 5,
                "pruner_warmup_epochs": 20,
            },
            "lstm": {
                "n_trials": 40,
                "max_epochs": 100,
                "epoch_samples": None,
                "val_stride": 1,
                "n_startup_trials": 10,
                "pruner_startup_trials": 5,
                "pruner_warmup_epochs": 5,
            },
        },
    },
}


def settings(params: dict[str, Any]) -> dict[str, Any]:
    return deep_merge(DEFAULTS, params.get("search"))


def budget_for(name: str, cfg: dict[str, Any]) -> SearchBudget:
    profile = cfg["profile"]
    if profile not in cfg["profiles"]:
        raise ValueError(f"search profile '{profile}' not in {sorted(cfg['profiles'])}")
    return SearchBudget(**cfg["profiles"][profile][variant(name).kind])


class MlflowTracker:
    """One nested MLflow run per trial, with the per-epoch losses as stepped metrics."""

    def __init__(self, name: str) -> None:
        import mlflow

        self.mlflow = mlflow
        self.name = name

    def trial(self, number: int, params: dict[str, Any]):
        return tracking.child_run(f"{self.name}-trial-{number:03d}", params)

    def epoch(self, epoch: int, train_loss: float, val_loss: float) -> None:
        self.mlflow.log_metrics({"train_loss": train_loss, "val_loss": val_loss}, step=epoch)

    def end(self, state: str, value: float | None, attrs: dict[str, Any]) -> None:
        self.mlflow.set_tag("trial_state", state)
        metrics = {k: float(v) for k, v in attrs.items() if isinstance(v, int | float)}
        if value is not None:
            metrics["best_val_loss"] = float(value)
        self.mlflow.log_metrics(metrics)


def _log_best_model(name: str, model_dir: Path, example_frame) -> None:
    """The best network on the parent run: as an MLflow PyTorch model (normalised inputs in,
    standardised beta out, with an input example and signature) and as the pipeline's own
    folder, which applies the low-pass and normalisation itself."""
    import mlflow
    from mlflow.models import infer_signature

    network = load_network(model_dir)
    from pipeline.estimators.networks import frame_inputs, normalise

    x = normalise(frame_inputs(example_frame.iloc[:64], network.spec.inputs), network.spec)
    example = padded_windows(torch.from_numpy(x), network.spec.window).numpy()
    if network.spec.kind == "ffnn":
        example = example[:, 0]
    with torch.no_grad():
        output = network.module(torch.from_numpy(example)).numpy()
    with warnings.catch_warnings():
        # torch.export's notice about nn.LSTM's flat weights; the pickled model is unaffected
        warnings.simplefilter("ignore", UserWarning)
        mlflow.pytorch.log_model(
            network.module,
            name=name,
            input_example=example,
            signature=infer_signature(example, output),
            # pinned rather than inferred: inference re-imports the model in a subprocess
            pip_requirements=[f"torch=={torch.__version__.split('+')[0]}", "numpy"],
        )
    mlflow.log_artifacts(str(model_dir), artifact_path=f"{name}_network")


def _calibrate(
    network: TrainedNetwork,
    frames: list[pd.DataFrame],
    ucfg: dict[str, Any],
    log: logging.Logger,
) -> tuple[TrainedNetwork, float]:
    """The network with its MC-dropout beta_std calibrated on the validation frames, and the
    seconds that took (kept out of the spec, which must repeat bit for bit)."""
    kind = network.spec.kind
    passes = int(ucfg[f"passes_{kind}"])
    log.info("%s: calibrating beta_std, MC dropout with %d passes", network.name, passes)
    start = time.perf_counter()
    network = calibrate_uncertainty(
        network,
        frames,
        prefiltered=True,
        passes=passes,
        seed=int(ucfg["seed"]),
        stride=int(ucfg["stride"]),
        fitted_on="validation",
    )
    return network, time.perf_counter() - start


def main(argv: list[str] | None = None) -> int:
    parser = study_parser(__doc__, VARIANTS, "search")
    args = parser.parse_args(argv)
    name = args.estimator
    log = setup_logging(f"search@{name}")
    params = load_params(args.params)
    cfg = settings(params)
    if args.storage:
        cfg["storage"] = args.storage
    seed = int(params.get("seed", 0))
    lowpass = LowPass(**(params.get("filter") or {}))
    budget = budget_for(name, cfg)
    model_dir = Path(cfg["models_dir"]) / name
    report_path = Path(cfg["reports_dir"]) / f"{name}.json"
    report_path.parent.mkdir(parents=True, exist_ok=True)

    split = read_split(cfg["split"])
    data_dir = Path(cfg["data_dir"])
    train = read_dataset(data_dir, split["train"])
    val = read_dataset(data_dir, split["val"])
    missing = tyre_forces_missing({"train": [m.data for m in train], "val": [m.data for m in val]})
    if variant(name).needs_tyre_forces and missing:
        study = Path(cfg["studies_dir"]) / name
        return write_not_applicable("search", name, missing, model_dir, report_path, study, log)

    threads = configure_torch(cfg["threads"])
    device = default_device() if cfg["device"] == "auto" else torch.device(cfg["device"])
    inputs = [data_dir / f"{m.manoeuvre_id}.parquet" for m in (*train, *val)]
    run_params = {
        "estimator": name,
        "seed": seed,
        "filter": lowpass.to_dict(),
        "budget": vars(budget),
        # not the storage: processes reach one database by different URLs, and a URL may
        # hold a password, which has no place in MLflow
        **{k: v for k, v in cfg.items() if k not in ("profiles", "storage")},
    }
    # the study is identified by what its trials depend on: settings and training data
    # (not the thread count: it changes the last bits only; a study may go on with another)
    ignored = ("threads", "device", "models_dir", "reports_dir", "uncertainty")
    study_params = {k: v for k, v in run_params.items() if k not in ignored}
    fingerprint = tracking.params_digest(
        {"run": study_params, "data": tracking.files_digest(inputs), "device": device.type}
    )
    storage = cfg["storage"] or str(Path(cfg["studies_dir"]) / name / "study.journal")
    log.info(
        "%s: profile %s, %d trials, %d threads on %s, storage %s",
        name,
        cfg["profile"],
        budget.n_trials,
        threads,
        device,
        storage,
    )

    start = time.perf_counter()
    with tracking.stage_run(
        "search", run_params, inputs=[cfg["split"], str(data_dir)], estimator=name
    ):
        import mlflow

        result = run_search(
            name,
            [m.data for m in train],
            [m.data for m in val],
            lowpass,
            budget,
            storage_url=storage,
            trials_dir=Path(cfg["studies_dir"]) / name / "trials",
            fingerprint=fingerprint,
            seed=seed,
            sampler=cfg["sampler"],
            tracker=MlflowTracker(name),
            device=device,
        )
        if args.worker:
            log.info("%s: worker done, the study %s holds its budget", name, result.study_name)
            return 0
        if model_dir.exists():
            shutil.rmtree(model_dir)
        shutil.copytree(result.best_model_dir, model_dir)
        network = load_network(model_dir)
        kpis = network_kpis(network, [m.data for m in val])
        network, calibration_seconds = _calibrate(
            network, [m.data for m in val], cfg["uncertainty"], log
        )
        save_spec(network.spec, model_dir)
        calibration = network.spec.uncertainty
        seconds = time.perf_counter() - start
        states = [t["state"] for t in result.trials]
        mlflow.log_metrics(
            {
                **{f"val_{k}": v for k, v in kpis.items() if np.isfinite(v)},
                "best_val_loss": result.best_value,
                "best_trial": result.best_number,
                "n_complete": states.count("COMPLETE"),
                "n_pruned": states.count("PRUNED"),
                "search_seconds": seconds,
                "uncertainty_scale": calibration["scale"],
                "uncertainty_floor_deg": float(np.degrees(calibration["floor"])),
                "val_coverage": calibration["fit_interval"]["coverage"],
                "val_mean_width_deg": calibration["fit_interval"]["mean_width_deg"],
                "val_anees": calibration["fit_interval"]["anees"],
                "uncertainty_seconds": calibration_seconds,
            }
        )
        mlflow.log_params({f"best.{k}": v for k, v in result.best_params.items()})
        _log_best_model(name, model_dir, val[0].data)

    report = {
        "estimator": name,
        "profile": cfg["profile"],
        "study": result.study_name,
        "storage": "journal" if "://" not in storage else storage.split("://")[0],
        "device": str(device),
        "threads": threads,
        "budget": vars(budget),
        "best": {
            "trial": result.best_number,
            "val_loss": result.best_value,
            "params": result.best_params,
            "n_parameters": n_parameters(network.module),
        },
        "val_kpis_deg": kpis,
        "uncertainty": {**calibration, "seconds": calibration_seconds},
        "n_train_manoeuvres": len(train),
        "n_val_manoeuvres": len(val),
        "resumed_trials": result.resumed_trials,
        "seconds": seconds,
        "trials": result.trials,
    }
    report_path.write_text(json.dumps(report, indent=2, default=float))
    log.info(
        "%s: val 95 %% interval coverage %.3f, mean width %.3f deg (scale %.3f, floor %.3f deg)",
        name,
        calibration["fit_interval"]["coverage"],
        calibration["fit_interval"]["mean_width_deg"],
        calibration["scale"],
        np.degrees(calibration["floor"]),
    )
    log.info(
        "%s: best trial %d (val loss %.4f), val rmse %.3f deg, rmse_nl %.3f deg, %.0f s",
        name,
        result.best_number,
        result.best_value,
        kpis["rmse"],
        kpis["rmse_nl"],
        seconds,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
