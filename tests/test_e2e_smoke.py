"""One end-to-end run of the whole DAG on the tiny profile, in a fresh git copy of the project.

The run goes through ops/retrain.sh (what `make retrain` and the scheduled workflow run) with a
local directory as the DVC remote: pull, `dvc repro`, gate, push, commit on a branch. Then
`dvc repro` again shows that nothing reruns, and the outputs each stage promises are checked.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import pandas as pd
import pytest

from tests.scratch import DVC, scratch_project


def _run(
    cmd: list[str], cwd: Path, timeout: int = 480, extra_env: dict | None = None
) -> subprocess.CompletedProcess:
    env = {
        **os.environ,
        "PYTHONPATH": str(cwd),
        "MLFLOW_TRACKING_URI": f"sqlite:///{cwd}/mlflow.db",
        **(extra_env or {}),
    }
    env["PATH"] = f"{Path(DVC).parent}:{env['PATH']}"
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, f"{cmd} failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-5000:]}"
    return proc


@pytest.fixture(scope="module")
def project(tmp_path_factory) -> Path:
    root = scratch_project(tmp_path_factory.mktemp("project"))
    env = {
        "DVC_REMOTE": str(root.parent / "remote"),
        "DVC": DVC,
        "RETRAIN_BRANCH": "retrain/test",
        "PYTHON": str(Path(DVC).parent / "python"),
    }
    _run(["bash", "ops/retrain.sh"], root, timeout=560, extra_env=env)
    return root


@pytest.mark.slow
def test_repro_produces_every_stage_output(project):
    manifest = pd.read_parquet(project / "data/clean/manifest.parquet")
    assert len(manifest) >= 12
    split = json.loads((project / "data/split.json").read_text())
    assert set(split) == {"train", "val", "test"}
    assert not set(split["train"]) & set(split["test"])
    clean_report = json.loads((project / "reports/clean.json").read_text())
    assert clean_report["n_manoeuvres_in"] == len(manifest) + len(clean_report["excluded"])
    assert (project / "reports/plots/dataset_beta_ay.png").stat().st_size > 1000
    filtered = pd.read_parquet(project / "data/filtered" / f"{split['train'][0]}.parquet")
    clean = pd.read_parquet(project / "data/clean" / f"{split['train'][0]}.parquet")
    pd.testing.assert_series_equal(filtered["beta"], clean["beta"])


@pytest.mark.slow
def test_second_repro_reruns_nothing(project):
    proc = _run([DVC, "repro"], project)
    # only the MLflow logging runs (always_changed in dvc.yaml), and it logs nothing new
    assert re.findall(r"Running stage '([^']+)'", proc.stdout) == ["log_results"], proc.stdout
    assert "already in the store" in proc.stdout + proc.stderr
    status = _run([DVC, "status"], project)
    assert "changed" not in status.stdout.replace("log_results:\n\talways changed", ""), status


@pytest.mark.slow
def test_retrain_pushed_to_the_remote_and_committed_on_a_branch(project):
    remote = project.parent / "remote"
    assert sum(1 for p in remote.rglob("*") if p.is_file()) > 10
    branch = _run(["git", "branch", "--show-current"], project).stdout.strip()
    assert branch == "retrain/test"
    changed = _run(["git", "show", "--name-only", "--format=", "HEAD"], project).stdout.split()
    assert "dvc.lock" in changed
    assert (project / "reports/metrics_diff.md").exists()
    # a fresh workspace restores the outputs from the remote instead of recomputing them
    shutil.rmtree(project / "data/clean")
    _run([DVC, "pull", "data/clean"], project)
    assert (project / "data/clean/manifest.parquet").exists()


@pytest.mark.slow
def test_every_estimator_is_trained_and_scored(project):
    metrics = json.loads((project / "reports/metrics.json").read_text())
    assert set(metrics) == {
        "ekf",
        "ekf_tyre",
        "ukf",
        "ukf_tyre",
        "ffnn",
        "ffnn_tyre",
        "rnn",
        "rnn_tyre",
        "hybrid",
        "hybrid_tyre",
    }
    for name, kpis in metrics.items():
        assert set(kpis) >= {"rmse", "rmse_nl", "me", "me_nl"}, name
        assert 0 < kpis["rmse"] <= kpis["me"], name
    tables = (project / "reports/kpi_tables.md").read_text()
    assert "EKF Tyre" in tables and "FFNN Tyre" in tables
    assert "## Table 3" in tables and "Hybrid Tyre - best other" in tables
    # every estimator states an uncertainty, and its coverage is reported
    uncertainty = json.loads((project / "reports/uncertainty.json").read_text())
    assert set(uncertainty) == set(metrics)
    for name, figures in uncertainty.items():
        assert 0 <= figures["coverage"] <= 1 and figures["mean_width_deg"] > 0, name
    choice = json.loads((project / "models/hybrids/hybrid/hybrid.json").read_text())["choice"]
    assert choice in ("ukf_informed_network", "network_informed_ukf")
    assert (project / "models/vehicle.json").exists()


@pytest.mark.slow
@pytest.mark.parametrize("estimator", ["ukf_tyre", "rnn", "hybrid_tyre"])
def test_predict_runs_a_trained_estimator_on_a_raw_log(project, estimator):
    split = json.loads((project / "data/split.json").read_text())
    log = project / "data/raw/proving_ground" / f"{split['test'][0]}.mf4"
    out = project / f"predict_{estimator}.csv"
    _run(
        [
            str(Path(DVC).parent / "sideslip"),
            "predict",
            "--estimator",
            estimator,
            "--log",
            str(log),
            "--channel-map",
            "config/channel_maps/proving_ground.yaml",
            "--out",
            str(out),
        ],
        project,
    )
    prediction = pd.read_csv(out)
    assert {"t", "beta_hat", "beta_std"} <= set(prediction.columns)
    assert len(prediction) > 100 and prediction["beta_hat"].notna().all()
    assert (prediction["beta_std"] > 0).all()


def _evaluations(journal: Path) -> int:
    import optuna

    from pipeline.tuning.tsbo import is_evaluation

    storage = optuna.storages.JournalStorage(
        optuna.storages.journal.JournalFileBackend(str(journal))
    )
    return sum(
        is_evaluation(t)
        for summary in optuna.get_all_study_summaries(storage)
        for t in optuna.load_study(study_name=summary.study_name, storage=storage).trials
    )


@pytest.mark.slow
def test_a_hybrid_worker_joins_the_finished_study_and_writes_nothing(project):
    model = project / "models/hybrids/hybrid/hybrid.json"
    before = model.read_text()
    journal = project / "studies/hybrid/hybrid/study.journal"

    def n_trials() -> int:
        from pipeline.tuning.storage import make_storage

        storage = make_storage(journal, journal)
        return sum(len(storage.get_all_trials(s._study_id)) for s in storage.get_all_studies())

    trials = n_trials()
    assert trials > 0
    python = str(Path(DVC).parent / "python")
    proc = _run([python, "-m", "stages.hybrid", "hybrid", "--worker"], project)
    assert "holds its budget" in proc.stdout + proc.stderr
    assert "trials to run" not in proc.stdout + proc.stderr
    assert model.read_text() == before
    assert n_trials() == trials


@pytest.mark.slow
def test_kill_9_during_tune_then_repro_resumes_without_redoing_trials(project):
    import signal
    import time

    import yaml

    params = yaml.safe_load((project / "params.yaml").read_text())
    params["tune"].update(n_stage1=14, n_stage2=10)  # a new study, long enough to be caught
    (project / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    journal = project / "studies/tune/ekf.log"
    before = _evaluations(journal)
    env = {
        **os.environ,
        "PYTHONPATH": str(project),
        "MLFLOW_TRACKING_URI": f"sqlite:///{project}/mlflow.db",
        "PATH": f"{Path(DVC).parent}:{os.environ['PATH']}",
    }
    proc = subprocess.Popen(
        [DVC, "repro", "tune@ekf"],
        cwd=project,
        env=env,
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 240
    while (
        _evaluations(journal) - before < 6 and time.monotonic() < deadline and proc.poll() is None
    ):
        time.sleep(0.1)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    done_at_kill = _evaluations(journal) - before
    assert 6 <= done_at_kill < 24, done_at_kill

    _run([DVC, "repro", "tune@ekf"], project)
    report = json.loads((project / "reports/tuning/ekf.json").read_text())
    assert report["n_evaluations"] == 24
    assert report["n_new_evaluations"] == 24 - done_at_kill  # finished trials were not redone
    assert _evaluations(journal) - before == 24


@pytest.mark.slow
def test_metrics_and_plots_diff_between_commits(project):
    # the retrain commit holds the metrics; its parent (the initial commit) has none
    diff = _run([DVC, "metrics", "diff", "HEAD~1", "--md"], project).stdout
    assert "reports/metrics.json" in diff and "ukf_tyre.rmse" in diff
    out = project / "plots_diff"
    _run([DVC, "plots", "diff", "HEAD~1", "-o", str(out)], project)
    assert (out / "index.html").stat().st_size > 1000
