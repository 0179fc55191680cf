"""Regression gate: does a retrained candidate do worse than the current champion?

Every KPI here is an error in degrees, so lower is better. The gate that decides
(`paired_gate`) scores candidate and champion on the same test manoeuvres and takes the paired
bootstrap interval of each KPI's difference (pipeline.kpi.summarise, the evaluation's own
bootstrap): a KPI regresses only when the whole interval lies above +margin, where the margin is
the measured retraining noise (`RetrainNoise`: the spread of the networks' seeds on this test
set, the difference between two runs of one commit) and never below `gate.absolute`. An
interval that straddles the margin is "not decided", which does not fail: a weekly retrain that
moves a KPI by less than a reseeded training does must not be read as a regression.

`compare` is the older, unpaired check on two metrics.json files alone (a KPI worsens when
new > old * (1 + relative) + absolute), for a baseline whose models are not at hand.

Either way an estimator or KPI present in the baseline and missing now is a regression: a
pipeline that silently stopped producing an estimator must not ship.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pipeline import kpi
from pipeline.contrasts import Contrast
from pipeline.metrics import KPIS, z_value
from pipeline.schema import DataError, Manoeuvre
from pipeline.settings import SettingsError

Metrics = Mapping[str, Mapping[str, float]]


@dataclass(frozen=True)
class GateSettings:
    """params.yaml `gate:` (read with pipeline.settings.from_params)."""

    relative: float  # the unpaired check only (`compare`)
    absolute: float  # deg: the smallest margin of either check
    confidence: float  # of the paired intervals
    bootstrap_resamples: int
    min_manoeuvres: int  # fewer common test manoeuvres: the paired gate decides nothing

    def __post_init__(self) -> None:
        for key in ("relative", "absolute"):
            value = float(getattr(self, key))
            if not (math.isfinite(value) and value >= 0):
                raise SettingsError(f"params.yaml: gate.{key} must be finite and >= 0")
            object.__setattr__(self, key, value)
        if not 0.5 <= float(self.confidence) < 1:
            raise SettingsError("params.yaml: gate.confidence must be in [0.5, 1)")
        for key in ("bootstrap_resamples", "min_manoeuvres"):
            if int(getattr(self, key)) < 1:
                raise SettingsError(f"params.yaml: gate.{key} must be >= 1")


@dataclass(frozen=True)
class Comparison:
    estimator: str
    kpi: str
    baseline: float | None
    current: float | None
    limit: float | None
    regressed: bool

    @property
    def change(self) -> float | None:
        if self.baseline is None or self.current is None:
            return None
        return self.current - self.baseline


def compare(current: Metrics, baseline: Metrics, settings: GateSettings) -> list[Comparison]:
    rows = []
    for estimator in sorted(set(baseline) | set(current)):
        old_kpis = baseline.get(estimator, {})
        new_kpis = current.get(estimator, {})
        for kpi_name in sorted(set(old_kpis) | set(new_kpis)):
            old = old_kpis.get(kpi_name)
            new = new_kpis.get(kpi_name)
            old = None if old is None or not math.isfinite(old) else float(old)
            new = None if new is None or not math.isfinite(new) else float(new)
            if old is None:
                rows.append(Comparison(estimator, kpi_name, None, new, None, False))
                continue
            limit = old * (1 + settings.relative) + settings.absolute
            regressed = new is None or new > limit
            rows.append(Comparison(estimator, kpi_name, old, new, limit, regressed))
    return rows


def _fmt(value: float | None) -> str:
    return "—" if value is None else f"{value:.4f}"


def markdown_table(rows: list[Comparison]) -> str:
    lines = [
        "| estimator | KPI | baseline [deg] | current [deg] | change | limit | verdict |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        change = "—" if r.change is None else f"{r.change:+.4f}"
        verdict = "REGRESSED" if r.regressed else ("new" if r.baseline is None else "ok")
        lines.append(
            f"| {r.estimator} | {r.kpi} | {_fmt(r.baseline)} | {_fmt(r.current)} | {change} "
            f"| {_fmt(r.limit)} | {verdict} |"
        )
    return "\n".join(lines)


@dataclass(frozen=True)
class RetrainNoise:
    """How much a KPI moves when nothing but the training's randomness changes.

    ``seed_std``: per estimator and KPI (deg), the standard deviation over the seeds its
    configuration was retrained with, on the test set (reports/seeds.json); ``rerun``: the
    largest KPI difference between two runs of one commit (bench.json repro_max_kpi_diff_deg;
    0 for a bit-identical pipeline). A KPI of two independent trainings differs by about
    sqrt(2) seed_std; its margin is z(confidence) times that, at least the rerun's and
    gate.absolute."""

    seed_std: Mapping[str, Mapping[str, float]]
    rerun: float = 0.0
    # estimators without seeds of their own (the hybrids' networks are not reseeded) borrow
    # the largest seed_std of these, so that their margin is not the bare floor
    proxies: Mapping[str, Sequence[str]] = field(default_factory=dict)
    # where an estimator's own std comes from when it is not its seeds (a filter's tunings)
    sources: Mapping[str, str] = field(default_factory=dict)

    @classmethod
    def from_seeds(
        cls,
        seeds_report: Mapping[str, Any],
        rerun: float = 0.0,
        proxies: Mapping[str, Sequence[str]] | None = None,
    ) -> RetrainNoise:
        """From reports/seeds.json ({network: {"seeds": {index: {kpi: deg}}}})."""
        std: dict[str, dict[str, float]] = {}
        for name, entry in seeds_report.items():
            runs = list(entry.get("seeds", {}).values())
            if len(runs) < 2:
                continue
            std[name] = {
                k: float(np.std([float(r[k]) for r in runs], ddof=1))
                for k in KPIS
                if all(k in r and math.isfinite(float(r[k])) for r in runs)
            }
        return cls(std, float(rerun), dict(proxies or {}))

    def std(self, estimator: str, kpi_name: str) -> tuple[float, str]:
        """The seed std of one KPI and where it comes from."""
        own = self.seed_std.get(estimator, {}).get(kpi_name)
        if own is not None:
            return own, self.sources.get(estimator, "its seeds")
        borrowed = [
            (self.seed_std[n][kpi_name], n)
            for n in self.proxies.get(estimator, ())
            if kpi_name in self.seed_std.get(n, {})
        ]
        if borrowed:
            value, name = max(borrowed)
            return value, f"{name}'s seeds"
        return 0.0, "no seeds (deterministic given the data)"

    def with_tunings(self, spread: Mapping[str, Mapping[str, float]], top_k: int) -> RetrainNoise:
        """With the filters' retuning noise (`tuning_spread`) as their own std."""
        return RetrainNoise(
            {**self.seed_std, **spread},
            self.rerun,
            self.proxies,
            {**self.sources, **{name: f"its top {top_k} tunings" for name in spread}},
        )

    def margin(self, estimator: str, kpi_name: str, settings: GateSettings) -> tuple[float, str]:
        std, source = self.std(estimator, kpi_name)
        noise = z_value(settings.confidence) * math.sqrt(2.0) * std
        margin = max(settings.absolute, self.rerun, noise)
        return margin, source


@dataclass(frozen=True)
class PairedComparison:
    estimator: str
    kpi: str
    baseline: float | None
    current: float | None
    diff: tuple[float, float, float] | None  # candidate - champion: value, lo, hi (deg)
    margin: float | None
    noise_source: str
    verdict: str  # REGRESSED | improved | within noise | not decided | new | missing
    n_manoeuvres: int

    @property
    def regressed(self) -> bool:
        return self.verdict.startswith("REGRESSED")


def paired_gate(
    current: pd.DataFrame,
    baseline: pd.DataFrame,
    noise: RetrainNoise,
    settings: GateSettings,
    seed: int = 0,
) -> list[PairedComparison]:
    """Candidate (`current`) against champion (`baseline`), both per-manoeuvre KPI tables of
    pipeline.scoring (evaluate's per_manoeuvre.csv) scored on the same test manoeuvres: per
    estimator and KPI, the paired bootstrap interval of the mean-over-manoeuvres difference
    (what metrics.json reports) and its verdict against the retraining noise's margin."""
    common = sorted(set(current["manoeuvre_id"]) & set(baseline["manoeuvre_id"]))
    rows: list[PairedComparison] = []
    names = sorted(set(current["estimator"]) | set(baseline["estimator"]))
    both = [n for n in names if n in set(current["estimator"]) and n in set(baseline["estimator"])]
    summary = None
    if both and len(common) >= settings.min_manoeuvres:
        tagged = []
        for table, side in ((baseline, "champion"), (current, "candidate")):
            part = table[table["estimator"].isin(both) & table["manoeuvre_id"].isin(common)]
            tagged.append(part.assign(estimator=part["estimator"] + "@" + side))
        contrasts = [Contrast(n, (f"{n}@candidate",), (f"{n}@champion",)) for n in both]
        summary = kpi.summarise(
            pd.concat(tagged, ignore_index=True),
            contrasts,
            [],
            n_resamples=settings.bootstrap_resamples,
            confidence=settings.confidence,
            seed=seed,
        )
    for name in names:
        for kpi_name in KPIS:
            margin, source = noise.margin(name, kpi_name, settings)
            if name not in both:
                verdict = "new" if name not in set(baseline["estimator"]) else "REGRESSED (missing)"
                rows.append(
                    PairedComparison(name, kpi_name, None, None, None, margin, source, verdict, 0)
                )
                continue
            if summary is None:
                rows.append(
                    PairedComparison(
                        name,
                        kpi_name,
                        None,
                        None,
                        None,
                        margin,
                        source,
                        f"not decided ({len(common)} common test manoeuvres, "
                        f"fewer than gate.min_manoeuvres {settings.min_manoeuvres})",
                        len(common),
                    )
                )
                continue
            entry = summary.contrasts[name]["mean"][kpi_name]
            d = entry["diff"]
            diff = (float(d["value"]), float(d["lo"]), float(d["hi"]))
            rows.append(
                PairedComparison(
                    name,
                    kpi_name,
                    float(entry["baseline_value"]),
                    float(entry["candidate_value"]),
                    diff,
                    margin,
                    source,
                    _paired_verdict(diff, margin),
                    len(common),
                )
            )
    return rows


def _paired_verdict(diff: tuple[float, float, float], margin: float) -> str:
    value, lo, hi = diff
    if not all(math.isfinite(x) for x in diff):
        # a KPI the candidate no longer computes where the champion did (no NL samples left)
        return "not decided (no finite interval)"
    if lo > margin:
        return "REGRESSED"
    if hi < -margin:
        return "improved"
    if -margin <= lo and hi <= margin:
        return "within noise"
    return "not decided"


def paired_markdown(rows: Sequence[PairedComparison], confidence: float, rerun: float) -> str:
    """The paired gate's table, with how its margins were measured."""
    n = max((r.n_manoeuvres for r in rows), default=0)
    lines = [
        f"Paired on {n} common test manoeuvres: candidate minus champion, mean over manoeuvres, "
        f"with its {confidence:.0%} paired bootstrap interval. A KPI regresses only when the "
        "whole interval lies above +margin; margin = max(gate.absolute, the rerun difference "
        f"{rerun:.4g} deg, z sqrt(2) x the std on this test set of the networks' seeds or the "
        "filters' top tunings).",
        "",
        "| estimator | KPI | champion [deg] | candidate [deg] | difference [interval] | margin "
        "| margin from | verdict |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        diff = "—" if r.diff is None else f"{r.diff[0]:+.4f} [{r.diff[1]:+.4f}, {r.diff[2]:+.4f}]"
        lines.append(
            f"| {r.estimator} | {r.kpi} | {_fmt(r.baseline)} | {_fmt(r.current)} | {diff} "
            f"| {_fmt(r.margin)} | {r.noise_source} | {r.verdict} |"
        )
    return "\n".join(lines)


def champion_table(
    models_dir: str | Path,
    manoeuvres: Sequence[Manoeuvre],
    names: Sequence[str],
    ay_nl: float,
) -> pd.DataFrame:
    """The champion's models (`models_dir`, e.g. the models/ the retrain pulled before its
    repro) scored on the candidate's test manoeuvres: the per-manoeuvre table `paired_gate`
    compares with the candidate's. An estimator the champion has no model of is left out (the
    gate then calls it new)."""
    from pipeline import schema
    from pipeline.scoring import load_available, run_estimators

    missing = schema.tyre_forces_missing({"test": [m.data for m in manoeuvres]})
    estimators, _ = load_available(names, models_dir, missing)
    return run_estimators(estimators, manoeuvres, ay_nl, progress=False).per_manoeuvre


def tuning_spread(
    models_dir: str | Path,
    tuning_dir: str | Path,
    manoeuvres: Sequence[Manoeuvre],
    top_k: int,
    ay_nl: float,
) -> dict[str, dict[str, float]]:
    """Each tuned filter's retuning noise, its analogue of the networks' seeds: per KPI, the
    standard deviation over the `top_k` tunings its study found best on train (the trials of
    reports/tuning/<name>.json with the lowest train cost; the shipped one was chosen among
    them on validation) of the KPI's mean over `manoeuvres`. A filter retunes to the same bits
    on the same data, but on a week's more data its study lands on any of these about as
    well; without this the filters' margin was the bare gate.absolute, which new data alone
    exceeds. Filters with fewer than two such trials are left out."""
    from pipeline.estimators.filters import NotApplicableError, SideslipFilter, load_filter
    from pipeline.estimators.registry import model_path
    from pipeline.scoring import run_estimators

    spread: dict[str, dict[str, float]] = {}
    for report in sorted(Path(tuning_dir).glob("*.json")):
        blob = json.loads(report.read_text())
        name = blob.get("estimator")
        # a diverged trial's cost is null in the report (NaN has no JSON)
        trials = [t for t in blob.get("trials", []) if _finite(t.get("train_cost"))]
        path = model_path(name, models_dir) if name else None
        if top_k < 2 or len(trials) < 2 or path is None or not path.exists():
            continue
        try:
            shipped = load_filter(path).config
        except NotApplicableError:
            continue
        best = sorted(trials, key=lambda t: t["train_cost"])[:top_k]
        filters = {
            f"{name}#{k}": SideslipFilter(shipped.with_tuned(t["params"]))
            for k, t in enumerate(best)
        }
        table = run_estimators(filters, manoeuvres, ay_nl, progress=False).per_manoeuvre
        means = table.groupby("estimator")[list(KPIS)].mean()
        spread[name] = {k: float(means[k].std(ddof=1)) for k in KPIS if means[k].notna().all()}
    return spread


def retrain_noise(
    seeds_report: Mapping[str, Any],
    bench: Mapping[str, Any],
    models: str | Path,
    tuning_reports: str | Path,
    manoeuvres: Sequence[Manoeuvre],
    top_k: int,
    ay_nl: float,
) -> RetrainNoise:
    """The retraining noise of this run: its networks' seeds (reports/seeds.json), the rerun
    difference bench.json measured (repro_max_kpi_diff_deg; 0 without one) and the spread of
    the filters' `top_k` tunings scored on `manoeuvres` (tuning_spread)."""
    rerun = float(bench.get("repro_max_kpi_diff_deg", {}).get("value", 0.0))
    noise = RetrainNoise.from_seeds(seeds_report, rerun, seed_proxies())
    spread = tuning_spread(models, tuning_reports, manoeuvres, top_k, ay_nl)
    return noise.with_tunings(spread, top_k)


def _finite(value: Any) -> bool:
    return isinstance(value, int | float) and math.isfinite(value)


def seed_proxies() -> dict[str, list[str]]:
    """Each hybrid's stand-in for the retraining noise it has no seeds of: the networks of its
    measurement set (its own network is one more such training)."""
    from pipeline.estimators import catalogue

    return {
        name: list(catalogue.names(catalogue.DATA_DRIVEN, catalogue.entry(name).measurements))
        for name in catalogue.names(catalogue.HYBRID)
    }


def load_baseline(ref: str, metrics_path: Path) -> dict:
    """The baseline metrics: the JSON file `ref`, or `metrics_path` at git revision `ref`."""
    path = Path(ref)
    if path.is_file():
        return json.loads(path.read_text())
    import subprocess

    proc = subprocess.run(
        ["git", "show", f"{ref}:{metrics_path.as_posix()}"], capture_output=True, text=True
    )
    if proc.returncode != 0:
        raise DataError(
            ref,
            None,
            f"neither a file nor a git revision with {metrics_path}: {proc.stderr.strip()}",
        )
    return json.loads(proc.stdout)
