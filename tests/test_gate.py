"""The regression gate passes equal or better metrics and fails worse or missing ones."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from pipeline.gate import GateSettings, compare, markdown_table

REPO = Path(__file__).resolve().parents[1]
BASE = {"ekf": {"rmse": 0.40, "me": 1.30}, "ukf": {"rmse": 0.38, "me": 1.10}}


def _settings(**changes: float) -> GateSettings:
    """params.yaml's gate section with `changes`."""
    from pipeline.settings import from_params

    section = yaml.safe_load((REPO / "params.yaml").read_text())["gate"]
    return from_params(GateSettings, {**section, **changes}, "gate")


def test_within_tolerance_passes():
    current = {"ekf": {"rmse": 0.42, "me": 1.29}, "ukf": {"rmse": 0.30, "me": 1.0}}
    rows = compare(current, BASE, _settings(relative=0.05, absolute=0.0))
    assert not any(r.regressed for r in rows)


def test_worse_beyond_tolerance_fails_and_table_says_which():
    current = {"ekf": {"rmse": 0.43, "me": 1.30}, "ukf": {"rmse": 0.38, "me": 1.10}}
    rows = compare(current, BASE, _settings(relative=0.05, absolute=0.0))
    assert [(r.estimator, r.kpi) for r in rows if r.regressed] == [("ekf", "rmse")]
    table = markdown_table(rows)
    assert "| ekf | rmse | 0.4000 | 0.4300 | +0.0300 | 0.4200 | REGRESSED |" in table


def test_missing_estimator_or_nan_is_a_regression():
    rows = compare(
        {"ekf": {"rmse": float("nan"), "me": 1.3}}, BASE, _settings(relative=0.05, absolute=0.01)
    )
    regressed = {(r.estimator, r.kpi) for r in rows if r.regressed}
    assert regressed == {("ekf", "rmse"), ("ukf", "rmse"), ("ukf", "me")}


def test_new_estimator_is_not_a_regression():
    rows = compare({**BASE, "rnn": {"rmse": 0.3}}, BASE, _settings(relative=0.05, absolute=0.01))
    assert not any(r.regressed for r in rows)
    assert any(r.estimator == "rnn" and r.baseline is None for r in rows)


def test_tolerance_is_read_strictly():
    from pipeline.settings import SettingsError, from_params

    assert _settings(absolute=0.02).absolute == 0.02
    with pytest.raises(SettingsError, match="gate.absolute"):
        from_params(GateSettings, {"relative": 0.05}, "gate")
    with pytest.raises(SettingsError, match="gate.relative"):
        _settings(relative=-1.0)
    with pytest.raises(SettingsError, match="gate.confidence"):
        _settings(confidence=1.0)


@pytest.mark.parametrize("worse,code", [(False, 0), (True, 1)])
def test_gate_command_exit_code(tmp_path, worse, code):
    (tmp_path / "reports").mkdir()
    current = {
        k: {m: v * (1.5 if worse else 1.0) for m, v in kpis.items()} for k, kpis in BASE.items()
    }
    (tmp_path / "reports/metrics.json").write_text(json.dumps(current))
    (tmp_path / "baseline.json").write_text(json.dumps(BASE))
    (tmp_path / "params.yaml").write_text((REPO / "params.yaml").read_text())
    proc = subprocess.run(
        [sys.executable, "-m", "stages.gate", "--baseline", "baseline.json"],
        cwd=tmp_path,
        env={**os.environ, "PYTHONPATH": str(REPO)},
        capture_output=True,
        text=True,
    )
    assert proc.returncode == code, proc.stderr
    assert "| estimator | KPI |" in proc.stdout
    assert ("REGRESSED" in proc.stdout) == worse


# --- the paired gate: candidate and champion on the same test manoeuvres ---------------------

N_MANOEUVRES, N_SAMPLES = 23, 300


def _campaign(draw: int):
    """Reference beta and ay of the test manoeuvres and a function that draws one more training
    of one configuration: its errors (rad) on every manoeuvre are a share common to every
    training (what the data makes hard), a share of its own, and an overall level that moves
    from seed to seed by 5.6 % (the ffnn's seeds' RMSE, reports/seeds.json at ec2bd01)."""
    rng = np.random.default_rng(draw)
    t = np.linspace(0.0, 6.0, N_SAMPLES)
    ay = rng.uniform(2.0, 8.0, (N_MANOEUVRES, 1)) * np.sin(t)[None, :]
    beta = np.radians(0.4) * ay / 8.0
    hardness = rng.uniform(0.08, 0.25, (N_MANOEUVRES, 1))
    common = rng.standard_normal((N_MANOEUVRES, N_SAMPLES)) * np.radians(hardness)

    def retrain() -> np.ndarray:
        level = 1.0 + 0.056 * rng.standard_normal()
        return level * (common + rng.standard_normal(common.shape) * np.radians(0.08))

    def table(errors: np.ndarray) -> pd.DataFrame:
        from pipeline import metrics

        rows = []
        for m in range(N_MANOEUVRES):
            values = metrics.manoeuvre_kpis(beta[m], beta[m] + errors[m], ay[m], 4.0)
            rows.append({"estimator": "ffnn", "manoeuvre_id": f"m{m:02d}", **values})
        return pd.DataFrame(rows)

    return retrain, table


def _seeds_report(tables: list[pd.DataFrame]) -> dict:
    from pipeline import metrics

    seeds = {str(k): {c: float(t[c].mean()) for c in metrics.KPIS} for k, t in enumerate(tables)}
    return {"ffnn": {"seeds": seeds}}


def test_a_retrain_with_another_seed_passes_and_a_planted_20pct_regression_fails():
    """Over 16 simulated test campaigns: a sixth seed of the champion's configuration never
    fails the gate, and the champion's own errors made 20 % larger fail it on most. Not on all:
    the margin comes from five seeds, whose std is itself uncertain (a 95 % range of 0.35 to
    1.67 times the true one), so on some campaigns the measured noise is as large as the
    regression (13 of 16 detected here, 31 of 40 over 40 campaigns; 1 false alarm in 40)."""
    from pipeline.gate import RetrainNoise, paired_gate

    settings = _settings()
    false_alarms, detected = [], []
    for draw in range(16):
        retrain, table = _campaign(draw)
        seeds = [retrain() for _ in range(5)]
        champion = table(seeds[0])
        noise = RetrainNoise.from_seeds(_seeds_report([table(e) for e in seeds]))
        another_seed = paired_gate(table(retrain()), champion, noise, settings)
        false_alarms += [(draw, r.kpi) for r in another_seed if r.regressed]
        rows = {r.kpi: r for r in paired_gate(table(1.2 * seeds[0]), champion, noise, settings)}
        assert rows["rmse"].n_manoeuvres == N_MANOEUVRES
        assert rows["rmse"].noise_source == "its seeds"
        assert rows["rmse"].margin >= settings.absolute
        if rows["rmse"].regressed:
            detected.append(draw)
            # where the margin was small enough to see it, every paired interval agreed
            assert rows["rmse_nl"].regressed, rows["rmse_nl"]
    assert false_alarms == []
    assert len(detected) >= 12, detected


def test_the_margin_is_the_seed_noise_or_the_floor_and_says_which():
    from pipeline import metrics
    from pipeline.gate import RetrainNoise

    seeds = {"ffnn": {"seeds": {"0": {"rmse": 0.15}, "1": {"rmse": 0.17}, "2": {"rmse": 0.16}}}}
    noise = RetrainNoise.from_seeds(seeds, rerun=0.0, proxies={"hybrid": ["ffnn"]})
    settings = _settings(absolute=0.01, confidence=0.95)
    expected = metrics.z_value(0.95) * np.sqrt(2.0) * 0.01  # std of 0.15, 0.16, 0.17 is 0.01
    margin, source = noise.margin("ffnn", "rmse", settings)
    assert margin == pytest.approx(expected) and source == "its seeds"
    assert noise.margin("hybrid", "rmse", settings) == (pytest.approx(expected), "ffnn's seeds")
    # a filter retunes to the same bits on the same data: the floor, or a measured rerun gap
    assert noise.margin("ekf", "rmse", settings)[0] == 0.01
    assert RetrainNoise.from_seeds(seeds, rerun=0.05).margin("ekf", "rmse", settings)[0] == 0.05


def test_the_paired_gate_fails_a_missing_estimator_and_decides_nothing_on_too_few_manoeuvres():
    from pipeline.gate import RetrainNoise, paired_gate, paired_markdown

    retrain, table = _campaign(7)
    champion = pd.concat(
        [table(retrain()), table(retrain()).assign(estimator="rnn")], ignore_index=True
    )
    candidate = champion[champion["estimator"] == "ffnn"]
    noise = RetrainNoise.from_seeds({})
    rows = paired_gate(candidate, champion, noise, _settings())
    assert {r.estimator for r in rows if r.regressed} == {"rnn"}
    few = paired_gate(candidate, champion, noise, _settings(min_manoeuvres=N_MANOEUVRES + 1))
    assert all(r.verdict.startswith("not decided") for r in few if r.estimator == "ffnn")
    table = paired_markdown(rows, 0.95, 0.0)
    assert "| rnn | rmse |" in table and "REGRESSED (missing)" in table


@pytest.mark.parametrize("planted,code", [(1.0, 0), (1.2, 1)])
def test_the_gate_command_scores_the_champion_on_this_test_set(tmp_path, planted, code):
    """stages.gate --baseline-models: the champion's models scored on this run's test
    manoeuvres against this run's per_manoeuvre.csv; the same scores pass, 20 % worse fail."""
    from pipeline.estimators.filter_config import FilterConfig
    from pipeline.estimators.filters import save_filter
    from pipeline.estimators.registry import model_path
    from pipeline.gate import champion_table
    from pipeline.io.canonical import content_hash, write_dataset
    from tests.test_evaluate import manoeuvre

    manoeuvres = [manoeuvre(f"m{i:02d}", "j_turn", ay_peak=3.0 + 0.5 * i) for i in range(12)]
    frames = {m.manoeuvre_id: m.data for m in manoeuvres}
    manifest = pd.DataFrame(
        {
            "manoeuvre_id": list(frames),
            "type": ["j_turn"] * 12,
            "esc": [False] * 12,
            "source_file": [f"{i}.csv" for i in frames],
            "n_samples": [len(f) for f in frames.values()],
            "duration_s": [len(f) * 0.01 for f in frames.values()],
            "content_hash": [content_hash(f) for f in frames.values()],
        }
    )
    write_dataset(tmp_path / "data/clean", manifest, frames)
    (tmp_path / "data/split.json").write_text(
        json.dumps({"train": [], "val": [], "test": list(frames)})
    )
    for name in ("ekf", "ukf"):
        save_filter(FilterConfig(name=name), model_path(name, tmp_path / "champion"))
    candidate = champion_table(tmp_path / "champion", manoeuvres, ["ekf", "ukf"], 4.0)
    worse = candidate["estimator"] == "ukf"
    for column in ("rmse", "rmse_nl", "me", "me_nl"):
        candidate.loc[worse, column] *= planted
    candidate.loc[worse, ["sse", "sse_nl"]] *= planted**2
    (tmp_path / "reports").mkdir()
    candidate.to_csv(tmp_path / "reports/per_manoeuvre.csv", index=False)
    (tmp_path / "reports/metrics.json").write_text(json.dumps(BASE))
    (tmp_path / "params.yaml").write_text((REPO / "params.yaml").read_text())
    proc = subprocess.run(
        [sys.executable, "-m", "stages.gate", "--baseline", "HEAD"]
        + ["--baseline-models", "champion"],
        cwd=tmp_path,
        env={**os.environ, "PYTHONPATH": str(REPO)},
        capture_output=True,
        text=True,
    )
    assert proc.returncode == code, proc.stdout + proc.stderr
    gate_md = (tmp_path / "reports/gate.md").read_text()
    assert "paired" in gate_md.splitlines()[0] and "Paired on 12 common test manoeuvres" in gate_md
    assert ("| ukf | rmse |" in gate_md) and ("REGRESSED" in gate_md) == (planted > 1)
    assert "| ekf | rmse |" in gate_md and "REGRESSED" not in gate_md.split("| ukf |")[0]


def test_a_filters_margin_is_the_spread_of_its_top_tunings_on_this_test_set(tmp_path):
    """The filters' analogue of seeds: the top-k trials of its tuning report (by train cost),
    each run on the test manoeuvres; identical tunings give no spread, different ones do, and
    the margin says where it comes from."""
    from pipeline import metrics
    from pipeline.estimators.filter_config import FilterConfig
    from pipeline.estimators.filters import save_filter
    from pipeline.estimators.registry import model_path
    from pipeline.gate import RetrainNoise, tuning_spread
    from tests.test_evaluate import manoeuvre

    manoeuvres = [manoeuvre(f"m{i}", "j_turn", ay_peak=3.0 + i) for i in range(4)]
    save_filter(FilterConfig(name="ekf"), model_path("ekf", tmp_path / "models"))
    save_filter(FilterConfig(name="ukf"), model_path("ukf", tmp_path / "models"))

    def report(name: str, sigmas: list[float]) -> None:
        trials = [
            {"params": {"sigma_vy": s, "sigma_r": 0.005}, "train_cost": 0.3 + 0.01 * k}
            for k, s in enumerate(sigmas)
        ]
        trials.append({"params": {"sigma_vy": 0.5, "sigma_r": 0.005}, "train_cost": 9.0})
        trials.append({"params": {"sigma_vy": 0.9, "sigma_r": 0.9}, "train_cost": None})  # diverged
        path = tmp_path / "reports/tuning" / f"{name}.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps({"estimator": name, "trials": trials}))

    report("ekf", [0.05, 0.05, 0.05])  # three equal tunings (and a bad one outside the top 3)
    report("ukf", [1e-4, 0.05, 0.3])
    spread = tuning_spread(tmp_path / "models", tmp_path / "reports/tuning", manoeuvres, 3, 4.0)
    assert set(spread) == {"ekf", "ukf"}
    assert all(v == 0.0 for v in spread["ekf"].values())
    assert spread["ukf"]["rmse"] > 0.0
    noise = RetrainNoise.from_seeds({}).with_tunings(spread, 3)
    settings = _settings(absolute=0.01)
    margin, source = noise.margin("ukf", "rmse", settings)
    assert source == "its top 3 tunings"
    assert margin == pytest.approx(
        max(0.01, metrics.z_value(0.95) * np.sqrt(2) * spread["ukf"]["rmse"])
    )
    assert noise.margin("ekf", "rmse", settings) == (0.01, "its top 3 tunings")
    # top_k 1, or no report: nothing measured, the floor as before
    assert tuning_spread(tmp_path / "models", tmp_path / "reports/tuning", manoeuvres, 1, 4.0) == {}
