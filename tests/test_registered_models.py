"""Which versions an evaluation registers, under which registered model, and which one is
the challenger: one model per input signature and protocol, the challenger chosen on the
stages' validation KPIs, never on the test set."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pipeline import results
from pipeline.estimators import catalogue


def _evaluation(test_rmse: dict[str, float], models: Path) -> results.Evaluation:
    """An evaluation of these estimators with these test RMSEs (as metrics.json)."""
    rows = tuple(
        results.EstimatorResult(
            name, {}, {f"{results.KPI}rmse": rmse}, {}, catalogue.entry(name).model_path(models)
        )
        for name, rmse in test_rmse.items()
    )
    return results.Evaluation("digest", "abc1234", "c1", {}, {}, rows)


def _write(path: Path, blob: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(blob))


def test_each_signature_and_protocol_is_its_own_registered_model():
    assert results.registered_model_name("ekf", "zero_phase") == "sideslip-imu-zero_phase"
    assert results.registered_model_name("rnn_tyre", "causal") == "sideslip-imu_tyre-causal"
    assert len(set(results.registered_model_names())) == 4
    with pytest.raises(ValueError, match="protocol"):
        results.registered_model_name("ekf", "offline")


def test_entries_cover_both_protocols_and_the_challenger_is_chosen_on_validation(tmp_path):
    reports, models = tmp_path / "reports", tmp_path / "models"
    names = ["ekf", "ffnn", "hybrid", "ffnn_tyre"]
    for name in names:
        for base in (models, models / "causal"):
            path = catalogue.entry(name).model_path(base)
            path.mkdir(parents=True) if path.suffix != ".json" else _write(path, {})
    # the test set says ekf is best; validation says ffnn (zero-phase) and hybrid (causal)
    _write(reports / "causal_eval/metrics.json", {n: {"rmse": 0.3} for n in names})
    _write(reports / "tuning/ekf.json", {"validation": {"rmse": 0.25}})
    _write(reports / "search/ffnn.json", {"val_kpis_deg": {"rmse": 0.15}})
    _write(reports / "causal/ffnn.json", {"val_kpis_deg": {"rmse": 0.22}})
    _write(
        reports / "hybrid/hybrid.json",
        {"choice": "a", "val_scores": {"a": {"rmse": 0.18}, "b": {"rmse": 0.01}}},
    )
    _write(reports / "causal/hybrid.json", {"val_kpis_deg": {"rmse": 0.2}})
    test_rmse = {n: 0.1 if n == "ekf" else 0.3 for n in names}
    evaluation = _evaluation(test_rmse, models)
    entries = results.model_entries(evaluation, reports, models)
    got = {(e.estimator, e.protocol): e for e in entries}
    assert set(got) == {(n, p) for n in names for p in results.PROTOCOLS}
    # the filters are causal under both protocols: one model file
    assert got[("ekf", "causal")].model_path == got[("ekf", "zero_phase")].model_path
    assert got[("ffnn", "causal")].model_path == models / "causal/networks/ffnn"
    assert got[("hybrid", "zero_phase")].validation_rmse == 0.18  # its chosen candidate's
    assert got[("ffnn_tyre", "zero_phase")].validation_rmse is None  # no report: not eligible
    chosen = {k: (e.estimator, e.protocol) for k, e in results.challengers(entries).items()}
    assert chosen == {
        "sideslip-imu-zero_phase": ("ffnn", "zero_phase"),
        "sideslip-imu-causal": ("hybrid", "causal"),
    }
    card = results.model_card(got[("ffnn", "causal")], "c1", "abc1234", ["vx", "ay"])
    assert "Protocol: causal (deployable" in card and "vx [m/s], ay [m/s^2]" in card
    assert "validation RMSE 0.220 deg" in card


def test_the_reports_digest_follows_the_git_tracked_reports_only(tmp_path):
    _write(tmp_path / "metrics.json", {"ekf": {"rmse": 0.2}})
    before = results.reports_digest(tmp_path)
    _write(tmp_path / "search/timings/ffnn.json", {"seconds": 12.0})  # not a digested report
    assert results.reports_digest(tmp_path) == before
    _write(tmp_path / "causal_eval/metrics.json", {"ekf": {"rmse": 0.2}})
    assert results.reports_digest(tmp_path) != before
