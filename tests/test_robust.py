"""Robust summaries: medians, paired wins with an exact sign test, means per manoeuvre type."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from pipeline import kpi, robust
from pipeline.reporting import robust_tables


def _table() -> pd.DataFrame:
    # ekf beats ukf on 5 slaloms by a little, ukf wins one j_turn by a lot: the mean says
    # ukf, the median and the win count say ekf
    rows = []
    errors = {
        "slalom": [(0.10, 0.11), (0.12, 0.13), (0.11, 0.12), (0.10, 0.115), (0.13, 0.14)],
        "j_turn": [(2.0, 0.5)],
    }
    i = 0
    for kind, pairs in errors.items():
        for ekf, ukf in pairs:
            for name, e in (("ekf", ekf), ("ukf", ukf)):
                rows.append(
                    {
                        "estimator": name,
                        "manoeuvre_id": f"{kind}_{i:03d}",
                        "type": kind,
                        "n": 100,
                        "n_nl": 50 if kind == "j_turn" else 0,
                        "n_invalid": 0,
                        "rmse": e,
                        "rmse_nl": e if kind == "j_turn" else np.nan,
                        "me": 3 * e,
                        "me_nl": 3 * e if kind == "j_turn" else np.nan,
                        "sse": np.radians(e) ** 2 * 100,
                        "sse_nl": np.radians(e) ** 2 * 50 if kind == "j_turn" else 0.0,
                        "bias": 0.0,
                    }
                )
            i += 1
    return pd.DataFrame(rows)


def test_median_and_wins_disagree_with_the_mean_when_one_manoeuvre_carries_it():
    table = _table()
    summary = kpi.summarise(table, n_resamples=50, seed=0)
    means = summary.metrics()
    assert means["ukf"]["rmse"] < means["ekf"]["rmse"]
    med = robust.medians(table)
    assert med["ekf"]["rmse"] == pytest.approx(np.median([0.10, 0.12, 0.11, 0.10, 0.13, 2.0]))
    assert med["ekf"]["rmse"] < med["ukf"]["rmse"]
    wins = {(w.contrast, w.kpi): w for w in robust.paired_wins(table, summary)}
    w = wins[("ukf vs ekf", "rmse")]
    assert (w.candidate, w.baseline, w.wins, w.losses, w.n) == ("ukf", "ekf", 1, 5, 6)
    # exact two-sided binomial: P(X <= 1) + P(X >= 5) for n = 6 is 14 / 64
    assert w.p_value == pytest.approx(14 / 64)
    # rmse_nl exists on the one j_turn only
    assert wins[("ukf vs ekf", "rmse_nl")].n == 1


def test_per_type_means_and_counts():
    table = robust.per_type(_table(), "rmse")
    assert table.loc["slalom", "n"] == 5 and table.loc["j_turn", "n"] == 1
    assert table.loc["slalom", "ekf"] == pytest.approx(np.mean([0.10, 0.12, 0.11, 0.10, 0.13]))
    assert table.loc["j_turn", "ukf"] == pytest.approx(0.5)


def test_sign_test_without_decided_pairs_is_nan():
    assert np.isnan(robust.sign_test(0, 0))
    assert robust.sign_test(3, 3) == pytest.approx(1.0)


def test_robust_tables_are_in_the_markdown():
    table = _table()
    summary = kpi.summarise(table, n_resamples=50, seed=0)
    text = robust_tables.robust_tables_markdown(table, summary)
    assert "## Robust summaries: median over manoeuvres" in text
    assert "| ukf vs ekf | RMSE | UKF vs EKF | 1 | 5 | 6 | 0.219 |" in text
    assert "| slalom | 5 |" in text and "| j_turn | 1 |" in text
