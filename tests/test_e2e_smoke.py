"""One end-to-end run of the whole DAG on the tiny profile, in a fresh git copy of the project.

The run goes through ops/retrain.sh (what `make retrain` and the scheduled workflow run) with
a real S3 API (moto's server on 127.0.0.1) as the DVC remote and as MLflow's artifact store:
pull, `dvc repro`, gate, push, commit on a branch. A fresh clone of that branch then restores
everything from S3 (pull + run cache) and reruns nothing; `dvc repro` again shows that nothing
reruns, and the outputs each stage promises are checked.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pandas as pd
import pytest

from pipeline.reproducibility import WALL_CLOCK_KEYS
from stages.common import read_timings
from tests.s3 import S3, s3_server
from tests.scratch import DVC, scratch_project

# the S3 environment of every command of this module (set by the s3 fixture): the MLflow
# experiment's artifacts live in the bucket, so any stage that logs needs it
ENV: dict[str, str] = {}
# a safety net for a hung DAG run, not a budget: the tiny DAG takes 10-25 min on a 2-core
# machine, and past 30 beside other heavy work (measured: three DAG runs side by side)
DAG_TIMEOUT_S = 3600


def _run(
    cmd: list[str], cwd: Path, timeout: int = 480, extra_env: dict | None = None
) -> subprocess.CompletedProcess:
    env = {
        **os.environ,
        **ENV,
        "PYTHONPATH": str(cwd),
        "MLFLOW_TRACKING_URI": f"sqlite:///{cwd}/mlflow.db",
        **(extra_env or {}),
    }
    env["PATH"] = f"{Path(DVC).parent}:{env['PATH']}"
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, f"{cmd} failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-5000:]}"
    return proc


@pytest.fixture(scope="module")
def s3() -> Iterator[S3]:
    with s3_server() as server:
        ENV.update(server.env)
        yield server
        ENV.clear()


def _retrain_env(s3: S3, branch: str) -> dict[str, str]:
    return {
        "DVC_REMOTE": f"s3://{s3.bucket}/dvc",
        "DVC_REMOTE_ENDPOINT": s3.endpoint,
        "DVC": DVC,
        "RETRAIN_BRANCH": branch,
        "PYTHON": str(Path(DVC).parent / "python"),
    }


def _experiment_on_s3(root: Path, s3: S3) -> None:
    """The pipeline's MLflow experiment, created ahead with its artifacts in the bucket (what a
    team server's --default-artifact-root s3://... gives)."""
    from mlflow import MlflowClient

    from pipeline.tracking import EXPERIMENT

    client = MlflowClient(tracking_uri=f"sqlite:///{root}/mlflow.db")
    client.create_experiment(EXPERIMENT, artifact_location=f"s3://{s3.bucket}/mlflow")


@pytest.fixture(scope="module")
def project(tmp_path_factory, s3) -> Path:
    root = scratch_project(tmp_path_factory.mktemp("project"))
    _experiment_on_s3(root, s3)
    # a hang's limit: 12-13 min beside two full runs here, well under that alone
    _run(
        ["bash", "ops/retrain.sh"],
        root,
        timeout=DAG_TIMEOUT_S,
        extra_env=_retrain_env(s3, "retrain/test"),
    )
    return root


@pytest.mark.slow
def test_repro_produces_every_stage_output(project):
    manifest = pd.read_parquet(project / "data/clean/manifest.parquet")
    assert len(manifest) >= 12
    split = json.loads((project / "data/split.json").read_text())
    # the tiny profile's held-out powered campaign is a subset of its own
    assert set(split) == {"train", "val", "test", "powered_test"}
    assert not set(split["train"]) & set(split["test"])
    assert all(m.startswith("pt_") for m in split["powered_test"])
    assert not set(split["powered_test"]) & set(split["train"] + split["val"] + split["test"])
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
def test_retrain_pushed_to_s3_and_committed_on_a_branch(project, s3):
    keys = s3.keys("dvc/")
    assert sum(k.startswith("dvc/files/md5/") for k in keys) > 10
    assert any(k.startswith("dvc/runs/") for k in keys)  # the run cache went too
    assert s3.keys("mlflow/"), "MLflow's artifacts did not reach the bucket"
    branch = _run(["git", "branch", "--show-current"], project).stdout.strip()
    assert branch == "retrain/test"
    assert (project / ".retrain/branch").read_text().strip() == "retrain/test"
    changed = _run(["git", "show", "--name-only", "--format=", "HEAD"], project).stdout.split()
    assert {"dvc.lock", "reports/metrics.json", "reports/tuning/ekf.json"} <= set(changed)
    assert not [f for f in changed if "/timings/" in f or f.endswith("gate.md")], changed
    body = (project / ".retrain/pr_body.md").read_text()
    assert "## KPIs against HEAD" in body and "ukf_tyre.rmse" in body
    # an empty bucket: the committed reports were made elsewhere, so this run is the baseline
    assert "First run against an empty remote" in body and "gate failed" not in body
    assert "reports/plots/evaluate/fig6.png" in body


@pytest.mark.slow
def test_tracked_reports_hold_no_wall_clock_times(project):
    for report in (
        "reports/tuning/ekf.json",
        "reports/search/rnn.json",
        "reports/hybrid/hybrid.json",
    ):
        committed = _run(["git", "show", f"HEAD:{report}"], project).stdout

        def keys(node) -> set[str]:
            if isinstance(node, dict):
                return set(node) | {k for v in node.values() for k in keys(v)}
            return {k for v in node for k in keys(v)} if isinstance(node, list) else set()

        assert not keys(json.loads(committed)) & WALL_CLOCK_KEYS, report
    # nor do the DVC-tracked model folders' selections (the causal hybrids' held every seed's
    # training seconds, so their hash changed on every run)
    for model in (
        "models/hybrids/hybrid/hybrid.json",
        "models/causal/hybrids/hybrid/hybrid.json",
    ):
        assert not keys(json.loads((project / model).read_text())) & WALL_CLOCK_KEYS, model
    # set aside, still there for a person (and bench/bench_pipeline.py) to read
    assert read_timings(project / "reports/tuning/ekf.json")["elapsed_s"] > 0
    assert read_timings(project / "reports/search/rnn.json")["seconds"] > 0


def _cache_bytes(clone: Path) -> int:
    """What DVC brought into a clone's cache (a fresh clone's is empty): the bytes pulled."""
    cache = clone / ".dvc/cache"
    return sum(f.stat().st_size for f in cache.rglob("*") if f.is_file()) if cache.exists() else 0


@pytest.mark.slow
def test_an_unchanged_week_pulls_nothing_and_runs_nothing(project, s3, tmp_path):
    clone = tmp_path / "clone"
    _run(["git", "clone", "-q", "-b", "retrain/test", str(project), str(clone)], tmp_path)
    # what the scheduled workflow does on its fresh runner, the week after, with no new data
    proc = _run(["bash", "ops/retrain.sh"], clone, extra_env=_retrain_env(s3, "retrain/again"))
    log = proc.stdout + proc.stderr
    assert "nothing changed since the last pushed run" in log, log
    assert re.findall(r"Running stage '([^']+)'", log) == [], log
    assert _cache_bytes(clone) == 0  # the dry run read no data: nothing was transferred
    assert not (clone / "models/filters/ekf.json").exists() and not (clone / "data/clean").exists()
    assert (clone / ".retrain/gate_status").read_text().strip() == "0"
    assert not (clone / ".retrain/branch").exists()
    assert _run(["git", "branch", "--show-current"], clone).stdout.strip() == "retrain/test"
    assert _run(["git", "status", "--porcelain", "--untracked-files=no"], clone).stdout == ""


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
def test_the_causal_protocol_rebuilds_networks_and_hybrids_and_keeps_the_filters(project):
    zero_phase = json.loads((project / "reports/metrics.json").read_text())
    causal = json.loads((project / "reports/causal_eval/metrics.json").read_text())
    assert set(causal) == set(zero_phase)
    protocol = json.loads((project / "reports/causal_eval/protocol.json").read_text())
    assert set(protocol["filters_unchanged"]) == {"ekf", "ekf_tyre", "ukf", "ukf_tyre"}
    for name in protocol["filters_unchanged"]:  # the same estimators on the same manoeuvres
        assert causal[name] == pytest.approx(zero_phase[name], rel=1e-12), name
    rebuilt = {r["estimator"] for r in protocol["changes"]}
    assert rebuilt == set(zero_phase) - set(protocol["filters_unchanged"])
    for row in protocol["changes"]:
        assert row["causal_deg"] == pytest.approx(causal[row["estimator"]][row["kpi"]])
    for name in ("rnn", "hybrid_tyre"):
        report = json.loads((project / f"reports/causal/{name}.json").read_text())
        assert report["protocol"] == "causal"
    assert (
        "causal against zero-phase" in (project / "reports/causal_eval/kpi_tables.md").read_text()
    )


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

    from pipeline.tuning.optuna_stage import is_evaluation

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


def _tree_bytes(folder: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()
    }


@pytest.mark.slow
@pytest.mark.scenario
def test_a_search_on_one_busy_core_writes_the_bits_of_one_on_two_idle_cores(project, tmp_path):
    """Budgets are counts and thread counts are params: the LSTM search stage restricted to
    one core that a busy loop shares (taskset) writes byte-identical networks, every seed
    included, and report to the same stage on both cores."""
    busy = subprocess.Popen(["taskset", "-c", "0", sys.executable, "-c", "while True: pass"])
    try:
        outs = {}
        for label, prefix in (("busy", ["taskset", "-c", "0"]), ("idle", [])):
            out = tmp_path / label
            _run(
                [
                    *prefix,
                    "ops/python",
                    "-m",
                    "stages.search",
                    "rnn_tyre",
                    "--data",
                    "data/filtered",
                    "--split",
                    "data/split.json",
                    "--model",
                    str(out / "model"),
                    "--report",
                    str(out / "report.json"),
                    "--study",
                    str(out / "study"),
                ],
                project,
                timeout=600,
            )
            if label == "busy":
                busy.kill()
            outs[label] = out
    finally:
        busy.kill()
    busy_model, idle_model = (_tree_bytes(outs[k] / "model") for k in ("busy", "idle"))
    assert any(name.startswith("seeds/1/") for name in busy_model)  # every seed is compared
    assert busy_model.keys() == idle_model.keys()
    assert [k for k in busy_model if busy_model[k] != idle_model[k]] == []
    assert (outs["busy"] / "report.json").read_bytes() == (
        outs["idle"] / "report.json"
    ).read_bytes()


@pytest.mark.slow
@pytest.mark.scenario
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
        **ENV,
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
    html = (out / "index.html").read_text()
    # the series render through config/plots/estimators.json, with their axis labels
    assert '"title": "sideslip error (deg)"' in html and '"title": "estimator"' in html


# one more week of the fleet's logs: the simulated campaign grows by six manoeuvres
NEXT_WEEK = {
    "simulate": {
        "n_manoeuvres": 30,
        "type_mix": {
            "lane_change": 6,
            "slalom": 6,
            "random_steer": 3,
            "j_turn": 6,
            "spiral": 2,
            "braking_in_turn": 3,
            "skidpad": 2,
            "track_lap": 2,
        },
    }
}


@pytest.fixture(scope="module")
def next_week(project, s3, tmp_path_factory) -> tuple[Path, str]:
    """The scheduled run a week after the baseline, on a fresh runner (a clone of the baseline's
    branch), with new data: every stage reruns and the gate pairs the result against the
    champion's models pulled from S3."""
    import yaml

    base = tmp_path_factory.mktemp("week2")
    clone = base / "clone"
    _run(["git", "clone", "-q", "-b", "retrain/test", str(project), str(clone)], base)
    overlay = base / "next_week.yaml"
    overlay.write_text(yaml.safe_dump(NEXT_WEEK))
    proc = _run(
        ["bash", "ops/retrain.sh"],
        clone,
        timeout=DAG_TIMEOUT_S,
        extra_env={
            **_retrain_env(s3, "retrain/week2"),
            "DATA_REFRESH": f"ops/python -m stages.profile {overlay}",
        },
    )
    return clone, proc.stdout + proc.stderr


@pytest.mark.slow
@pytest.mark.scenario
def test_a_week_of_new_data_passes_the_gate_on_its_measured_noise(next_week):
    clone, log = next_week
    changed = log.split("[retrain] changed: ")[1].split("\n")[0].split()
    assert changed[0] == "simulate@proving_ground", changed  # where the new data comes in
    assert (clone / ".retrain/gate_status").read_text().strip() == "0", log
    gate = (clone / "reports/gate.md").read_text()
    assert "champion_models on this test set (paired)" in gate.splitlines()[0], gate
    rows = [line.split("|")[1:-1] for line in gate.splitlines() if line.startswith("| ")]
    verdicts = {(r[0].strip(), r[1].strip()): r[-1].strip() for r in rows[2:]}
    # every estimator was paired (none new, none missing) and nothing regressed
    assert {name for name, _ in verdicts} >= {"ekf", "ukf_tyre", "ffnn", "rnn_tyre", "hybrid"}
    assert not [k for k, v in verdicts.items() if v.startswith("REGRESSED") or v == "new"], gate
    # the networks' margins come from their seeds' spread on this test set, not the floor
    margin_from = {r[0].strip(): r[-2].strip() for r in rows[2:]}
    assert "seed" in margin_from["ffnn"], gate
    assert _run(["git", "branch", "--show-current"], clone).stdout.strip() == "retrain/week2"
    committed = _run(["git", "show", "--name-only", "--format=", "HEAD"], clone).stdout.split()
    assert "params.yaml" in committed and "dvc.lock" in committed  # the refresh is committed


@pytest.mark.slow
@pytest.mark.scenario
def test_a_planted_regression_fails_the_gate_and_still_pushes_and_writes_the_body(
    next_week, s3, tmp_path
):
    """A params change that cripples the filters' model (the axles' cornering stiffness boxed
    at a tenth of a car's, so identify fits a wrong tyre and every filter is tuned on it),
    committed after the week-2 baseline: the next scheduled run, on a fresh runner, must fail
    the gate, push all the same and write the pull request's body marked failing."""
    import yaml

    week2, _ = next_week
    clone = tmp_path / "clone"
    _run(["git", "clone", "-q", "-b", "retrain/week2", str(week2), str(clone)], tmp_path)
    params = yaml.safe_load((clone / "params.yaml").read_text())
    params["identify"]["c_bounds"] = [1.0e4, 1.5e4]  # N/rad per axle; a car's is ~1e5
    (clone / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    git = ["git", "-c", "user.name=t", "-c", "user.email=t@t"]
    _run([*git, "commit", "-qam", "identify: a bad box for the cornering stiffness"], clone)
    keys_before = set(s3.keys("dvc/"))
    env = {
        **os.environ,
        **ENV,
        "PYTHONPATH": str(clone),
        "MLFLOW_TRACKING_URI": f"sqlite:///{clone}/mlflow.db",
        **_retrain_env(s3, "retrain/week3"),
        "PLOTS_URL": "https://forge.example/team/sideslip/raw",
    }
    env["PATH"] = f"{Path(DVC).parent}:{env['PATH']}"
    proc = subprocess.run(
        ["bash", "ops/retrain.sh"],
        cwd=clone,
        env=env,
        capture_output=True,
        text=True,
        timeout=DAG_TIMEOUT_S,
    )
    log = proc.stdout + proc.stderr
    assert proc.returncode == 1, log[-5000:]
    assert (clone / ".retrain/gate_status").read_text().strip() == "1"
    # only what the changed params reach reran; the rest was pulled where a stage read it
    ran = set(re.findall(r"Running stage '([^']+)'", log))
    assert {"identify", "tune@ekf", "tune@ukf_tyre", "evaluate"} <= ran, ran
    assert not {"simulate", "clean", "split"} & ran and not any("search@" in r for r in ran), ran
    # pushed all the same: the crippled filters' models are on the remote, the branch committed
    assert len(set(s3.keys("dvc/")) - keys_before) > 0
    assert (clone / ".retrain/branch").read_text().strip() == "retrain/week3"
    body = (clone / ".retrain/pr_body.md").read_text()
    (tmp_path / "pr_body.md").write_text(body)  # what the pull request would show
    assert body.startswith("> **The regression gate failed**"), body[:300]
    regressed = [line for line in body.splitlines() if line.endswith("| REGRESSED |")]
    for name in ("ekf", "ekf_tyre", "ukf", "ukf_tyre"):
        assert any(line.startswith(f"| {name} | rmse |") for line in regressed), body
    assert "## KPIs against HEAD" in body
    # the images link to the retrain commit, which outlives the branch
    sha = _run(["git", "rev-parse", "HEAD"], clone).stdout.strip()
    assert (
        f"(https://forge.example/team/sideslip/raw/{sha}/reports/plots/evaluate/fig6.png)" in body
    )
