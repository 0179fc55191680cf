"""The two-level bootstrap (manoeuvres and seeds), the claims' verdicts seed by seed, the
bootstrap p-values and the family-wise (Holm) adjustment of findings.md."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from pipeline import contrasts, kpi, metrics
from pipeline.reporting import claims, findings

N_MANOEUVRES = 40
BETTER = claims.Claim("FFNN beats the EKF", "ffnn vs ekf", metrics.KPIS, "better")
CONTRAST = [contrasts.Contrast("ffnn vs ekf", ("ffnn",), ("ekf",))]


def _rows(name: str, errors: np.ndarray, seed: int | None = None) -> list[dict]:
    """Per-manoeuvre rows (evaluate's schema) whose four KPIs are fixed multiples of `errors`."""
    rows = []
    for i, e in enumerate(errors):
        row = {"estimator": name, "manoeuvre_id": f"m{i:02d}", "n": 100, "n_nl": 10}
        row |= {"rmse": e, "rmse_nl": 1.2 * e, "me": 3.0 * e, "me_nl": 3.3 * e}
        row |= {"n_invalid": 0, "bias": 0.0, "sse": 100 * e**2, "sse_nl": 10 * (1.2 * e) ** 2}
        if seed is not None:
            row[kpi.SEED_COLUMN] = seed
        rows.append(row)
    return rows


def _planted(seed_scales: list[float], shipped: int = 0, noise: float = 0.05):
    """An EKF and an FFNN with one seed per scale: that seed's error is scale x the EKF's on
    every manoeuvre, times a little independent noise; the shipped FFNN is seed `shipped`."""
    rng = np.random.default_rng(11)
    ekf = rng.uniform(0.2, 0.6, N_MANOEUVRES)
    seeds = [
        ekf * s * rng.normal(1.0, noise, N_MANOEUVRES) if noise else ekf * s for s in seed_scales
    ]
    table = pd.DataFrame(_rows("ekf", ekf) + _rows("ffnn", seeds[shipped]))
    seed_rows = pd.DataFrame([r for k, e in enumerate(seeds) for r in _rows("ffnn", e, k)])
    return table, seed_rows


def _summaries(table, seed_rows, n_resamples=2000):
    common = {"n_resamples": n_resamples, "seed": 3}
    manoeuvres_only = kpi.summarise(table, CONTRAST, [], **common)
    two_level = kpi.summarise(table, CONTRAST, [], **common, seeds=seed_rows)
    per_seed = [
        kpi.summarise(kpi.at_seed(table, seed_rows, s), CONTRAST, [], **common)
        for s in range(kpi.seed_counts(seed_rows)["ffnn"])
    ]
    return manoeuvres_only, two_level, per_seed


def _width(summary, kpi_name="rmse"):
    iv = summary.contrasts["ffnn vs ekf"]["mean"][kpi_name]["improvement_pct"]
    return iv["hi"] - iv["lo"]


def test_two_level_interval_is_wider_when_the_seeds_disagree_and_equal_when_identical():
    # five identical seeds: drawing one of them changes nothing, interval for interval
    same, seeds_same = _planted([0.8] * 5, noise=0.0)
    only, two, _ = _summaries(same, seeds_same)
    assert two.seeds == {"ffnn": 5} and not only.seeds
    assert two.as_dict()["contrasts"] == only.as_dict()["contrasts"]
    assert two.aggregates == only.aggregates
    assert two.as_dict()["bootstrap"]["unit"] == "manoeuvre and seed"
    # seeds 0.7 to 0.9 x the EKF: the seed is a second source of spread
    spread, seeds_spread = _planted([0.8, 0.7, 0.9, 0.75, 0.85])
    only, two, _ = _summaries(spread, seeds_spread)
    assert _width(two) > 1.5 * _width(only)
    # point estimates (metrics.json) stay the shipped network's
    assert two.metrics() == only.metrics()
    # the filter alone is resampled over manoeuvres with the same draws as before
    assert two.aggregates["ekf"] == only.aggregates["ekf"]


def test_a_difference_on_one_seed_of_five_is_not_decided_by_the_two_level_interval():
    # the shipped seed is 20 % better than the EKF, the four others are the EKF's equal (with
    # a 25 % noise per manoeuvre: neither better nor equivalent within 5 %)
    table, seed_rows = _planted([0.8, 1.0, 1.0, 1.0, 1.0], shipped=0, noise=0.25)
    only, two, per_seed = _summaries(table, seed_rows)
    on_shipped = claims.check_claims(only, claims=[BETTER])[0]
    assert on_shipped["overall"] == "holds"
    decided = claims.check_claims(two, claims=[BETTER], per_seed=per_seed)[0]
    assert decided["overall"] == "not decided"
    assert decided["seeds"] == {"ffnn": 5}
    # seed by seed: it holds on the shipped seed only
    assert [claims.verdict_word(w) for w in decided["seed_overall"]] == [
        "holds",
        *["not decided"] * 4,
    ]
    for row in decided["kpis"]:
        assert findings.seed_count_text(row["seed_verdicts"], 5) == (
            "holds on 1 of 5 seeds, not decided on 4"
        )
    # where every seed holds, the two-level interval decides too
    table, seed_rows = _planted([0.8, 0.75, 0.82, 0.78, 0.8])
    _, two, per_seed = _summaries(table, seed_rows)
    decided = claims.check_claims(two, claims=[BETTER], per_seed=per_seed)[0]
    assert decided["overall"] == "holds"
    assert findings.seed_count_text(decided["seed_overall"], 5) == "holds on 5 of 5 seeds"


def test_per_seed_tables_swap_in_each_seed_in_the_estimators_order():
    table, seed_rows = _planted([0.8, 0.6, 0.9], noise=0.0)
    assert kpi.seed_counts(seed_rows) == {"ffnn": 3}
    for s, scale in enumerate([0.8, 0.6, 0.9]):
        swapped = kpi.at_seed(table, seed_rows, s)
        assert list(dict.fromkeys(swapped["estimator"])) == ["ekf", "ffnn"]
        mean = kpi.summarise(swapped, [], [], n_resamples=1).metrics()
        assert mean["ffnn"]["rmse"] == pytest.approx(scale * mean["ekf"]["rmse"])
    with pytest.raises(ValueError, match="not in the per-manoeuvre table"):
        kpi.summarise(table[table["estimator"] == "ekf"], [], [], n_resamples=10, seeds=seed_rows)


def test_seed_draws_are_seeded_uniform_and_leave_the_manoeuvre_draws_alone():
    one = kpi.seed_draws([5, 3], 4000, seed=7)
    assert np.array_equal(one, kpi.seed_draws([5, 3], 4000, seed=7))
    assert not np.array_equal(one, kpi.seed_draws([5, 3], 4000, seed=8))
    assert set(one[:, 0]) == set(range(5)) and set(one[:, 1]) == set(range(3))
    assert np.bincount(one[:, 0]) / 4000 == pytest.approx([0.2] * 5, abs=0.03)
    # the manoeuvre draws are bootstrap_counts' own, as without seeds
    first = np.random.default_rng(7).integers(0, 10, size=(2, 10))
    counts = kpi.bootstrap_counts(10, 2, 7)
    assert counts[0].tolist() == np.bincount(first[0], minlength=10).tolist()


def test_pooled_maximum_error_over_drawn_manoeuvres_is_the_masked_maximum():
    rng = np.random.default_rng(2)
    v = rng.uniform(size=(5, 12))
    v[1, :4], v[2] = np.nan, np.nan
    drawn = kpi.bootstrap_counts(12, 300, 1) > 0
    masked = np.where(drawn[:, None, :] & np.isfinite(v)[None], v[None], -np.inf).max(axis=-1)
    expected = np.where(np.isfinite(masked), masked, np.nan)
    assert np.allclose(kpi._drawn_max(v, drawn), expected, equal_nan=True)


def test_bootstrap_p_values_are_the_duals_of_the_percentile_interval():
    rng = np.random.default_rng(4)
    for centre in (-6.0, -1.0, 0.5, 2.5, 7.0):
        reps = rng.normal(centre, 2.0, 4000)
        p = kpi.bootstrap_p_values(reps, margin=5.0)
        iv = kpi._interval(centre, reps, 0.95)
        excludes_zero = iv.lo > 0 or iv.hi < 0
        assert (p["zero"] <= 0.05) == excludes_zero
        assert (p["within"] <= 0.05) == (-5.0 <= iv.lo and iv.hi <= 5.0)
        assert (p["outside"] <= 0.05) == (iv.lo > 5.0 or iv.hi < -5.0)
    # all replicates on one side: the smallest p, 2 / (B + 1), never 0
    assert kpi.bootstrap_p_values(np.full(999, 3.0), 1.0)["zero"] == pytest.approx(2 / 1000)
    assert np.isnan(kpi.bootstrap_p_values(np.array([np.nan]), 1.0)["zero"])


def test_holm_matches_the_textbook():
    # Holm (1979) on four p-values: sorted 0.005, 0.01, 0.03, 0.04 times 4, 3, 2, 1, made
    # non-decreasing: 0.02, 0.03, 0.06, 0.06; at 0.05 the two smallest are rejected
    adjusted = claims.holm([0.01, 0.04, 0.03, 0.005])
    assert adjusted == pytest.approx([0.03, 0.06, 0.06, 0.02])
    assert [p <= 0.05 for p in adjusted] == [True, False, False, True]
    # a decision not made stays out of the family (m = 2 here)
    assert claims.holm([0.02, float("nan"), 0.04]) == pytest.approx(
        [0.04, np.nan, 0.04], nan_ok=True
    )


def _result(direction: str, values_p: list[tuple[float, float, str]]) -> dict:
    rows = [
        {"kpi": k, "pct": {"value": v, "lo": v - 1, "hi": v + 1}, "verdict": w, "p": p}
        for k, (v, p, w) in zip(metrics.KPIS, values_p, strict=False)
    ]
    return {
        "claim": "c",
        "source": "s",
        "direction": direction,
        "kpis": rows,
        "overall": claims._overall([r["verdict"] for r in rows], metrics.KPIS),
    }


def test_family_wise_adjustment_demotes_what_holm_rejects_in_the_groups_words():
    paper = _result("better", [(8.0, 0.01, "holds"), (9.0, 0.04, "holds")])
    worse = _result("worse", [(-7.0, 0.03, "holds")])
    control = _result("better", [(-6.0, 0.005, "reversed")])
    (p, w, c), m = claims.family_wise(
        [[paper], [worse], [control]],
        0.05,
        leans=[claims.PAPER_LEANS, claims.PAPER_LEANS, claims.CONTROL_LEANS],
    )
    assert m == 4
    assert [r["verdict"] for r in p[0]["kpis"]] == [
        "holds",
        "not decided (leans the paper's direction)",
    ]
    assert p[0]["overall"] == "holds on rmse; not decided on rmse_nl"
    assert p[0]["unadjusted_overall"] == "holds"
    assert w[0]["kpis"][0]["verdict"] == "not decided (leans the paper's direction)"
    assert w[0]["kpis"][0]["unadjusted"] == "holds"
    assert c[0]["kpis"][0]["verdict"] == "reversed"
    assert [r["p_holm"] for r in p[0]["kpis"]] == pytest.approx([0.03, 0.06])
    # a demoted control leans in evidence's own words for its verdicts
    demoted = _result("better", [(-6.0, 0.04, "reversed"), (6.0, 0.04, "holds")])
    (c,), _ = claims.family_wise([[demoted]], 0.01, leans=[claims.CONTROL_LEANS])
    assert c[0]["kpis"][0]["verdict"] == "not decided (leans towards the control)"
    assert c[0]["kpis"][1]["verdict"] == "not decided (leans towards the hybrid)"
    # a close claim undecided after adjustment says where its point estimate lies
    close = _result("close", [(2.0, 0.04, "holds")])
    (c,), _ = claims.family_wise([[close]], 0.01)
    assert c[0]["kpis"][0]["verdict"] == "not decided (point estimate within +-5 %)"


def test_a_claims_lean_is_worded_in_its_callers_words_on_every_seed_too():
    table, seed_rows = _planted([0.8, 1.0, 1.0, 1.0, 1.0], noise=0.25)
    _, two, per_seed = _summaries(table, seed_rows, n_resamples=2000)
    claim = claims.Claim("FFNN beats the EKF", "ffnn vs ekf", ("rmse",), "better")
    paper = claims.check_claims(two, claims=[claim], per_seed=per_seed)[0]
    own = claims.check_claims(two, claims=[claim], per_seed=per_seed, leans=claims.CONTROL_LEANS)[0]
    assert paper["kpis"][0]["verdict"] == "not decided (leans the paper's direction)"
    assert own["kpis"][0]["verdict"] == "not decided (leans towards the hybrid)"
    on_seeds = paper["kpis"][0]["seed_verdicts"]
    assert {
        "not decided (leans the paper's direction)",
        "not decided (leans against the paper)",
    } <= set(on_seeds)
    assert own["kpis"][0]["seed_verdicts"] == [
        v.replace("the paper's direction", "towards the hybrid").replace(
            "against the paper", "towards the control"
        )
        for v in on_seeds
    ]


def test_findings_lines_say_the_adjusted_verdict_the_seeds_and_the_protocol():
    table, seed_rows = _planted([0.8, 1.0, 1.0, 1.0, 1.0], noise=0.25)
    _, two, per_seed = _summaries(table, seed_rows, n_resamples=10000)
    claim = claims.Claim("FFNN beats the EKF", "ffnn vs ekf", ("rmse",), "better")
    decided = claims.check_claims(two, claims=[claim], per_seed=per_seed)
    (results,), m = claims.family_wise([decided], 0.05)
    lines = findings._claim_lines(1, results[0], m, findings.CAUSAL)
    assert lines[0] == "## 1. FFNN beats the EKF: **not decided**"
    assert lines[2] == (
        "Family-wise adjusted (Holm, m = 1): not decided; unadjusted: not decided. Seeds "
        "(FFNN 5; resampled in the intervals): holds on 1 of 5 seeds, not decided on 4. "
        f"Decided under {findings.PROTOCOLS[findings.CAUSAL]}."
    )
    # on a KPI's line the unadjusted verdict only where it differs
    assert lines[4].endswith(
        ": not decided (leans the paper's direction) (holds on 1 of 5 seeds, not decided on 4)"
    )
    assert "; p " in lines[4] and ", Holm p " in lines[4]
    # the shipped seed alone (its smallest p 2 / 2001), adjusted with 99 other decisions
    only = kpi.summarise(table, [CONTRAST[0]], [], n_resamples=2000, seed=3)
    decided = claims.check_claims(only, claims=[claim])
    ballast = [_result("better", [(0.0, 0.9, "not decided (leans against the paper)")])] * 99
    (results, _), m = claims.family_wise([decided, ballast], 0.05)
    assert m == 100
    text = findings._claim_lines(1, results[0], m)[4]
    assert text.endswith(": not decided (leans the paper's direction) (unadjusted: holds)")
