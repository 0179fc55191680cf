import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from pipeline import kpi, scoring
from pipeline.estimators.registry import NOT_APPLICABLE_FILE, NotApplicableError, load_estimator
from pipeline.evaluate.budget import budget_lines, wall_clock_caps
from pipeline.evaluate.run import evaluate_estimators
from pipeline.evaluate.settings import EvaluateSettings
from pipeline.metrics import KPIS
from pipeline.schema import DT, NO_TYRE_FORCES, WHEEL_FORCES, Manoeuvre, tyre_forces_missing
from pipeline.settings import SettingsError, from_params
from tests.repo_params import repo_section


class OffsetEstimator:
    """Test double of the estimator protocol: beta_hat = beta + a known offset (deg)."""

    def __init__(self, name: str, offset_deg: float, needs_tyre_forces: bool = False) -> None:
        self.name = name
        self.offset = np.radians(offset_deg)
        self.needs_tyre_forces = needs_tyre_forces

    def predict(self, frame: pd.DataFrame) -> pd.DataFrame:
        n = len(frame)
        return pd.DataFrame(
            {"beta_hat": frame["beta"].to_numpy() + self.offset, "beta_std": np.full(n, 0.01)}
        )


def manoeuvre(manoeuvre_id: str, type_: str, n: int = 300, ay_peak: float = 6.0) -> Manoeuvre:
    shape = np.sin(np.pi * np.arange(n) / (n - 1))
    data = {
        "t": np.arange(n) * DT,
        "vx": np.full(n, 20.0),
        "ax": np.zeros(n),
        "ay": ay_peak * shape,
        "yaw_rate": 0.3 * shape,
        "delta": 0.05 * shape,
        **{c: 1000.0 * shape for c in WHEEL_FORCES},
        "beta": np.radians(3.0) * shape,
    }
    return Manoeuvre(manoeuvre_id, type_, False, pd.DataFrame(data))


def test_evaluate_scores_every_estimator_on_every_manoeuvre():
    manoeuvres = [manoeuvre("a", "j_turn"), manoeuvre("b", "slalom", ay_peak=2.0)]
    estimators = {"ekf": OffsetEstimator("ekf", 0.5), "ukf": OffsetEstimator("ukf", -0.25)}
    result = scoring.run_estimators(estimators, manoeuvres, 4.0, progress=False)
    table = result.per_manoeuvre
    assert list(table["estimator"]) == ["ekf", "ekf", "ukf", "ukf"]
    assert list(table["manoeuvre_id"]) == ["a", "b", "a", "b"]
    ekf = table[table["estimator"] == "ekf"].set_index("manoeuvre_id")
    # a constant offset: every KPI equals it where it is defined
    assert ekf.loc["a", ["rmse", "rmse_nl", "me", "me_nl"]].tolist() == pytest.approx([0.5] * 4)
    # slalom b never reaches 4 m/s^2: no non-linear KPIs
    assert math.isnan(ekf.loc["b", "rmse_nl"]) and ekf.loc["b", "n_nl"] == 0
    prediction = result.predictions["ukf"]["a"]
    assert {"t", "beta", "ay", "beta_hat", "beta_std"} <= set(prediction.columns)
    summary = kpi.summarise(table, n_resamples=100, seed=0)
    assert summary.metrics()["ukf"]["rmse_nl"] == pytest.approx(0.25)
    json.dumps(summary.as_dict())  # the details file must serialise


def test_a_wrong_length_prediction_is_refused():
    class Short(OffsetEstimator):
        def predict(self, frame: pd.DataFrame) -> pd.DataFrame:
            return super().predict(frame).iloc[:-1]

    with pytest.raises(ValueError, match="expected 300 rows"):
        scoring.run_estimators(
            {"ekf": Short("ekf", 0.1)}, [manoeuvre("a", "j_turn")], 4.0, progress=False
        )


def test_an_estimator_failure_names_the_manoeuvre():
    class Broken(OffsetEstimator):
        def predict(self, frame: pd.DataFrame) -> pd.DataFrame:
            raise RuntimeError("diverged")

    with pytest.raises(RuntimeError, match="diverged") as info:
        scoring.run_estimators(
            {"ukf": Broken("ukf", 0.0)}, [manoeuvre("m7", "j_turn")], 4.0, progress=False
        )
    assert any("m7" in note for note in info.value.__notes__)


def test_load_available_skips_missing_models_and_tyre_variants_without_forces(tmp_path):
    loaded, skipped = scoring.load_available(["ekf", "ffnn_tyre"], tmp_path, NO_TYRE_FORCES)
    assert loaded == {}
    assert "no trained model" in skipped["ekf"]
    assert skipped["ffnn_tyre"].startswith(NO_TYRE_FORCES)


def test_load_available_reports_what_the_stage_found_not_applicable(tmp_path):
    reason = "not applicable: the data has no wheel-force channels"
    (tmp_path / "filters").mkdir()
    (tmp_path / "filters/ekf_tyre.json").write_text(json.dumps({"not_applicable": reason}))
    (tmp_path / "networks/rnn_tyre").mkdir(parents=True)
    (tmp_path / "networks/rnn_tyre" / NOT_APPLICABLE_FILE).write_text(
        json.dumps({"estimator": "rnn_tyre", "not_applicable": reason})
    )
    # even with forces on the test set, a variant its stage did not build is not applicable
    loaded, skipped = scoring.load_available(["ekf_tyre", "rnn_tyre"], tmp_path, None)
    assert loaded == {} and skipped == {"ekf_tyre": reason, "rnn_tyre": reason}
    with pytest.raises(NotApplicableError, match="not available in this project"):
        load_estimator("ekf_tyre", tmp_path)


def test_tyre_forces_missing_names_none_all_and_a_partial_campaign():
    with_forces = manoeuvre("a", "j_turn").data
    without = with_forces.drop(columns=list(WHEEL_FORCES))
    assert tyre_forces_missing({"train": [with_forces], "val": [with_forces]}) is None
    assert tyre_forces_missing({"train": [without], "val": [without]}) == NO_TYRE_FORCES
    partial = tyre_forces_missing({"train": [with_forces, without], "val": [without]})
    assert partial.startswith("not applicable") and "1 of 3" in partial
    assert "train 1 of 2, val 0 of 1" in partial


def test_stage_writes_every_report_and_one_mlflow_run_per_estimator(tmp_path, monkeypatch):
    """The evaluate stage end to end on a tiny dataset without tyre forces: real (untuned)
    filters and an untrained network, a tyre variant skipped with its reason."""
    import torch

    from pipeline.estimators.filter_config import FilterConfig
    from pipeline.estimators.filters import save_filter
    from pipeline.estimators.networks import (
        TrainedNetwork,
        build_module,
        fit_normalisation,
        paper_spec,
        save_network,
    )
    from pipeline.estimators.registry import model_path
    from pipeline.io.canonical import content_hash, write_dataset
    from stages import evaluate as stage

    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path / 'mlflow.db'}")
    types = ["j_turn", "j_turn", "slalom", "track_lap", "skidpad", "lane_change"]
    manoeuvres = [
        manoeuvre(f"m{i}", t, n=200 + 20 * i, ay_peak=2.0 + i) for i, t in enumerate(types)
    ]
    frames = {m.manoeuvre_id: m.data.drop(columns=list(WHEEL_FORCES)) for m in manoeuvres}
    manifest = pd.DataFrame(
        {
            "manoeuvre_id": list(frames),
            "type": types,
            "esc": [True, False, None, True, False, True],
            "source_file": [f"{i}.csv" for i in frames],
            "n_samples": [len(f) for f in frames.values()],
            "duration_s": [len(f) * DT for f in frames.values()],
            "content_hash": [content_hash(f) for f in frames.values()],
        }
    )
    write_dataset("data/clean", manifest, frames)
    (tmp_path / "data" / "split.json").write_text(
        json.dumps({"train": [], "val": [], "test": list(frames)})
    )
    for name in ("ekf", "ukf", "ekf_tyre"):
        save_filter(FilterConfig(name=name), model_path(name, "models"))
    spec = paper_spec("ffnn")
    spec.x_min, spec.x_max, spec.y_mean, spec.y_std = fit_normalisation(
        list(frames.values()), spec.inputs
    )
    save_network(TrainedNetwork(spec, build_module(spec)), model_path("ffnn", "models"))
    # the deployable protocol's ffnn: another network (the causal stages' rebuild)
    torch.manual_seed(11)
    save_network(TrainedNetwork(spec, build_module(spec)), model_path("ffnn", "models/causal"))

    params = {
        "seed": 3,
        "filter": {"mode": "zero_phase", "cutoff_hz": 5.0, "numtaps": 51, "window": "hamming"},
        "evaluate": {
            "estimators": ["ekf", "ekf_tyre", "ukf", "ffnn", "rnn"],
            "ay_nl": 4.0,
            "bootstrap_resamples": 100,
            "confidence": 0.95,
            "hist_bin_deg": 0.25,
            "interval_confidence": 0.95,
            "min_test_manoeuvres": 10,
            "equivalence_pct": 5.0,
            "power": 0.8,
            "workers": 1,
            "startup_s": 2.0,
        },
    }
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
    paths = ["--data", "data/clean", "--split", "data/split.json", "--models", "models"]
    causal = ["--causal", "models/causal", "--causal-reports", "reports/causal_eval"]
    stage.main([*paths, *causal, "--reports", "reports", "--params", "params.yaml"])

    metrics = json.loads((tmp_path / "reports" / "metrics.json").read_text())
    assert set(metrics) == {"ekf", "ukf", "ffnn"}
    assert all(set(v) == set(KPIS) for v in metrics.values())
    table = pd.read_csv(tmp_path / "reports" / "per_manoeuvre.csv")
    assert len(table) == 3 * len(frames)
    ekf = table[table["estimator"] == "ekf"]
    assert metrics["ekf"]["rmse"] == pytest.approx(ekf["rmse"].mean(), rel=1e-5)
    # m0 (ay peak 2) and m1 (ay peak 3) never reach 4 m/s^2: left out of the _nl mean
    assert metrics["ekf"]["rmse_nl"] == pytest.approx(ekf["rmse_nl"].iloc[2:].mean(), rel=1e-5)
    details = json.loads((tmp_path / "reports" / "kpi_details.json").read_text())
    assert details["skipped"]["ekf_tyre"] == f"{NO_TYRE_FORCES} (test set)"
    assert "no trained model" in details["skipped"]["rnn"]
    assert details["plots"]["manoeuvres"]["jturn"] in ("m0", "m1")
    tables = (tmp_path / "reports" / "kpi_tables.md").read_text()
    assert "## Table 1" in tables and "## Table 2" in tables
    findings = (tmp_path / "reports" / "findings.md").read_text()
    assert "UKF outperforms EKF" in findings
    assert "What these numbers rest on:" in findings and "- seed: 3" in findings
    # 6 test manoeuvres, fewer than evaluate.min_test_manoeuvres (10)
    assert "too few test manoeuvres" in findings.lower()
    verdicts = [line for line in findings.splitlines() if line.startswith(("## ", "- "))]
    assert not any(v.endswith(("holds", "holds**", "reversed")) for v in verdicts), verdicts
    assert all(
        r["overall"] in ("too few test manoeuvres", "not applicable", "not evaluated")
        for r in details["findings"]
    )
    for name in ("error_hist.csv", "jturn_limit.csv", "fig5.png", "fig8.png", "fig10.png"):
        assert (tmp_path / "reports" / "plots" / "evaluate" / name).exists()
    # the deployable protocol, scored in the same pool: the filters are the same estimators
    # (the same numbers), the ffnn is the causal stages' own, paired with the zero-phase one
    causal_metrics = json.loads((tmp_path / "reports/causal_eval/metrics.json").read_text())
    assert set(causal_metrics) == {"ekf", "ukf", "ffnn"}
    assert causal_metrics["ekf"] == metrics["ekf"] and causal_metrics["ukf"] == metrics["ukf"]
    assert causal_metrics["ffnn"]["rmse"] != metrics["ffnn"]["rmse"]
    protocol = json.loads((tmp_path / "reports/causal_eval/protocol.json").read_text())
    assert protocol["filters_unchanged"] == ["ekf", "ukf"]
    assert {r["estimator"] for r in protocol["changes"]} == {"ffnn"}
    change = next(r for r in protocol["changes"] if r["kpi"] == "rmse")
    assert change["causal_deg"] == pytest.approx(causal_metrics["ffnn"]["rmse"])
    assert change["zero_phase_deg"] == pytest.approx(metrics["ffnn"]["rmse"])
    assert "causal against zero-phase" in tables
    causal_findings = (tmp_path / "reports/causal_eval/findings.md").read_text()
    assert causal_findings.startswith("# Findings under the deployable (causal) protocol")

    # MLflow: evaluate logs nothing itself; log_results logs its reports, and a rerun on the
    # same files logs nothing new
    import mlflow

    from stages import log_results

    # this test's store: an earlier test in this process may have set another (evaluate itself
    # never touches MLflow, so nothing here set it)
    mlflow.set_tracking_uri(f"sqlite:///{tmp_path / 'mlflow.db'}")
    assert not mlflow.search_runs(experiment_names=["sideslip-pipeline"]).shape[0]
    # the stages' validation KPIs the challenger is chosen on (the test set plays no part)
    (tmp_path / "reports/tuning").mkdir()
    for name, rmse in (("ekf", 0.2), ("ukf", 0.1)):
        (tmp_path / f"reports/tuning/{name}.json").write_text(
            json.dumps({"validation": {"rmse": rmse}})
        )
    (tmp_path / "params.yaml").write_text(yaml.safe_dump({**params, "data": {"log_dir": "x/c1"}}))
    argv = ["--reports", "reports", "--models", "models", "--params", "params.yaml"]
    log_results.main(argv)
    runs = mlflow.search_runs(experiment_names=["sideslip-pipeline"])
    log_results.main(argv)
    assert len(mlflow.search_runs(experiment_names=["sideslip-pipeline"])) == len(runs)
    parent = runs[runs["tags.stage"] == "evaluation"]
    assert len(parent) == 1 and parent["tags.mlflow.runName"].iloc[0].endswith(" c1")
    children = runs[runs["tags.stage"] == "evaluate"]
    assert (children["tags.mlflow.parentRunId"] == parent["run_id"].iloc[0]).all()
    scored = children[
        children["tags.not_applicable"].isna() & children["tags.not_evaluated"].isna()
    ]
    assert sorted(scored["tags.estimator"]) == ["ekf", "ffnn", "ukf"]
    not_applicable = children[children["tags.not_applicable"].notna()]
    assert list(not_applicable["tags.estimator"]) == ["ekf_tyre"]
    assert not_applicable["tags.not_applicable"].iloc[0].startswith(NO_TYRE_FORCES)
    assert list(children[children["tags.not_evaluated"].notna()]["tags.estimator"]) == ["rnn"]
    ukf = scored[scored["tags.estimator"] == "ukf"].iloc[0]
    assert ukf["metrics.kpi/rmse"] == pytest.approx(metrics["ukf"]["rmse"])
    lo, hi = ukf["metrics.kpi_interval/rmse_lo"], ukf["metrics.kpi_interval/rmse_hi"]
    assert lo <= ukf["metrics.kpi/rmse"] <= hi
    assert 0 <= ukf["metrics.uncertainty/coverage"] <= 1
    assert ukf["params.family"] == "model-based" and ukf["params.measurements"] == "IMU"
    assert float(ukf["params.sigma_vy"]) == FilterConfig(name="ukf").sigma_vy
    ffnn = scored[scored["tags.estimator"] == "ffnn"].iloc[0]
    assert ffnn["params.family"] == "data-driven" and ffnn["params.n_layers"] == "2"
    artifacts = {
        a.path for a in mlflow.MlflowClient().list_artifacts(parent["run_id"].iloc[0], "reports")
    }
    assert {"reports/metrics.json", "reports/kpi_tables.md", "reports/evaluate"} <= artifacts
    # one registered model per signature and protocol; each version's KPIs belong to its
    # model and to the test set; challenger is the lowest validation RMSE, champion unmoved
    client = mlflow.MlflowClient()
    versions = client.search_model_versions("name = 'sideslip-imu-zero_phase'")
    assert sorted(v.tags["estimator"] for v in versions) == ["ekf", "ffnn", "ukf"]
    ukf_version = next(v for v in versions if v.tags["estimator"] == "ukf")
    ukf_version = client.get_model_version("sideslip-imu-zero_phase", ukf_version.version)
    model_id = ukf_version.tags["model_id"]
    assert ukf_version.source == f"models:/{model_id}"
    kpis = {m.key: m for m in mlflow.get_logged_model(model_id).metrics}
    assert kpis["kpi/rmse"].value == pytest.approx(metrics["ukf"]["rmse"])
    assert kpis["kpi/rmse"].dataset_name == "test set (c1)"
    assert ukf_version.tags["validation_rmse"] == "0.1"
    challenger = client.get_model_version_by_alias("sideslip-imu-zero_phase", "challenger")
    assert challenger.version == ukf_version.version
    with pytest.raises(Exception, match="champion"):
        client.get_model_version_by_alias("sideslip-imu-zero_phase", "champion")
    # the merge workflow's step: champion to the challenger of the checked-out reports
    from stages import promote

    assert promote.main(["--reports", "reports"]) == 0
    champion = client.get_model_version_by_alias("sideslip-imu-zero_phase", "champion")
    assert champion.version == ukf_version.version and champion.run_id in set(scored["run_id"])
    promote.main(["--rollback", "sideslip-imu-zero_phase", str(versions[-1].version)])
    rolled = client.get_model_version_by_alias("sideslip-imu-zero_phase", "champion")
    assert rolled.version == versions[-1].version


def evaluate_settings(**changes) -> EvaluateSettings:
    small = {"estimators": ["ekf", "ukf"], "bootstrap_resamples": 50, "min_test_manoeuvres": 10}
    section = repo_section("evaluate", **{**small, "workers": 1, **changes})
    return from_params(EvaluateSettings, section, "evaluate")


def test_evaluate_settings_are_read_strictly():
    settings = evaluate_settings(bootstrap_resamples=50.0)
    assert settings.estimators == ("ekf", "ukf") and settings.bootstrap_resamples == 50
    with pytest.raises(SettingsError, match="unknown estimator 'kalman'"):
        evaluate_settings(estimators=["ekf", "kalman"])
    with pytest.raises(SettingsError, match="evaluate.confidence"):
        evaluate_settings(confidence=95)
    with pytest.raises(SettingsError, match="evaluate.ay_nl. is missing"):
        from_params(EvaluateSettings, {"estimators": ["ekf"]}, "evaluate")


def test_evaluate_estimators_says_its_own_reports(tmp_path):
    """The library entry point on in-memory manoeuvres: what is available is scored, the rest
    is listed with its reason, and the result writes every report."""
    from pipeline.estimators.filter_config import FilterConfig
    from pipeline.estimators.filters import save_filter
    from pipeline.estimators.registry import model_path
    from pipeline.reporting.write import write_reports

    for name in ("ekf", "ukf"):
        save_filter(FilterConfig(name=name), model_path(name, tmp_path / "models"))
    manoeuvres = [manoeuvre(f"m{i}", "j_turn", ay_peak=a) for i, a in enumerate((3, 4.2, 5))]
    settings = evaluate_settings(estimators=["ekf", "ukf", "rnn"], ay_nl=4.5)
    result = evaluate_estimators(manoeuvres, tmp_path / "models", settings, 7, False)
    assert result.estimators == ("ekf", "ukf") and "no trained model" in result.skipped["rnn"]
    assert result.n_manoeuvres_nl == 1  # ay peaks 3, 4.2, 5: two reach 4, one reaches 4.5
    assert result.metrics() == result.summary.metrics()
    details = result.details(["plots/x.csv"])
    assert details["ay_nl"] == 4.5 and details["plots"]["files"] == ["plots/x.csv"]
    assert details["findings"][0]["overall"] == "too few test manoeuvres"
    assert "|ay| >= 4.5 m/s^2" in result.kpi_tables_markdown()
    assert "UKF outperforms EKF" in result.findings_markdown()
    written = write_reports(result, tmp_path / "reports")
    assert {p.name for p in written} == {
        "metrics.json",
        "uncertainty.json",
        "power.json",
        "metrics_powered.json",
        "seeds.json",
        "kpi_details.json",
        "kpi_tables.md",
        "findings.md",
        "per_manoeuvre.csv",
    }
    blob = json.loads((tmp_path / "reports" / "kpi_details.json").read_text())
    assert blob["plots"]["files"][0] == str(tmp_path / "reports/plots/evaluate/error_hist.csv")
    assert (tmp_path / "reports/plots/evaluate/fig5.png").exists()
    # no searched network, no seeds
    assert json.loads((tmp_path / "reports" / "seeds.json").read_text()) == {}
    assert json.loads((tmp_path / "reports/metrics_powered.json").read_text()) == {}
    assert json.loads((tmp_path / "reports/power.json").read_text())["powered_test"] is None

    # a held-out powered campaign: its own metrics, power and verdicts beside the test set's
    powered = [manoeuvre(f"pt_m{i}", "j_turn", ay_peak=a) for i, a in enumerate((3.5, 5, 6, 4.8))]
    result.powered = evaluate_estimators(
        powered, tmp_path / "models", settings, 7, False, draw_plots=False
    )
    assert result.powered.plots.outputs == {}
    write_reports(result, tmp_path / "reports")
    metrics_powered = json.loads((tmp_path / "reports/metrics_powered.json").read_text())
    assert metrics_powered == json.loads(json.dumps(result.powered.metrics()))
    assert metrics_powered["ekf"]["rmse"] != result.metrics()["ekf"]["rmse"]
    power = json.loads((tmp_path / "reports/power.json").read_text())
    assert power["powered_test"]["contrasts"]["ukf vs ekf"]["n"] == 4
    assert power["test"]["contrasts"]["ukf vs ekf"]["n"] == 3
    tables_md = (tmp_path / "reports/kpi_tables.md").read_text()
    assert "## The powered test campaign: 4 manoeuvres beside the test set's 3" in tables_md
    findings_md = (tmp_path / "reports/findings.md").read_text()
    assert "| claim | test set (3) | powered (4) |" in findings_md


def test_findings_state_what_the_numbers_rest_on():
    params = {
        "seed": 5,
        "data": {"simulate": ["proving_ground"], "log_dir": "data/raw/proving_ground"},
        "search": {"budget": "default"},
    }
    lines = budget_lines(params, 23, 115)
    assert lines[0].startswith("data: simulated campaign(s) proving_ground")
    assert "'default'" in lines[1] and "seed: 5" in lines
    assert lines[-2] == "test set: 23 manoeuvres; powered test campaign: 115 manoeuvres"
    assert lines[-1].startswith("reproducibility: every budget ran on its counts alone")
    own = {
        **params,
        "data": {"simulate": [], "log_dir": "logs/track"},
        "search": {"budget": "tiny", "budgets": {"tiny": {"ffnn": {"n_trials": 2, "seeds": 3}}}},
    }
    lines = budget_lines(own, 12, 0)
    assert lines[0] == "data: the logs in logs/track"
    assert lines[1].endswith("ffnn 2 trials, the champion retrained with 3 seeds")
    assert "with as many seeds as its search" in lines[2]
    assert lines[-2] == "test set: 12 manoeuvres"
    timed = {"budget": "default", "budgets": {"default": {"lstm": {"n_trials": 80, "seeds": 3}}}}
    timed["budgets"]["default"]["lstm"]["timeout_s"] = 60
    lines = budget_lines({**own, "search": timed, "causal": {"seeds": 2}}, 12, 0)
    assert lines[1].endswith("lstm 80 trials or 60 s, the champion retrained with 3 seeds")
    assert "with 2 seeds (params.yaml causal.seeds)" in lines[2]
    capped = {"rnn": ["the trials stopped at timeout_s = 60 s before n_trials"]}
    lines = budget_lines({**own, "search": timed}, 12, 0, capped)
    assert lines[-1] == (
        "reproducibility: NOT reproducible on another machine, a wall-clock cap ended "
        "rnn: the trials stopped at timeout_s = 60 s before n_trials"
    )


def test_the_wall_clock_caps_are_read_from_the_networks_specs(tmp_path) -> None:
    def spec(folder: Path, caps: list[str]) -> None:
        folder.mkdir(parents=True)
        (folder / "spec.json").write_text(json.dumps({"training": {"wall_clock_capped": caps}}))

    spec(tmp_path / "networks" / "ffnn", [])
    spec(tmp_path / "networks" / "rnn", ["final_max_s = 16 s stopped the champion's seeds 3"])
    spec(tmp_path / "causal" / "hybrids" / "hybrid" / "network", ["the trials stopped"])
    assert wall_clock_caps(tmp_path, ["ffnn", "rnn", "hybrid", "ekf"]) == {
        "rnn": ["final_max_s = 16 s stopped the champion's seeds 3"],
        "hybrid (causal)": ["the trials stopped"],
    }
