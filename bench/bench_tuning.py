"""Tuning benchmark: TSBO against single-stage BO, random search and skopt's gp_minimize at
equal numbers of filter evaluations, over several seeds.

Problem: `ukf_tyre` (six log-scaled parameters) on synthetic manoeuvres made by a car whose
tyre differs from the filter's (genuine model mismatch), cost on a training set, the incumbent
(best training cost so far) scored on a validation set after every evaluation. Figures: the
median over seeds of the final incumbent's validation cost per method, and the ratios
`tsbo_vs_<method>_cost_ratio` (< 1: TSBO better). The curves go to
reports/tuning_benchmark.png and, per evaluation, to an MLflow run `bench_tuning`.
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

from pipeline.estimators.filters import FilterConfig, pack
from pipeline.tuning.objective import FilterObjective, cost_of, search_space
from pipeline.tuning.tsbo import TSBOSettings, make_storage, random_search, skopt_tsbo, tsbo
from pipeline.vehicle import Vehicle, synthetic_frame

TRUTH = Vehicle(c_front=1.05e5, c_rear=1.45e5, mu=0.8)
MODEL = Vehicle(c_front=1.15e5, c_rear=1.55e5, mu=0.9)
METHODS = ("tsbo", "single_stage", "random", "skopt")
PLOT = Path("reports/tuning_benchmark.png")


def _data(seed: int, n: int):
    return {
        f"m{seed}_{i}": synthetic_frame(
            TRUTH, seed=1000 * seed + i, duration_s=15.0, delta_amplitude=0.02 + 0.012 * (i % 7)
        )
        for i in range(n)
    }


def _curve(result, objective_val: FilterObjective, n_total: int) -> list[float]:
    """Validation cost of the incumbent (lowest training cost so far) after each evaluation."""
    evaluated = result.evaluated[:n_total]
    val = cost_of(objective_val.kpis([t.params for t in evaluated]), objective_val.w_nl)
    curve, best_train, best_val = [], math.inf, math.nan
    for t, v in zip(evaluated, val, strict=True):
        if t.value is not None and t.value < best_train:
            best_train, best_val = t.value, float(v)
        curve.append(best_val)
    return curve


def run(
    seeds: tuple[int, ...] = (0, 1, 2),
    n_stage1: int = 14,
    n_stage2: int = 14,
    log_mlflow: bool = True,
) -> dict[str, float]:
    train = pack(_data(0, 12))
    val = pack(_data(1, 6))
    base = FilterConfig(
        "ukf_tyre",
        vehicle=MODEL,
        sigma_ay=0.1,
        sigma_yaw_rate=0.003,
        sigma_fy_front=80.0,
        sigma_fy_rear=80.0,
    )
    space = search_space(base)
    n_total = n_stage1 + n_stage2
    curves: dict[str, list[list[float]]] = {m: [] for m in METHODS}
    seconds: dict[str, list[float]] = {m: [] for m in METHODS}
    with tempfile.TemporaryDirectory() as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for seed in seeds:
            s = TSBOSettings(
                n_stage1=n_stage1, n_stage2=n_stage2, n_startup=6, n_startup_stage2=3, seed=seed
            )
            for method in METHODS:
                objective = FilterObjective(base, train)
                t0 = time.perf_counter()
                if method == "tsbo":
                    result = tsbo(
                        objective, space, s, make_storage(None, Path(tmp) / f"t{seed}.log"), "b"
                    )
                elif method == "single_stage":
                    result = tsbo(
                        objective,
                        space,
                        s,
                        make_storage(None, Path(tmp) / f"s{seed}.log"),
                        "b",
                        two_stage=False,
                    )
                elif method == "random":
                    result = random_search(objective, space, n_total, seed)
                else:
                    result = skopt_tsbo(objective, space, s, None, two_stage=False)
                seconds[method].append(time.perf_counter() - t0)
                curves[method].append(_curve(result, FilterObjective(base, val), n_total))
    final = {m: statistics.median(c[-1] for c in curves[m]) for m in METHODS}
    figures = {f"{m}_final_val_cost_deg": final[m] for m in METHODS}
    figures.update({f"{m}_s": statistics.median(seconds[m]) for m in METHODS})
    for m in METHODS[1:]:
        figures[f"tsbo_vs_{m}_cost_ratio"] = final["tsbo"] / final[m]
    figures["tuning_bench_evaluations"] = float(n_total)
    figures["tuning_bench_seeds"] = float(len(seeds))
    _plot(curves, n_stage1)
    if log_mlflow:
        _log(curves, figures)
    return figures


def _median_curve(runs: list[list[float]]) -> np.ndarray:
    return np.nanmedian(np.array(runs, dtype=float), axis=0)


def _plot(curves: dict[str, list[list[float]]], n_stage1: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    labels = {
        "tsbo": "two-stage BO (GP)",
        "single_stage": "single-stage BO (GP)",
        "random": "random search",
        "skopt": "skopt gp_minimize",
    }
    for m, runs in curves.items():
        x = np.arange(1, len(runs[0]) + 1)
        ax.plot(x, _median_curve(runs), label=labels[m])
    ax.axvline(n_stage1 + 0.5, color="grey", ls=":", lw=1)
    ax.set_xlabel("filter evaluations")
    ax.set_ylabel("validation cost of the incumbent [deg]")
    ax.set_title("ukf_tyre tuning, median over seeds")
    ax.legend()
    fig.tight_layout()
    PLOT.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(PLOT, dpi=120)
    plt.close(fig)


def _log(curves: dict[str, list[list[float]]], figures: dict[str, float]) -> None:
    import mlflow
    from mlflow.entities import Metric

    from pipeline import tracking

    with tracking.stage_run("bench_tuning", {"methods": list(METHODS)}, run_name="bench_tuning"):
        client = mlflow.tracking.MlflowClient()
        run_id = mlflow.active_run().info.run_id
        now = int(time.time() * 1000)
        metrics = [
            Metric(f"{m}_val_cost", float(v), now, i + 1)
            for m, runs in curves.items()
            for i, v in enumerate(_median_curve(runs))
            if math.isfinite(v)
        ]
        metrics += [Metric(k, float(v), now, 0) for k, v in figures.items()]
        for start in range(0, len(metrics), 1000):
            client.log_batch(run_id, metrics=metrics[start : start + 1000])
        mlflow.log_artifact(str(PLOT))


if __name__ == "__main__":
    print(json.dumps(run(), indent=2))
