"""What the tracking store records of one evaluation, read from evaluate's outputs (no MLflow
here, no recomputation): per estimator its place in the paper's 2 x 2 design, its tuned
hyper-parameters (from its model files), its four KPIs with their bootstrap intervals and its
interval metrics; for the evaluation its settings, size and report files.

pipeline.tracking.log_evaluation writes an ``Evaluation`` as one parent run with one child
per estimator; stages/log_results.py wires the files to it.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from pipeline.estimators import catalogue
from pipeline.metrics import KPIS

# evaluate's outputs, relative to the reports folder; the parent run's artifacts
REPORT_FILES = (
    "metrics.json",
    "uncertainty.json",
    "kpi_details.json",
    "kpi_tables.md",
    "findings.md",
    "per_manoeuvre.csv",
)
PLOTS_DIR = "plots/evaluate"
UNCERTAINTY_METRICS = ("coverage", "mean_width_deg", "anees")


@dataclass(frozen=True)
class EstimatorResult:
    """One estimator of one evaluation: a child run (params, metrics, tags) and, where it was
    evaluated, its model (a file or folder under models/)."""

    name: str
    params: dict[str, Any]
    metrics: dict[str, float]
    tags: dict[str, str]
    model_path: Path | None  # None: not evaluated (tags say why)

    @property
    def evaluated(self) -> bool:
        return self.model_path is not None


@dataclass(frozen=True)
class Evaluation:
    """One evaluation: the parent run and its estimators, keyed by `digest` (the content of
    every file read, so the same dvc.lock gives the same digest)."""

    digest: str
    commit: str
    source: str
    params: dict[str, Any]
    metrics: dict[str, float]
    estimators: tuple[EstimatorResult, ...]
    artifacts: tuple[Path, ...] = field(default=())

    @property
    def run_name(self) -> str:
        return f"evaluation {self.commit[:7]} {self.source}"

    def evaluated(self) -> tuple[EstimatorResult, ...]:
        return tuple(e for e in self.estimators if e.evaluated)

    def kpis(self) -> dict[str, dict[str, float]]:
        """{estimator: {kpi: value}} of the evaluated estimators, as reports/metrics.json."""
        return {
            e.name: {k: e.metrics[KPI + k] for k in KPIS if KPI + k in e.metrics}
            for e in self.evaluated()
        }


def _finite(values: Mapping[str, Any]) -> dict[str, float]:
    # MLflow's compare view and SQLite store cope badly with NaN (a test set without
    # non-linear samples has no _nl KPIs)
    out = {}
    for key, value in values.items():
        if isinstance(value, int | float) and math.isfinite(value):
            out[key] = float(value)
    return out


def tuned_params(name: str, models_dir: str | Path) -> dict[str, Any]:
    """The tuned hyper-parameters of a trained estimator, from its model files: a filter's
    tuned noise and adaptation (provenance.tuned, else the noise it holds), a network's
    architecture, a hybrid's chosen candidate and the architecture of its network."""
    path = catalogue.entry(name).model_path(models_dir)
    kind = catalogue.entry(name).model_kind
    if kind == "filters":
        blob = json.loads(path.read_text())
        tuned = (blob.get("provenance") or {}).get("tuned") or blob.get("process_noise", {})
        return {k: float(v) for k, v in tuned.items()}
    if kind == "networks":
        return _network_params(path / "spec.json")
    blob = json.loads((path / "hybrid.json").read_text())
    out: dict[str, Any] = {"hybrid_choice": blob.get("choice")}
    for key in ("pseudo_network", "ukf"):
        if key in blob:
            out[key] = blob[key]
    out |= _network_params(path / str(blob.get("choice")) / "network" / "spec.json")
    return {k: v for k, v in out.items() if v is not None}


def _network_params(spec_path: Path) -> dict[str, Any]:
    if not spec_path.is_file():
        return {}
    spec = json.loads(spec_path.read_text())
    hidden = list(spec.get("hidden", []))
    return {
        "network": spec.get("kind"),
        "n_layers": len(hidden),
        "units": "-".join(str(u) for u in hidden),
        "dropout": float(spec.get("dropout", math.nan)),
        "window": int(spec.get("window", 1)),
    }


# metric names with a section before the "/": MLflow's chart view shows its sections in
# alphabetical order (those without one last), so the four KPIs come first and alone (one bar
# chart each, the estimators side by side), their intervals and the rest below
KPI, INTERVAL, UNCERTAINTY, TIME = "kpi/", "kpi_interval/", "uncertainty/", "time/"


def estimator_metrics(
    details: Mapping[str, Any], uncertainty: Mapping[str, Any], name: str
) -> dict[str, float]:
    """The child's metrics: the four KPIs (kpi/rmse, ...: mean over manoeuvres, deg), their
    bootstrap intervals (kpi_interval/rmse_lo, kpi_interval/rmse_hi, ...), coverage, mean interval width and
    ANEES (uncertainty/...) and evaluate's prediction time (time/predict_s); finite only."""
    out: dict[str, float] = {}
    means = details["estimators"][name]["mean"]
    for kpi_name in KPIS:
        interval = means[kpi_name]
        out[f"{KPI}{kpi_name}"] = interval["value"]
        out[f"{INTERVAL}{kpi_name}_lo"] = interval["lo"]
        out[f"{INTERVAL}{kpi_name}_hi"] = interval["hi"]
    for key, value in uncertainty.get(name, {}).items():
        if key in UNCERTAINTY_METRICS:
            out[f"{UNCERTAINTY}{key}"] = value
    seconds = details.get("predict_seconds", {}).get(name)
    if seconds is not None:
        out[f"{TIME}predict_s"] = seconds
    return _finite(out)


def read_evaluation(
    reports: str | Path,
    models: str | Path,
    digest: str,
    commit: str,
    source: str,
) -> Evaluation:
    """An Evaluation from evaluate's outputs in `reports` and the models it scored."""
    reports, models = Path(reports), Path(models)
    details = json.loads((reports / "kpi_details.json").read_text())
    uncertainty = json.loads((reports / "uncertainty.json").read_text())
    skipped: dict[str, str] = details.get("skipped", {})
    results = []
    for entry in catalogue.CATALOGUE.values():
        name = entry.name
        if name not in details["estimators"] and name not in skipped:
            continue  # not selected in evaluate.estimators
        tags = {"estimator": name, "family": entry.family, "measurements": entry.measurements}
        params: dict[str, Any] = {
            "estimator": entry.label,
            "family": entry.family,
            "measurements": entry.measurements,
        }
        if name in details["estimators"]:
            params |= tuned_params(name, models)
            metrics = estimator_metrics(details, uncertainty, name)
            results.append(EstimatorResult(name, params, metrics, tags, entry.model_path(models)))
        else:
            why = skipped[name]
            tag = "not_applicable" if why.startswith("not applicable") else "not_evaluated"
            results.append(EstimatorResult(name, params, {}, {**tags, tag: why}, None))
    bootstrap = details.get("bootstrap", {})
    params = {
        "data_source": source,
        "n_resamples": bootstrap.get("n_resamples"),
        "confidence": bootstrap.get("confidence"),
        "seed": bootstrap.get("seed"),
        "ay_nl": details.get("ay_nl"),
        "interval_confidence": details.get("interval_confidence"),
    }
    metrics = _finite(
        {
            "n_manoeuvres": len(details.get("manoeuvres", [])),
            "n_manoeuvres_nl": details.get("n_manoeuvres_nl"),
        }
    )
    artifacts = [reports / f for f in REPORT_FILES if (reports / f).is_file()]
    if (reports / PLOTS_DIR).is_dir():
        artifacts.append(reports / PLOTS_DIR)
    return Evaluation(
        digest=digest,
        commit=commit,
        source=source,
        params={k: v for k, v in params.items() if v is not None},
        metrics=metrics,
        estimators=tuple(results),
        artifacts=tuple(artifacts),
    )


def kpi_table(evaluation: Evaluation) -> str:
    """The evaluation's KPIs as a plain-text table (deg; the interval metrics alongside), the
    estimators not evaluated listed below it with the reason."""
    header = ["estimator", "family", "measurements", *KPIS, "coverage", "anees"]
    rows, notes = [header], []
    for result in evaluation.estimators:
        cells = [result.name, result.params["family"], result.params["measurements"]]
        if not result.evaluated:
            why = result.tags.get("not_applicable") or result.tags.get("not_evaluated", "")
            notes.append(f"{result.name}: {why}")
            cells += ["n/a"] * (len(header) - len(cells))
        else:
            for key in (*(KPI + k for k in KPIS), UNCERTAINTY + "coverage", UNCERTAINTY + "anees"):
                value = result.metrics.get(key)
                cells.append("-" if value is None else f"{value:.4g}")
        rows.append(cells)
    widths = [max(len(row[i]) for row in rows) for i in range(len(header))]
    lines = [
        "  ".join(cell.ljust(w) for cell, w in zip(row, widths, strict=True)).rstrip()
        for row in rows
    ]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join([*lines, *notes])


# ------------------------------------------------------------------ registered models

# one registered model per input signature and protocol, so that an alias never jumps between
# an IMU-only model and one that needs twelve more wheel-force columns, or between a model that
# reads the future (zero-phase inputs) and one that runs in a car
PROTOCOLS = ("zero_phase", "causal")
SIGNATURES = {catalogue.IMU: "imu", catalogue.IMU_TYRE: "imu_tyre"}
CAUSAL_METRICS = Path("causal_eval/metrics.json")  # the causal protocol's KPIs, under reports/
# what the merge workflow can digest without DVC (git-tracked, written by evaluate): the key
# that finds an evaluation's versions again (stages/promote.py)
DIGESTED_REPORTS = ("metrics.json", "per_manoeuvre.csv", "causal_eval/metrics.json")
# the reports (under reports/) that hold each stage's validation KPIs
STAGE_REPORTS = ("tuning", "search", "hybrid", "causal")


def reports_digest(reports: str | Path) -> str:
    """The digest of an evaluation's git-tracked reports (DIGESTED_REPORTS): what a checkout
    without DVC's outputs (the merge workflow's) computes to find the evaluation's versions."""
    from pipeline.tracking.provenance import files_digest

    return files_digest(p for name in DIGESTED_REPORTS if (p := Path(reports) / name).is_file())


def registered_model_name(name: str, protocol: str) -> str:
    """sideslip-<signature>-<protocol>, e.g. sideslip-imu_tyre-causal."""
    if protocol not in PROTOCOLS:
        raise ValueError(f"protocol '{protocol}' not in {PROTOCOLS}")
    return f"sideslip-{SIGNATURES[catalogue.entry(name).measurements]}-{protocol}"


def registered_model_names() -> tuple[str, ...]:
    return tuple(f"sideslip-{s}-{p}" for s in SIGNATURES.values() for p in PROTOCOLS)


def protocol_model_path(name: str, models: str | Path, protocol: str) -> Path:
    """Where the estimator of a protocol lies: the filters are causal under both (models/
    filters), the causal networks and hybrids are retrained under models/causal/."""
    entry = catalogue.entry(name)
    if protocol == "causal" and entry.model_kind != "filters":
        return entry.model_path(Path(models) / "causal")
    return entry.model_path(models)


def validation_rmse(name: str, reports: str | Path, protocol: str) -> float | None:
    """The estimator's RMSE on the validation set (deg, mean over manoeuvres) as its own stage
    reported it: what the challenger is chosen on, never the test set. None without a report."""
    reports = Path(reports)
    kind = catalogue.entry(name).model_kind
    if kind == "filters":
        path, keys = reports / "tuning" / f"{name}.json", ("validation", "rmse")
    elif protocol == "causal":
        path, keys = reports / "causal" / f"{name}.json", ("val_kpis_deg", "rmse")
    elif kind == "networks":
        path, keys = reports / "search" / f"{name}.json", ("val_kpis_deg", "rmse")
    else:
        path = reports / "hybrid" / f"{name}.json"
        if not path.is_file():
            return None
        blob = json.loads(path.read_text())
        value = (blob.get("val_scores") or {}).get(blob.get("choice"), {}).get("rmse")
        return float(value) if value is not None else None
    if not path.is_file():
        return None
    value: Any = json.loads(path.read_text())
    for key in keys:
        value = value.get(key) if isinstance(value, Mapping) else None
    return float(value) if isinstance(value, int | float) and math.isfinite(value) else None


@dataclass(frozen=True)
class ModelEntry:
    """One version to register: an evaluated estimator under one protocol."""

    estimator: str
    protocol: str
    registered_model: str
    model_path: Path
    test_kpis: dict[str, float]  # deg, mean over the test manoeuvres (metrics.json)
    validation_rmse: float | None

    @property
    def measurements(self) -> str:
        return catalogue.entry(self.estimator).measurements


def model_entries(
    evaluation: Evaluation, reports: str | Path, models: str | Path
) -> list[ModelEntry]:
    """Every evaluated estimator under each protocol whose model and KPIs exist: the zero-phase
    ones from metrics.json, the causal ones from causal_eval/metrics.json."""
    reports = Path(reports)
    kpis = {"zero_phase": evaluation.kpis()}
    causal = reports / CAUSAL_METRICS
    kpis["causal"] = json.loads(causal.read_text()) if causal.is_file() else {}
    out = []
    for result in evaluation.evaluated():
        for protocol in PROTOCOLS:
            path = protocol_model_path(result.name, models, protocol)
            values = _finite(kpis[protocol].get(result.name, {}))
            if not values or not path.exists():
                continue
            out.append(
                ModelEntry(
                    result.name,
                    protocol,
                    registered_model_name(result.name, protocol),
                    path,
                    values,
                    validation_rmse(result.name, reports, protocol),
                )
            )
    return out


def challengers(entries: Sequence[ModelEntry]) -> dict[str, ModelEntry]:
    """Per registered model, the entry with the lowest validation RMSE (ties: catalogue
    order): the candidate the merge of its pull request makes champion. The test set plays
    no part in the choice."""
    order = {name: i for i, name in enumerate(catalogue.ESTIMATORS)}
    out: dict[str, ModelEntry] = {}
    for entry in entries:
        if entry.validation_rmse is None:
            continue
        best = out.get(entry.registered_model)
        key = (entry.validation_rmse, order.get(entry.estimator, len(order)))
        if best is None or key < (best.validation_rmse, order.get(best.estimator, len(order))):
            out[entry.registered_model] = entry
    return out


PROTOCOL_WORDS = {
    "zero_phase": "zero-phase (the paper's protocol: the networks' inputs are low-passed "
    "forwards and backwards, so they read up to 0.25 s of the future; not deployable as is)",
    "causal": "causal (deployable: every input only from the past, as it runs in a car)",
}


def model_card(entry: ModelEntry, source: str, commit: str, inputs: Sequence[str]) -> str:
    """The registered version's description: what it is, what it reads (channels and units),
    what it was trained and judged on, and its limits."""
    from pipeline.schema import UNITS

    label = catalogue.label(entry.estimator)
    kpis = ", ".join(f"{k} {v:.3f}" for k, v in entry.test_kpis.items())
    channels = ", ".join(f"{c} [{UNITS.get(c, '?')}]" for c in inputs)
    val = "n/a" if entry.validation_rmse is None else f"{entry.validation_rmse:.3f} deg"
    return "\n".join(
        [
            f"{label} ({entry.estimator}), {catalogue.entry(entry.estimator).family}, "
            f"measurements: {entry.measurements}.",
            f"Protocol: {PROTOCOL_WORDS[entry.protocol]}.",
            f"Inputs: one row per 100 Hz sample of a cleaned manoeuvre, SI units: {channels}. "
            "Outputs: beta_hat and beta_std [rad].",
            f"Data: {source}, commit {commit}; validation RMSE {val} "
            f"(what the challenger is chosen on); test KPIs [deg, mean over manoeuvres]: {kpis}.",
            "Limits: judged on the test manoeuvres of this campaign only; a car, tyre or "
            "sensor set unlike it needs its own retraining and evaluation.",
        ]
    )


# the model folders under models/ whose files an evaluation records
MODEL_KINDS = ("filters", "networks", "hybrids", "causal")


def evaluation_inputs(reports: Path, models: Path) -> list[Path]:
    """Every file log_results reads: its deps in dvc.yaml, and the stages' reports whose
    validation KPIs choose the challengers. Those are not deps: a folder dep would hash their
    timings/ too, whose wall-clock figures would change dvc.lock on every run; evaluate comes
    after all of them anyway."""
    paths = [reports / name for name in REPORT_FILES]
    paths += [reports / PLOTS_DIR, reports / CAUSAL_METRICS]
    paths += [*(models / kind for kind in MODEL_KINDS)]
    paths += sorted(p for folder in STAGE_REPORTS for p in (reports / folder).glob("*.json"))
    return [p for p in paths if p.exists()]


def test_manoeuvres(reports: Path) -> pd.DataFrame | None:
    """The test manoeuvres (id, type, ESC) of evaluate's per_manoeuvre.csv: the dataset the
    models' KPIs are linked to."""
    path = reports / "per_manoeuvre.csv"
    if not path.is_file():
        return None
    table = pd.read_csv(path, usecols=["manoeuvre_id", "type", "esc"])
    return table.drop_duplicates("manoeuvre_id").reset_index(drop=True)
