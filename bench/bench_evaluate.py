"""Real-time figures of the estimators, and the evaluate stage's work on the test set.

``<estimator>_step_us``: median wall time of one causal step (of the deployable protocol's
network or hybrid, models/causal, where the causal stages built one), one 100 Hz sample at a time, as a
deployed estimator runs, through the library's steppers: the filters' FilterStep; a network's
NetworkStep, which keeps the causal low-pass FIR state and a rolling window of the last
``window`` normalised inputs, and runs the module on that window alone (one thread, no
batching; beta only); a hybrid's HybridStep (pipeline.estimators.steppers), both chained, including the network's MC-dropout passes for its std (the
UKF-informed network's output std, the network-informed UKF's pseudo-measurement noise), so
``hybrid_step_us`` is the cost of beta with its uncertainty. Also
``<estimator>_step_p99_us`` and ``<estimator>_budget_fraction`` = p99 step / the 10 ms a 100 Hz
sample allows (the named baseline: below 1 is real-time capable on this machine), and
``<estimator>_step_vs_batch`` = step time / per-sample time of the batch ``predict`` over the
same samples (what one-at-a-time costs against evaluating a whole manoeuvre at once).

``evaluate_s``: the stage's work on the test set (read, run every available estimator, KPIs
with the bootstrap, tables, findings, figures) without MLflow.

Every timing is the median of ``repeats`` (default 3) with its min and max: a step figure's
repeat is one pass of a fresh stepper over the stream (its median and p99 step) followed by one
batch ``predict`` (``step_vs_batch`` is taken per repeat).

An estimator without a trained model is skipped with a note (``<estimator>_note``); with
``--stand-ins`` an untrained model of the same architecture (paper sizes, default filter
noise) stands in, which times the same arithmetic.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import yaml

from bench.measure import REPEATS, Figure, plain, ratio, repeat, timed
from pipeline.estimators.catalogue import entry
from pipeline.estimators.networks import NetworkStep
from pipeline.estimators.registry import (
    ESTIMATORS,
    FILTERS,
    HYBRIDS,
    load_estimator,
    model_path,
    not_applicable_reason,
)
from pipeline.estimators.steppers import HybridStep
from pipeline.schema import DT, WHEEL_FORCES, axle_lateral_forces

BUDGET_US = 1e6 * DT  # one 100 Hz sample


def _synthetic_manoeuvre(n: int = 3000) -> pd.DataFrame:
    """A sine-steer at 20 m/s with consistent forces, for timing when no test data exists."""
    t = np.arange(n) * DT
    delta = 0.04 * np.sin(2 * np.pi * 0.5 * t)
    yaw_rate = 0.25 * np.sin(2 * np.pi * 0.5 * t - 0.2)
    frame = {
        "t": t,
        "vx": np.full(n, 20.0),
        "ax": np.zeros(n),
        "ay": 20.0 * yaw_rate,
        "yaw_rate": yaw_rate,
        "delta": delta,
        "beta": -0.01 * np.sin(2 * np.pi * 0.5 * t - 0.4),
    }
    for c in WHEEL_FORCES:
        frame[c] = (1970 * 20.0 * yaw_rate / 4) if c.startswith("fy") else np.full(n, 4800.0)
    return pd.DataFrame(frame)


def _stand_in(name: str, models_dir: Path, frame: pd.DataFrame) -> None:
    if name in FILTERS:
        from pipeline.estimators.filter_config import FilterConfig
        from pipeline.estimators.filters import save_filter

        save_filter(FilterConfig(name=name), model_path(name, models_dir))
        return
    import torch

    from pipeline.estimators.networks import (
        TrainedNetwork,
        build_module,
        fit_normalisation,
        paper_spec,
        save_network,
    )

    torch.manual_seed(0)
    spec = paper_spec(name)
    spec.x_min, spec.x_max, spec.y_mean, spec.y_std = fit_normalisation([frame], spec.inputs)
    save_network(TrainedNetwork(spec, build_module(spec)), model_path(name, models_dir))


def _step_repeat(make, rows: list[tuple], estimator: Any, frame: pd.DataFrame) -> dict[str, float]:
    """One repeat: median and p99 of the per-step wall times (us) of a fresh stepper over
    ``rows``, then the per-sample time (us) of the batch ``predict`` over the same frame, timed
    in turn so that their ratio is per repeat."""
    state = make()
    times = np.empty(len(rows))
    for i, row in enumerate(rows):
        start = time.perf_counter_ns()
        state(*row)
        times[i] = time.perf_counter_ns() - start
    us = times / 1e3
    start = time.perf_counter()
    estimator.predict(frame)
    batch_us = (time.perf_counter() - start) / len(frame) * 1e6
    return {"step_us": float(np.median(us)), "p99": float(np.percentile(us, 99)), "batch": batch_us}


def step_latency(estimator: Any, frame: pd.DataFrame, repeats: int = REPEATS) -> dict[str, Figure]:
    n = len(frame)
    if hasattr(estimator, "candidate"):  # a hybrid: filter inputs and the measured channels
        fy_front, fy_rear = (
            axle_lateral_forces(frame) if estimator.needs_tyre_forces else (np.zeros(n),) * 2
        )
        cols = [frame[c].to_numpy() for c in ("delta", "vx", "ay", "yaw_rate")]
        measured = frame.loc[:, HybridStep(estimator).measured].to_numpy(dtype=float)
        rows = list(zip(*cols, fy_front, fy_rear, measured, strict=True))

        def make():
            return HybridStep(estimator).step
    elif hasattr(estimator, "stepper"):
        fy_front, fy_rear = (
            axle_lateral_forces(frame) if estimator.needs_tyre_forces else (np.zeros(n),) * 2
        )
        cols = [frame[c].to_numpy() for c in ("delta", "vx", "ay", "yaw_rate")]
        rows = list(zip(*cols, fy_front, fy_rear, strict=True))

        def make():
            stepper = estimator.stepper()
            return stepper.step
    else:
        x = frame.loc[:, list(estimator.spec.inputs)].to_numpy(dtype=float)
        rows = [(row,) for row in x]

        def make():
            return NetworkStep(estimator).step

    warm = make()  # compile (numba) and allocate once, outside the timing
    for row in rows[:50]:
        warm(*row)
    estimator.predict(frame)  # the batch path's first-call costs, likewise
    out = repeat(lambda: _step_repeat(make, rows, estimator, frame), repeats)
    return {
        "step_us": out["step_us"],
        "step_p99_us": out["p99"],
        "budget_fraction": out["p99"].map(lambda us: us / BUDGET_US),
        "step_vs_batch": ratio(out["step_us"], out["batch"]),
    }


def evaluate_seconds(
    data_dir: Path, split: Path, models_dir: Path, repeats: int, params: Path = Path("params.yaml")
) -> Figure:
    from pipeline.evaluate.run import evaluate_estimators
    from pipeline.evaluate.settings import EvaluateSettings
    from pipeline.io.canonical import read_dataset, read_split
    from pipeline.reporting.write import write_reports
    from pipeline.settings import from_params

    blob = yaml.safe_load(params.read_text())
    settings = from_params(EvaluateSettings, blob["evaluate"], "evaluate")

    def once() -> None:
        manoeuvres = read_dataset(data_dir, read_split(split)["test"])
        result = evaluate_estimators(manoeuvres, models_dir, settings, blob["seed"], False)
        with tempfile.TemporaryDirectory() as tmp:
            write_reports(result, tmp)

    return timed(once, repeats)


def run(
    models_dir: str | Path = "models",
    data_dir: str | Path = "data/clean",
    split: str | Path = "data/split.json",
    stand_ins: bool = False,
    repeats: int = REPEATS,
) -> dict[str, Any]:
    import torch

    torch.set_num_threads(1)  # one sample at a time: threads only add hand-over latency
    models_dir, data_dir, split = Path(models_dir), Path(data_dir), Path(split)
    out: dict[str, Any] = {}
    frame = None
    if split.exists() and (data_dir / "manifest.parquet").exists():
        from pipeline.io.canonical import read_dataset, read_split

        tests = read_dataset(data_dir, read_split(split)["test"])
        if tests:
            # the longest test manoeuvre, cut to 30 s: a realistic input stream
            frame = max((m.data for m in tests), key=len).iloc[:3000].reset_index(drop=True)
    if frame is None:
        frame = _synthetic_manoeuvre()
        out["step_input_note"] = "no test data: a synthetic sine-steer stream"
    with tempfile.TemporaryDirectory() as tmp:
        causal_dir = models_dir / "causal"
        for name in ESTIMATORS:
            source = models_dir
            # the deployable protocol's network or hybrid where the causal stages built one:
            # what would run in a car (the filters are the same under both protocols)
            if model_path(name, causal_dir).exists() and not not_applicable_reason(
                name, causal_dir
            ):
                source = causal_dir
                out[f"{name}_model"] = "causal protocol (models/causal)"
            if not model_path(name, source).exists():
                if not stand_ins or name in HYBRIDS:
                    out[f"{name}_note"] = (
                        f"skipped: no trained model at {model_path(name, models_dir)}"
                    )
                    continue
                _stand_in(name, Path(tmp), frame)
                source = Path(tmp)
                out[f"{name}_note"] = "untrained stand-in of the same architecture"
            if entry(name).needs_tyre_forces and not all(c in frame for c in WHEEL_FORCES):
                out[f"{name}_note"] = "skipped: the input stream has no tyre forces"
                continue
            figures = step_latency(load_estimator(name, source), frame, repeats)
            out.update({f"{name}_{k}": v for k, v in figures.items()})
    if split.exists() and (data_dir / "manifest.parquet").exists():
        out["evaluate_s"] = evaluate_seconds(data_dir, split, models_dir, repeats)
    else:
        out["evaluate_note"] = "skipped: no data/clean and data/split.json"
    return out


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stand-ins", action="store_true", help="time untrained stand-ins")
    parser.add_argument("--repeats", type=int, default=REPEATS)
    args = parser.parse_args()
    print(json.dumps(plain(run(stand_ins=args.stand_ins, repeats=args.repeats)), indent=2))
