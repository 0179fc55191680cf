"""evaluate: every available trained estimator on the test set -> KPIs, tables, findings, plots.

Inputs: data/clean (the unfiltered reference beta), data/split.json (test ids), models/.
Outputs: reports/metrics.json (DVC metrics), reports/kpi_details.json, reports/kpi_tables.md,
reports/findings.md, reports/per_manoeuvre.csv, reports/plots/evaluate/. One MLflow run per estimator.
"""

from __future__ import annotations

import math
import shutil
import time
from pathlib import Path
from typing import Any

from pipeline import kpi, report, tracking
from pipeline.estimators.registry import ESTIMATORS, model_path
from pipeline.evaluate import evaluate, load_available
from pipeline.io.canonical import read_dataset, read_split
from pipeline.schema import DataError, tyre_forces_missing
from stages.common import load_params, run_stage, setup_logging, write_json

DATA_DIR = Path("data/clean")
SPLIT = Path("data/split.json")
MODELS_DIR = Path("models")
REPORTS = Path("reports")
PLOTS = REPORTS / "plots" / "evaluate"  # one DVC out; reports/plots/ holds other stages' too

# used only where params.yaml has no evaluate section yet; the section is the source of truth
DEFAULTS: dict[str, Any] = {
    "estimators": list(ESTIMATORS),
    "ay_nl": kpi.NL_AY_THRESHOLD,
    "bootstrap_resamples": 2000,
    "confidence": 0.95,
    "hist_bin_deg": 0.25,
    "interval_confidence": 0.95,
    "min_test_manoeuvres": 10,
}


def _finite(metrics: dict[str, float]) -> dict[str, float]:
    # MLflow's compare view and SQLite store cope badly with NaN (a test set without
    # non-linear samples has no _nl KPIs)
    return {k: v for k, v in metrics.items() if v is not None and math.isfinite(v)}


def _json_safe(value: Any) -> Any:
    # NaN (e.g. no non-linear samples) is not JSON: null is, and DVC reads it as missing
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    return value


def uncertainty_metrics(uncertainty: dict[str, dict[str, Any]]) -> dict[str, dict[str, float]]:
    """The flat interval metrics per estimator that has a standard deviation."""
    out = {}
    for name, entry in uncertainty.items():
        if not entry.get("available"):
            continue
        out[name] = {
            "coverage": entry["coverage"]["value"],
            "mean_width_deg": entry["mean_width"]["value"],
            "anees": entry["anees"]["value"],
            "anees_upper_bound": entry["anees_bounds"][1],
        }
    return out


def run(params: dict[str, Any], log) -> dict[str, Any]:
    """The stage's work; returns timing for the benchmark."""
    start = time.perf_counter()
    if "evaluate" not in params:
        log.warning("params.yaml has no 'evaluate' section: using defaults %s", DEFAULTS)
    cfg = {**DEFAULTS, **params.get("evaluate", {})}
    seed = int(params.get("seed", 0))

    test_ids = read_split(SPLIT)["test"]
    manoeuvres = read_dataset(DATA_DIR, test_ids)
    tyre_missing = tyre_forces_missing({"test": [m.data for m in manoeuvres]})
    log.info("test set: %d manoeuvres, tyre forces: %s", len(manoeuvres), tyre_missing or "all")
    estimators, skipped = load_available(cfg["estimators"], MODELS_DIR, tyre_missing)
    for name, why in skipped.items():
        log.info("%s: %s", name, why)
    if not estimators:
        raise DataError(str(MODELS_DIR), None, "no trained estimator to evaluate: " + str(skipped))
    min_n = int(cfg["min_test_manoeuvres"])
    if len(manoeuvres) < min_n:
        log.warning(
            "%d test manoeuvres, fewer than evaluate.min_test_manoeuvres = %d: the KPIs are "
            "reported, the paper's claims are not decided",
            len(manoeuvres),
            min_n,
        )

    interval_confidence = float(cfg["interval_confidence"])
    result = evaluate(
        estimators,
        manoeuvres,
        ay_threshold=float(cfg["ay_nl"]),
        interval_confidence=interval_confidence,
    )
    log.info("bootstrap: %d resamples over manoeuvres", cfg["bootstrap_resamples"])
    summary = kpi.summarise(
        result.per_manoeuvre,
        n_resamples=int(cfg["bootstrap_resamples"]),
        confidence=float(cfg["confidence"]),
        seed=seed,
    )
    uncertainty = kpi.summarise_uncertainty(
        result.per_manoeuvre,
        n_resamples=int(cfg["bootstrap_resamples"]),
        confidence=float(cfg["confidence"]),
        seed=seed,
    )
    n_nl = int((result.per_manoeuvre.groupby("manoeuvre_id")["n_nl"].max() > 0).sum())

    REPORTS.mkdir(parents=True, exist_ok=True)
    if PLOTS.exists():
        shutil.rmtree(PLOTS)  # a figure this run cannot draw must not survive from the last one
    write_json(REPORTS / "metrics.json", _json_safe(summary.metrics()))
    # its own metrics file: the regression gate reads metrics.json as lower-is-better KPIs
    write_json(REPORTS / "uncertainty.json", _json_safe(uncertainty_metrics(uncertainty)))
    plots = report.write_plots(result.predictions, manoeuvres, PLOTS, float(cfg["hist_bin_deg"]))
    extra = []
    if "front_force_rms_n" in plots:
        rms = ", ".join(
            f"{report.LABELS[k]} {v:.0f} N" for k, v in plots["front_force_rms_n"].items()
        )
        extra.append(
            f"Fig. 4 skidpad {plots['manoeuvres']['skidpad']}: RMS front axle force mismatch "
            f"(estimated - measured) {rms}; the paper: EKF Tyre below EKF."
        )
    details = {
        **summary.as_dict(),
        "findings": report.check_claims(summary, min_manoeuvres=min_n, skipped=skipped),
        "hybrid_findings": report.check_claims(
            summary, claims=report.HYBRID_CLAIMS, min_manoeuvres=min_n, skipped=skipped
        ),
        "uncertainty": uncertainty,
        "interval_confidence": interval_confidence,
        "skipped": skipped,
        "plots": plots,
        "ay_nl": float(cfg["ay_nl"]),
        "n_manoeuvres_nl": n_nl,
        "predict_seconds": result.seconds,
    }
    write_json(REPORTS / "kpi_details.json", _json_safe(details))
    (REPORTS / "kpi_tables.md").write_text(
        report.kpi_tables_markdown(summary, skipped, n_nl, uncertainty, interval_confidence)
    )
    (REPORTS / "findings.md").write_text(
        report.findings_markdown(summary, skipped, extra, uncertainty, min_manoeuvres=min_n)
    )
    result.per_manoeuvre.to_csv(REPORTS / "per_manoeuvre.csv", index=False, float_format="%.6g")
    evaluate_s = time.perf_counter() - start

    inputs = [DATA_DIR, SPLIT]
    for name in summary.estimators:
        metrics: dict[str, float] = {}
        for kpi_name in kpi.KPIS:
            for agg, prefix in (("mean", ""), ("pooled", "pooled_")):
                iv = summary.aggregates[name][agg][kpi_name]
                metrics[f"{prefix}{kpi_name}"] = iv.value
                metrics[f"{prefix}{kpi_name}_lo"] = iv.lo
                metrics[f"{prefix}{kpi_name}_hi"] = iv.hi
        with tracking.stage_run(
            "evaluate",
            {**cfg, "seed": seed, "estimators": ",".join(cfg["estimators"])},
            inputs=[*inputs, model_path(name, MODELS_DIR)],
            estimator=name,
        ):
            tracking.log_metrics(_finite(metrics))
            tracking.log_metrics(_finite(uncertainty_metrics(uncertainty).get(name, {})))
            tracking.log_metrics({"n_manoeuvres": len(manoeuvres), "n_manoeuvres_nl": n_nl})
    for name, why in skipped.items():
        with tracking.stage_run("evaluate", {"estimator": name}, estimator=name):
            tracking.set_tag(
                "not_applicable" if why.startswith("not applicable") else "not_evaluated", why
            )
    with tracking.stage_run(
        "evaluate", {**cfg, "seed": seed, "estimators": ",".join(cfg["estimators"])}, inputs
    ):
        tracking.log_metrics({"evaluate_s": evaluate_s})
        for path in ("kpi_tables.md", "findings.md", "per_manoeuvre.csv", "kpi_details.json"):
            tracking.log_artifact(REPORTS / path)
    log.info("wrote reports/ in %.1f s (%s)", evaluate_s, ", ".join(summary.estimators))
    return {"evaluate_s": evaluate_s}


def main() -> None:
    log = setup_logging("evaluate")
    run(load_params(), log)


if __name__ == "__main__":
    run_stage(main)
