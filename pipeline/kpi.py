"""Key performance indicators of a sideslip estimate over a test set (paper section 4.2), with
bootstrap intervals and the paired contrasts of pipeline.contrasts.

Per manoeuvre, in degrees (pipeline.metrics.manoeuvre_kpis):

- ``rmse``: Eq. 7 over all samples of the manoeuvre,
- ``rmse_nl``: the same over the samples with |ay| >= 4 m/s^2 (tyres in their non-linear range),
- ``me``: the absolute maximum error, ``me_nl``: the same over the non-linear samples.

Aggregates over a test set come in two forms: the mean over manoeuvres (the paper's "on
average", the form of Tables 1 and 2) and the pooled value over all samples (every sample
weighs the same, so long track laps count more). A manoeuvre without non-linear samples has no
``rmse_nl`` / ``me_nl``: it is left out of the _nl means rather than counted as a zero error.

Uncertainty: a percentile bootstrap over manoeuvres (the manoeuvre is the independent unit; the
samples within one are strongly correlated). Every estimator is resampled with the same draws,
so differences between estimators are paired. Where a network was trained with several seeds
(models/networks/<name>/seeds/), the bootstrap has two levels (Saravanan, Berman & Sober 2020):
each resample also draws, for each such network independently, one of its seeds, whose
per-manoeuvre values stand in for the network in that resample; the point estimates stay the
shipped network's. docs/evaluation.md says how to read the intervals and p-values. The
coverage of the estimators' own intervals and the NEES consistency test are
pipeline.consistency's.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from pipeline.contrasts import Contrast, Interaction, paper_contrasts, paper_interactions
from pipeline.metrics import KPIS, PER_MANOEUVRE_COLUMNS, z_value

AGGREGATES = ("mean", "pooled")


@dataclass(frozen=True)
class KpiArrays:
    """Per-manoeuvre numbers as (estimator, manoeuvre) arrays over one common manoeuvre set."""

    estimators: tuple[str, ...]
    manoeuvres: tuple[str, ...]
    values: Mapping[str, np.ndarray]  # column of PER_MANOEUVRE_COLUMNS -> (E, M)

    @classmethod
    def from_table(cls, per_manoeuvre: pd.DataFrame) -> KpiArrays:
        """From a table with one row per (estimator, manoeuvre_id); every estimator must have
        been scored on the same manoeuvres, or the paired comparisons would mean nothing."""
        estimators = tuple(dict.fromkeys(per_manoeuvre["estimator"]))
        manoeuvres = tuple(dict.fromkeys(per_manoeuvre["manoeuvre_id"]))
        for name in estimators:
            own = set(per_manoeuvre.loc[per_manoeuvre["estimator"] == name, "manoeuvre_id"])
            if own != set(manoeuvres):
                missing = sorted(set(manoeuvres) - own)
                raise ValueError(f"estimator '{name}' was not scored on manoeuvres {missing[:5]}")
        if per_manoeuvre.duplicated(["estimator", "manoeuvre_id"]).any():
            raise ValueError("per-manoeuvre table has duplicate (estimator, manoeuvre_id) rows")
        indexed = per_manoeuvre.set_index(["estimator", "manoeuvre_id"])
        values = {}
        for column in PER_MANOEUVRE_COLUMNS:
            wide = indexed[column].unstack("manoeuvre_id")
            values[column] = wide.loc[list(estimators), list(manoeuvres)].to_numpy(dtype=float)
        return cls(estimators, manoeuvres, values)


def _aggregate(values: Mapping[str, np.ndarray], counts: np.ndarray) -> dict[str, np.ndarray]:
    """Aggregates for weighted manoeuvre sets.

    ``counts`` is (B, M): how often each manoeuvre is drawn in each of B resamples (a row of
    ones is the set itself). Returns {"mean.rmse": (B, E), "pooled.rmse": (B, E), ...}.
    """
    drawn = counts > 0
    out: dict[str, np.ndarray] = {}
    with np.errstate(invalid="ignore", divide="ignore"):
        for kpi in KPIS:
            v = values[kpi]  # (E, M), NaN where the manoeuvre has no such samples
            present = np.isfinite(v)
            total = counts @ np.where(present, v, 0.0).T
            weight = counts @ present.T.astype(float)
            out[f"mean.{kpi}"] = np.where(weight > 0, total / weight, np.nan)
        for kpi, sse, n in (("rmse", "sse", "n"), ("rmse_nl", "sse_nl", "n_nl")):
            total_n = counts @ values[n].T
            out[f"pooled.{kpi}"] = np.where(
                total_n > 0, np.sqrt((counts @ values[sse].T) / total_n), np.nan
            )
        for kpi in ("me", "me_nl"):
            out[f"pooled.{kpi}"] = _drawn_max(values[kpi], drawn)
    return out


def _drawn_max(v: np.ndarray, drawn: np.ndarray) -> np.ndarray:
    """(B, E): per resample the largest finite value of each estimator's row of ``v`` (E, M)
    over the drawn manoeuvres (``drawn`` (B, M)), NaN where none is drawn.

    Each row's manoeuvres sorted from the largest value down, the maximum is the value of the
    first drawn one: a (B, M) pass per estimator, where masking the whole (B, E, M) block
    would take gigabytes at 10^4 resamples of ~30 estimator-seeds."""
    rows = np.arange(drawn.shape[0])
    out = np.full((drawn.shape[0], v.shape[0]), np.nan)
    for e in range(v.shape[0]):
        finite = np.flatnonzero(np.isfinite(v[e]))
        if finite.size == 0:
            continue
        order = finite[np.argsort(-v[e, finite], kind="stable")]
        hit = drawn[:, order]
        first = hit.argmax(axis=1)
        out[:, e] = np.where(hit[rows, first], v[e, order[first]], np.nan)
    return out


def bootstrap_counts(n_manoeuvres: int, n_resamples: int, seed: int) -> np.ndarray:
    """(B, M) draw counts of a bootstrap over manoeuvres; the same seed gives the same draws."""
    rng = np.random.default_rng(seed)
    draws = rng.integers(0, n_manoeuvres, size=(n_resamples, n_manoeuvres))
    counts = np.zeros((n_resamples, n_manoeuvres))
    np.add.at(counts, (np.arange(n_resamples)[:, None], draws), 1.0)
    return counts


# the second level's random stream: drawn from the pipeline seed beside, not instead of, the
# manoeuvre draws, so that adding seeds leaves bootstrap_counts' draws as they were
_SEED_STREAM = 1


def seed_draws(sizes: Sequence[int], n_resamples: int, seed: int) -> np.ndarray:
    """(B, len(sizes)) the seed index drawn, uniformly and independently, for each network
    with ``sizes[j]`` seeds in each of B resamples; the same seed gives the same draws."""
    rng = np.random.default_rng([seed, _SEED_STREAM])
    out = np.zeros((n_resamples, len(sizes)), dtype=int)
    for j, count in enumerate(sizes):
        out[:, j] = rng.integers(0, count, size=n_resamples)
    return out


def bootstrap_p_values(replicates: np.ndarray, margin: float) -> dict[str, float]:
    """Two-sided bootstrap p-values of one difference from its replicates, each the dual of
    the percentile interval (`_interval`): the interval of confidence 1 - p just decides.

    ``zero``: the difference is not zero (its interval excludes 0); ``within``: it lies within
    +-margin (the interval does; the equivalence test, TOST with each one-sided test at p / 2);
    ``outside``: it lies beyond +-margin on one side. Counts in the Monte-Carlo form
    (k + 1) / (B + 1) (Davison & Hinkley 1997, eq. 4.11), so that no p is 0 and the smallest
    is 2 / (B + 1). NaN without finite replicates."""
    finite = replicates[np.isfinite(replicates)]
    if finite.size == 0:
        return dict.fromkeys(("zero", "within", "outside"), float("nan"))
    n = finite.size

    def below(t: float) -> float:
        return (np.count_nonzero(finite <= t) + 1.0) / (n + 1.0)

    def above(t: float) -> float:
        return (np.count_nonzero(finite >= t) + 1.0) / (n + 1.0)

    return {
        "zero": min(1.0, 2.0 * min(below(0.0), above(0.0))),
        "within": min(1.0, 2.0 * max(below(-margin), above(margin))),
        "outside": min(1.0, 2.0 * min(below(margin), above(-margin))),
    }


@dataclass(frozen=True)
class Interval:
    value: float
    lo: float
    hi: float

    def as_dict(self) -> dict[str, float]:
        return {"value": self.value, "lo": self.lo, "hi": self.hi}


def minimum_detectable(replicates: np.ndarray, z_sum: float) -> float:
    """The minimum detectable effect: z_sum (= z of the two-sided confidence + z of the power)
    times the standard error, here the spread of the paired bootstrap replicates."""
    finite = replicates[np.isfinite(replicates)]
    return float(z_sum * np.std(finite, ddof=1)) if finite.size > 1 else float("nan")


def _interval(point: float, replicates: np.ndarray, confidence: float) -> Interval:
    tail = 100.0 * (1.0 - confidence) / 2.0
    finite = replicates[np.isfinite(replicates)]
    if not np.isfinite(point) or finite.size == 0:
        return Interval(float(point), float("nan"), float("nan"))
    lo, hi = np.percentile(finite, [tail, 100.0 - tail])
    return Interval(float(point), float(lo), float(hi))


@dataclass(frozen=True)
class KpiSummary:
    """Aggregates with intervals per estimator, and the paired contrasts."""

    estimators: tuple[str, ...]
    manoeuvres: tuple[str, ...]
    # aggregates[estimator]["mean"]["rmse"] -> Interval
    aggregates: Mapping[str, Mapping[str, Mapping[str, Interval]]]
    # contrasts[name] = {"candidate": best name per kpi, "baseline": ..., "mean": {kpi: {...}}}
    contrasts: Mapping[str, Mapping[str, object]]
    # interactions[name][agg][kpi] -> {"value", "lo", "hi"} in percentage points
    interactions: Mapping[str, Mapping[str, object]]
    n_resamples: int
    confidence: float
    seed: int
    # estimator -> how many of its seeds the bootstrap draws from (none: manoeuvres only)
    seeds: Mapping[str, int] = field(default_factory=dict)
    # (contrast or interaction, aggregate, kpi) -> the replicates of its improvement_pct (of
    # the difference in points, interactions): what the claims' p-values are counted on
    replicates: Mapping[tuple[str, str, str], np.ndarray] = field(
        default_factory=dict, repr=False, compare=False
    )

    def metrics(self) -> dict[str, dict[str, float]]:
        """The flat DVC metrics: {estimator: {kpi: mean over manoeuvres}}."""
        return {
            name: {kpi: self.aggregates[name]["mean"][kpi].value for kpi in KPIS}
            for name in self.estimators
        }

    def as_dict(self) -> dict[str, object]:
        return {
            "manoeuvres": list(self.manoeuvres),
            "bootstrap": {
                "n_resamples": self.n_resamples,
                "confidence": self.confidence,
                "seed": self.seed,
                "unit": "manoeuvre and seed" if self.seeds else "manoeuvre",
                "seeds": dict(self.seeds),
            },
            "estimators": {
                name: {
                    agg: {kpi: iv.as_dict() for kpi, iv in by_kpi.items()}
                    for agg, by_kpi in by_agg.items()
                }
                for name, by_agg in self.aggregates.items()
            },
            "contrasts": dict(self.contrasts),
            "interactions": dict(self.interactions),
        }


def _group_best(agg: np.ndarray, rows: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """Lowest value over the group's rows per resample, and which row gave it (on agg (B, E))."""
    sub = agg[:, list(rows)]
    filled = np.where(np.isfinite(sub), sub, np.inf)
    which = np.argmin(filled, axis=1)
    best = np.take_along_axis(sub, which[:, None], axis=1)[:, 0]
    return best, which


SEED_COLUMN = "seed"


def seed_counts(seeds: pd.DataFrame | None) -> dict[str, int]:
    """How many seeds each estimator of a seed table (`summarise`'s ``seeds``) has."""
    if seeds is None or seeds.empty:
        return {}
    return {
        str(name): int(group[SEED_COLUMN].nunique())
        for name, group in seeds.groupby("estimator", sort=False)
    }


def at_seed(per_manoeuvre: pd.DataFrame, seeds: pd.DataFrame, index: int) -> pd.DataFrame:
    """The per-manoeuvre table with every estimator of the seed table replaced by its
    ``index``-th seed (in the order of its seed indices): the test set as if that seed had
    been shipped."""
    swapped = {}
    for name, group in seeds.groupby("estimator", sort=False):
        chosen = sorted(group[SEED_COLUMN].unique())[index]
        swapped[name] = group[group[SEED_COLUMN] == chosen].drop(columns=SEED_COLUMN)
    # the table's own order of estimators, so that the summary lists them as the shipped one
    parts = [
        swapped.get(name, rows) for name, rows in per_manoeuvre.groupby("estimator", sort=False)
    ]
    return pd.concat(parts, ignore_index=True)


def _seed_replicates(
    arrays: KpiArrays, seeds: pd.DataFrame | None, counts: np.ndarray, seed: int
) -> tuple[dict[str, np.ndarray], dict[str, int]]:
    """The (B, E) replicates of every aggregate; for an estimator of the seed table, column e
    of resample b is its seed drawn for b (`seed_draws`) on b's manoeuvres. Also how many seeds
    each such estimator has."""
    sizes = seed_counts(seeds)
    unknown = sorted(set(sizes) - set(arrays.estimators))
    if unknown:
        raise ValueError(f"seed rows of estimators not in the per-manoeuvre table: {unknown}")
    if not sizes:
        return _aggregate(arrays.values, counts), {}
    # one block of columns per estimator: its seeds, or its shipped row alone
    blocks: list[dict[str, np.ndarray]] = []
    offsets = []
    for name in arrays.estimators:
        offsets.append(sum(len(b["n"]) for b in blocks))
        if name not in sizes:
            e = arrays.estimators.index(name)
            blocks.append({c: v[e : e + 1] for c, v in arrays.values.items()})
            continue
        own = seeds[seeds["estimator"] == name]
        seeded = KpiArrays.from_table(own.assign(estimator=own[SEED_COLUMN].astype(str)))
        if set(seeded.manoeuvres) != set(arrays.manoeuvres):
            raise ValueError(f"the seeds of '{name}' were not scored on the same manoeuvres")
        order = [seeded.manoeuvres.index(m) for m in arrays.manoeuvres]
        by_index = sorted(range(len(seeded.estimators)), key=lambda i: int(seeded.estimators[i]))
        blocks.append({c: v[by_index][:, order] for c, v in seeded.values.items()})
    values = {c: np.concatenate([b[c] for b in blocks]) for c in PER_MANOEUVRE_COLUMNS}
    every = _aggregate(values, counts)
    seeded_names = [n for n in arrays.estimators if n in sizes]
    draws = seed_draws([sizes[n] for n in seeded_names], counts.shape[0], seed)
    columns = np.tile(np.array(offsets), (counts.shape[0], 1))
    for j, name in enumerate(seeded_names):
        e = arrays.estimators.index(name)
        columns[:, e] += draws[:, j]
    rows = np.arange(counts.shape[0])[:, None]
    return {key: reps[rows, columns] for key, reps in every.items()}, sizes


def summarise(
    per_manoeuvre: pd.DataFrame,
    contrasts: Sequence[Contrast] | None = None,
    interactions: Sequence[Interaction] | None = None,
    *,
    n_resamples: int,
    confidence: float = 0.95,
    seed: int = 0,
    power: float = 0.8,
    seeds: pd.DataFrame | None = None,
) -> KpiSummary:
    """Aggregates, bootstrap intervals and paired contrasts from the per-manoeuvre table.

    ``seeds``: per-manoeuvre rows (the table's schema plus a ``seed`` column) of every seed
    some estimators of the table were retrained with; each resample then draws one seed per
    such estimator (the two-level bootstrap of the module's docstring), while the point
    estimates stay the table's (the shipped model's).

    Contrast numbers are ``diff`` = candidate - baseline in degrees (negative: the candidate
    is better) and ``improvement_pct`` = (baseline - candidate) / baseline * 100, the form of
    the percentages in the paper's section 4.3. Interactions are differences of two contrasts'
    improvement_pct, in percentage points, e.g. how much more tyre forces help the EKF than
    the UKF. Each contrast and interaction also carries ``mde_pct``: the smallest true
    improvement (or difference, in points) that this test set detects with probability
    ``power`` at the intervals' confidence, (z_conf + z_power) * the bootstrap standard error.
    """
    arrays = KpiArrays.from_table(per_manoeuvre)
    if contrasts is None:
        contrasts = paper_contrasts(arrays.estimators)
    detectable = z_value(confidence) + z_value(2.0 * power - 1.0)
    point = _aggregate(arrays.values, np.ones((1, len(arrays.manoeuvres))))
    counts = bootstrap_counts(len(arrays.manoeuvres), n_resamples, seed)
    reps, sizes = _seed_replicates(arrays, seeds, counts, seed)

    aggregates: dict[str, dict[str, dict[str, Interval]]] = {}
    for e, name in enumerate(arrays.estimators):
        aggregates[name] = {
            agg: {
                kpi: _interval(point[f"{agg}.{kpi}"][0, e], reps[f"{agg}.{kpi}"][:, e], confidence)
                for kpi in KPIS
            }
            for agg in AGGREGATES
        }

    row = {name: i for i, name in enumerate(arrays.estimators)}
    # (contrast, aggregate, kpi) -> improvement_pct's point and replicates, kept for the
    # interactions and the claims' p-values
    pct_points: dict[tuple[str, str, str], float] = {}
    replicates: dict[tuple[str, str, str], np.ndarray] = {}
    contrast_out: dict[str, dict[str, object]] = {}
    for contrast in contrasts:
        unknown = [n for n in (*contrast.candidate, *contrast.baseline) if n not in row]
        if unknown:
            raise ValueError(f"contrast '{contrast.name}': estimators not scored: {unknown}")
        cand_rows = [row[n] for n in contrast.candidate]
        base_rows = [row[n] for n in contrast.baseline]
        entry: dict[str, object] = {
            "candidate_group": list(contrast.candidate),
            "baseline_group": list(contrast.baseline),
        }
        for agg in AGGREGATES:
            by_kpi = {}
            for kpi in KPIS:
                key = f"{agg}.{kpi}"
                cand_pt, cand_which = _group_best(point[key], cand_rows)
                base_pt, base_which = _group_best(point[key], base_rows)
                cand_rep, _ = _group_best(reps[key], cand_rows)
                base_rep, _ = _group_best(reps[key], base_rows)
                with np.errstate(invalid="ignore", divide="ignore"):
                    pct_pt = 100.0 * (base_pt[0] - cand_pt[0]) / base_pt[0]
                    pct_rep = 100.0 * (base_rep - cand_rep) / base_rep
                diff = _interval(cand_pt[0] - base_pt[0], cand_rep - base_rep, confidence)
                pct_points[(contrast.name, agg, kpi)] = float(pct_pt)
                replicates[(contrast.name, agg, kpi)] = pct_rep
                by_kpi[kpi] = {
                    "candidate": contrast.candidate[int(cand_which[0])],
                    "baseline": contrast.baseline[int(base_which[0])],
                    "candidate_value": float(cand_pt[0]),
                    "baseline_value": float(base_pt[0]),
                    "diff": diff.as_dict(),
                    "improvement_pct": _interval(pct_pt, pct_rep, confidence).as_dict(),
                    "mde_pct": minimum_detectable(pct_rep, detectable),
                }
            entry[agg] = by_kpi
        contrast_out[contrast.name] = entry

    interaction_out: dict[str, dict[str, object]] = {}
    for interaction in interactions if interactions is not None else paper_interactions():
        if not all(
            (c, "mean", "rmse") in pct_points for c in (interaction.first, interaction.second)
        ):
            continue
        entry = {"first": interaction.first, "second": interaction.second}
        for agg in AGGREGATES:
            by_kpi = {}
            for kpi in KPIS:
                first_pt, first_rep = (
                    pct_points[(interaction.first, agg, kpi)],
                    replicates[(interaction.first, agg, kpi)],
                )
                second_pt, second_rep = (
                    pct_points[(interaction.second, agg, kpi)],
                    replicates[(interaction.second, agg, kpi)],
                )
                replicates[(interaction.name, agg, kpi)] = first_rep - second_rep
                by_kpi[kpi] = {
                    **_interval(first_pt - second_pt, first_rep - second_rep, confidence).as_dict(),
                    "mde_pct": minimum_detectable(first_rep - second_rep, detectable),
                }
            entry[agg] = by_kpi
        interaction_out[interaction.name] = entry

    return KpiSummary(
        arrays.estimators,
        arrays.manoeuvres,
        aggregates,
        contrast_out,
        interaction_out,
        n_resamples,
        confidence,
        seed,
        sizes,
        replicates,
    )


def power_table(summary: KpiSummary, power: float) -> dict[str, Any]:
    """Per contrast and interaction: n test manoeuvres and the minimum detectable improvement
    (%, or points for interactions) of each KPI's mean over manoeuvres, at `power`."""
    n = len(summary.manoeuvres)

    def entry(by_kpi: Mapping[str, Mapping[str, float]]) -> dict[str, Any]:
        return {
            "n": n,
            "mde_pct": {k: by_kpi[k].get("mde_pct", float("nan")) for k in KPIS},
        }

    return {
        "power": power,
        "confidence": summary.confidence,
        "unit": "percent of the baseline's KPI (interactions: percentage points)",
        "contrasts": {name: entry(c["mean"]) for name, c in summary.contrasts.items()},
        "interactions": {name: entry(c["mean"]) for name, c in summary.interactions.items()},
    }
