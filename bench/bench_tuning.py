"""Tuning benchmark: TSBO against single-stage BO, random search and skopt's gp_minimize at
equal numbers of filter evaluations, over several seeds (5), on the real training data.

Problem: one estimator (`ukf` by default: the UKF process noise, what TSBO was made for; pass
estimator="ukf_tyre" for the six-parameter problem, ~3x slower in GP proposals), built by the
tune stage's own `pipeline.tuning.tune_problem.tuning_problem` from params.yaml `tune:`: observation
noise from sensor statistics, the stage's bounds with its friction box (`mu_box`) and noise
box, its cost (`cost`, `consistency_weight`), on the whole training split (`max_samples`
caps each manoeuvre, None: as the stage). The incumbent (best training cost so far) is scored
on the validation split with the same cost after every evaluation. Without data/clean (a
fresh checkout) it falls back to synthetic manoeuvres from a car whose tyre differs from the
filter's.

Figures, medians over seeds: `<method>_final_train_cost_deg` and `<method>_final_val_cost_deg`
(the incumbent after all evaluations), `<method>_evals_to_1pct` (evaluations until the
incumbent's training cost is within 1 % of the best any run found), `tsbo_vs_<method>_cost_ratio`
(validation, < 1: TSBO better) and `tsbo_vs_<method>_train_cost_ratio`; per-seed finals in
`tuning_bench_per_seed`; `<method>_s`, the wall seconds of a method's run, is the median over
the seeds with their min and max (the costs are results, recorded once). Curves:
reports/tuning_benchmark.png and an MLflow run `bench_tuning`.
"""

from __future__ import annotations

import json
import math
import statistics
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import yaml

from bench.measure import Figure, plain
from pipeline.tuning.objective import FilterObjective
from pipeline.tuning.storage import make_storage
from pipeline.tuning.tsbo import random_search, tsbo
from pipeline.tuning.tsbo_skopt import skopt_tsbo
from pipeline.tuning.tsbo_types import TSBOSettings
from pipeline.vehicle import Vehicle, synthetic_frame

TRUTH = Vehicle(c_front=1.05e5, c_rear=1.45e5, mu=0.8)
MODEL = Vehicle(c_front=1.15e5, c_rear=1.55e5, mu=0.9)
METHODS = ("tsbo", "single_stage", "random", "skopt")
PLOT = Path("reports/tuning_benchmark.png")
DATA = Path("data/clean")
SPLIT = Path("data/split.json")
VEHICLE = Path("models/vehicle.json")
PARAMS = Path("params.yaml")


def _params() -> dict:
    """What the tune stage takes from params.yaml: the shrink, sampler and cost weight of its
    BO (tune:) and the non-linear threshold (evaluate.ay_nl)."""
    params = yaml.safe_load(PARAMS.read_text())
    tune = params["tune"]
    return {
        "shrink": float(tune["shrink"]),
        "sampler": tune["sampler"],
        "w_nl": float(tune["cost_nl_weight"]),
        "ay_nl": float(params["evaluate"]["ay_nl"]),
    }


def _synthetic(seed: int, n: int):
    return {
        f"m{seed}_{i}": synthetic_frame(
            TRUTH, seed=1000 * seed + i, duration_s=15.0, delta_amplitude=0.02 + 0.012 * (i % 7)
        )
        for i in range(n)
    }


def _problem(estimator: str, max_samples: int | None, ay_nl: float) -> tuple:
    """(tuning problem, source): the tune stage's problem (pipeline.tuning.tune_problem.tuning_problem,
    params.yaml tune: its cost, boxes and friction box) on the project's data, or on synthetic
    manoeuvres without data/clean. `max_samples` caps each manoeuvre (None: the stage's)."""
    from dataclasses import replace

    from pipeline.settings import from_params
    from pipeline.tuning.tune_problem import tuning_problem
    from pipeline.tuning.tune_settings import TuneSettings

    settings = from_params(TuneSettings, yaml.safe_load(PARAMS.read_text())["tune"], "tune")
    if max_samples is not None:
        settings = replace(settings, max_samples_per_manoeuvre=max_samples)
    if DATA.is_dir() and SPLIT.exists() and VEHICLE.exists():
        from pipeline.io.canonical import read_frames, read_split

        split = read_split(SPLIT)
        train_frames = read_frames(DATA, split["train"])
        val_frames = read_frames(DATA, split["val"])
        vehicle = Vehicle.from_dict(json.loads(VEHICLE.read_text())["vehicle"])
        source = f"{DATA} ({len(train_frames)} train, {len(val_frames)} val manoeuvres)"
    else:
        train_frames, val_frames, vehicle = _synthetic(0, 12), _synthetic(1, 6), MODEL
        source = "synthetic (no data/clean)"
    return tuning_problem(estimator, train_frames, val_frames, vehicle, settings, ay_nl), source


def _curves(result, val_objective: FilterObjective, n_total: int):
    """Training and validation cost of the incumbent (lowest training cost so far) after each
    evaluation. Failed (diverged) evaluations count as evaluations."""
    evaluated = result.evaluated[:n_total]
    val = val_objective.cost(val_objective.kpis([t.params for t in evaluated]))
    train_curve, val_curve, best_train, best_val = [], [], math.inf, math.nan
    for t, v in zip(evaluated, val, strict=True):
        if t.value is not None and t.value < best_train:
            best_train, best_val = t.value, float(v)
        train_curve.append(best_train if math.isfinite(best_train) else math.nan)
        val_curve.append(best_val)
    return train_curve, val_curve


def run(
    estimator: str = "ukf",
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4),
    n_stage1: int = 15,
    n_stage2: int = 15,
    max_samples: int | None = None,
    log_mlflow: bool = True,
) -> dict:
    cfg = _params()
    problem, source = _problem(estimator, max_samples, cfg["ay_nl"])
    space, train = problem.space, problem.train
    n_total = n_stage1 + n_stage2
    train_curves: dict[str, list[list[float]]] = {m: [] for m in METHODS}
    val_curves: dict[str, list[list[float]]] = {m: [] for m in METHODS}
    seconds: dict[str, list[float]] = {m: [] for m in METHODS}
    with tempfile.TemporaryDirectory() as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for seed in seeds:
            s = TSBOSettings(
                n_stage1=n_stage1,
                n_stage2=n_stage2,
                shrink=cfg["shrink"],
                n_startup=8,
                n_startup_stage2=3,
                sampler=cfg["sampler"],
                seed=seed,
            )
            for method in METHODS:
                objective = problem.objective()
                t0 = time.perf_counter()
                if method == "tsbo":
                    storage = make_storage(None, Path(tmp) / f"t{seed}.log")
                    result = tsbo(objective, space, s, storage, "b")
                elif method == "single_stage":
                    storage = make_storage(None, Path(tmp) / f"s{seed}.log")
                    result = tsbo(objective, space, s, storage, "b", two_stage=False)
                elif method == "random":
                    result = random_search(objective, space, n_total, seed)
                else:
                    result = skopt_tsbo(objective, space, s, None, two_stage=False)
                seconds[method].append(time.perf_counter() - t0)
                assert objective.n_calls == n_total, (method, objective.n_calls)
                tc, vc = _curves(result, problem.val_objective(), n_total)
                train_curves[method].append(tc)
                val_curves[method].append(vc)

    best_known = min(c[-1] for runs in train_curves.values() for c in runs)
    figures: dict = {}
    for m in METHODS:
        figures[f"{m}_final_train_cost_deg"] = statistics.median(c[-1] for c in train_curves[m])
        figures[f"{m}_final_val_cost_deg"] = statistics.median(c[-1] for c in val_curves[m])
        reach = [
            next((i + 1 for i, v in enumerate(c) if v <= 1.01 * best_known), n_total + 1)
            for c in train_curves[m]
        ]
        figures[f"{m}_evals_to_1pct"] = float(statistics.median(reach))
        # the one timing here: its repeats are the seeds (each a different run of the method)
        figures[f"{m}_s"] = Figure.of(seconds[m])
    for m in METHODS[1:]:
        figures[f"tsbo_vs_{m}_cost_ratio"] = (
            figures["tsbo_final_val_cost_deg"] / figures[f"{m}_final_val_cost_deg"]
        )
        figures[f"tsbo_vs_{m}_train_cost_ratio"] = (
            figures["tsbo_final_train_cost_deg"] / figures[f"{m}_final_train_cost_deg"]
        )
    figures["tuning_bench_evaluations"] = float(n_total)
    figures["tuning_bench_seeds"] = float(len(seeds))
    figures["tuning_bench_best_known_train_cost_deg"] = best_known
    problem = (
        f"{estimator}, {len(space)} parameters, train {train.n_samples} samples "
        f"({'all' if max_samples is None else f'first {max_samples}'} per manoeuvre) of {source}, "
        f"cost {problem.spec.kind}"
    )
    figures["tuning_bench_per_seed"] = {
        m: {
            "train": [round(c[-1], 5) for c in train_curves[m]],
            "val": [round(c[-1], 5) for c in val_curves[m]],
        }
        for m in METHODS
    }
    _plot(train_curves, val_curves, n_stage1, problem)
    if log_mlflow:
        _log(val_curves, train_curves, figures, problem)
    return figures


def _median_curve(runs: list[list[float]]) -> np.ndarray:
    return np.nanmedian(np.array(runs, dtype=float), axis=0)


def _plot(train_curves, val_curves, n_stage1: int, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = {
        "tsbo": "two-stage BO (GP)",
        "single_stage": "single-stage BO (GP)",
        "random": "random search",
        "skopt": "skopt gp_minimize",
    }
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, curves, what in zip(
        axes, (train_curves, val_curves), ("training", "validation"), strict=True
    ):
        for m, runs in curves.items():
            x = np.arange(1, len(runs[0]) + 1)
            arr = np.array(runs, dtype=float)
            (line,) = ax.plot(x, _median_curve(runs), label=labels[m])
            ax.fill_between(
                x, np.nanmin(arr, axis=0), np.nanmax(arr, axis=0), color=line.get_color(), alpha=0.1
            )
        ax.axvline(n_stage1 + 0.5, color="grey", ls=":", lw=1)
        ax.set_xlabel("filter evaluations")
        ax.set_ylabel(f"{what} cost of the incumbent [deg]")
        ax.set_yscale("log")
    axes[0].legend()
    fig.suptitle(f"median (band: min-max) over seeds; {title}", fontsize=8)
    fig.tight_layout()
    PLOT.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(PLOT, dpi=120)
    plt.close(fig)


def _log(val_curves, train_curves, figures: dict, problem: str) -> None:
    import mlflow
    from mlflow.entities import Metric

    from pipeline import tracking

    params = {"methods": list(METHODS), "problem": problem}
    with tracking.stage_run("bench_tuning", params, run_name="bench_tuning"):
        client = mlflow.tracking.MlflowClient()
        run_id = mlflow.active_run().info.run_id
        now = int(time.time() * 1000)
        metrics = [
            Metric(f"{m}_{kind}_cost", float(v), now, i + 1)
            for kind, curves in (("val", val_curves), ("train", train_curves))
            for m, runs in curves.items()
            for i, v in enumerate(_median_curve(runs))
            if math.isfinite(v)
        ]
        values = {k: (v.value if isinstance(v, Figure) else v) for k, v in figures.items()}
        metrics += [
            Metric(k, float(v), now, 0) for k, v in values.items() if isinstance(v, float | int)
        ]
        for start in range(0, len(metrics), 1000):
            client.log_batch(run_id, metrics=metrics[start : start + 1000])
        mlflow.log_artifact(str(PLOT))


if __name__ == "__main__":
    print(json.dumps(plain(run()), indent=2))
