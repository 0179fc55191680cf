"""Two search workers share one study on the real PostgreSQL server; the stage run then
finds the budget spent and only writes the best model and the report."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from stages.common import read_timings
from tests.pg import scratch_database
from tests.test_search import _dataset

REPO = Path(__file__).resolve().parents[1]
BUDGET = 4


def _search(root: Path, *args: str, db: str) -> subprocess.Popen:
    env = {
        **os.environ,
        "PYTHONPATH": str(REPO),
        "MLFLOW_TRACKING_URI": f"sqlite:///{root / db}",
        "OMP_NUM_THREADS": "1",
    }
    return subprocess.Popen(
        [sys.executable, "-m", "stages.search", "ffnn", *args],
        cwd=root,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def _finish(proc: subprocess.Popen) -> str:
    out, _ = proc.communicate(timeout=300)
    assert proc.returncode == 0, out[-4000:]
    return out


@pytest.mark.postgres
def test_two_search_workers_share_the_budget(tmp_path):
    import optuna

    _dataset(tmp_path, tyre_forces=False)
    params = yaml.safe_load((tmp_path / "params.yaml").read_text())
    params["search"]["budgets"]["default"]["ffnn"].update(n_trials=BUDGET, n_startup_trials=2)
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
    with scratch_database() as url:
        # each worker logs to its own SQLite file: one SQLite file has one writer at a time
        workers = [_search(tmp_path, "--worker", "--storage", url, db=f"w{i}.db") for i in range(2)]
        for proc in workers:
            _finish(proc)
        assert not (tmp_path / "models/networks/ffnn").exists()  # workers write no outputs

        storage = optuna.storages.RDBStorage(url)
        (summary,) = optuna.get_all_study_summaries(storage)
        study = optuna.load_study(study_name=summary.study_name, storage=storage)
        done = [
            t
            for t in study.trials
            if t.state.is_finished() and t.state != optuna.trial.TrialState.FAIL
        ]
        # Optuna's MaxTrialsCallback: the budget, plus at most one trial per extra process
        assert BUDGET <= len(done) <= BUDGET + 1
        assert sum(1 for t in study.trials if t.user_attrs.get("paper")) == 1

        out = _finish(_search(tmp_path, "--storage", url, db="stage.db"))
        assert "already has its" in out
        storage.remove_session()
        report = json.loads((tmp_path / "reports/search/ffnn.json").read_text())
        assert report["storage"] == "postgresql+psycopg2"
        assert len(report["trials"]) == len(study.trials)
        assert (tmp_path / "models/networks/ffnn/spec.json").exists()


@pytest.fixture
def s3_endpoint(monkeypatch):
    """A real S3 API (moto's server) on 127.0.0.1, with throwaway credentials."""
    from moto.server import ThreadedMotoServer

    server = ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
    server.start()
    host, port = server.get_host_and_port()
    env = {
        "AWS_ENDPOINT_URL": f"http://{host}:{port}",
        "AWS_ACCESS_KEY_ID": "testing",
        "AWS_SECRET_ACCESS_KEY": "testing",
        "AWS_DEFAULT_REGION": "us-east-1",
    }
    for key, value in env.items():
        monkeypatch.setenv(key, value)
    try:
        yield env
    finally:
        server.stop()


@pytest.mark.postgres
def test_two_workers_without_a_shared_file_system_keep_the_networks_in_s3(tmp_path, s3_endpoint):
    import boto3
    import optuna

    from pipeline.estimators.networks import load_network
    from pipeline.tuning import search

    s3 = boto3.client("s3")
    s3.create_bucket(Bucket="studies")
    roots = [tmp_path / name for name in ("worker0", "worker1", "stage")]
    for root in roots:  # each process its own folder: the same data, nothing shared on disk
        _dataset(root, tyre_forces=False)
        params = yaml.safe_load((root / "params.yaml").read_text())
        params["search"]["artifacts"] = "s3://studies/search"
        params["search"]["budgets"]["default"]["ffnn"].update(n_trials=BUDGET, n_startup_trials=2)
        (root / "params.yaml").write_text(yaml.safe_dump(params))
    with scratch_database() as url:
        workers = [
            _search(root, "--worker", "--storage", url, db="mlflow.db") for root in roots[:2]
        ]
        for proc in workers:
            _finish(proc)
        _finish(_search(roots[2], "--storage", url, db="mlflow.db"))

        storage = optuna.storages.RDBStorage(url)
        (summary,) = optuna.get_all_study_summaries(storage)
        study = optuna.load_study(study_name=summary.study_name, storage=storage)
        finished = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
        storage.remove_session()
    keys = {o["Key"] for o in s3.list_objects_v2(Bucket="studies")["Contents"]}
    # every finished trial's two files, under the prefix; no worker kept a network on disk
    expected = {f"search/{i}" for t in finished for i in t.user_attrs["model_artifacts"].values()}
    assert keys == expected and len(keys) == 2 * len(finished)
    for root in roots:
        assert not (root / "studies" / "search" / "ffnn" / "artifacts").exists()
    report = json.loads((roots[2] / "reports/search/ffnn.json").read_text())
    assert report["artifacts"] == "s3://studies/search"
    assert report["n_trials"] >= BUDGET and report["n_complete"] == len(finished)
    # the best trial's network comes back from S3 with the trial's architecture
    store = search.make_artifact_store("s3://studies/search", tmp_path / "unused")
    ids = read_timings(roots[2] / "reports/search/ffnn.json")["best"]["model_artifacts"]
    best = search.download_network(store, ids, tmp_path / "best")
    params = report["best"]["params"]
    hidden = [params[f"units_l{i}"] for i in range(params["n_layers"])]
    assert load_network(best).spec.hidden == hidden
    assert (roots[2] / "models/networks/ffnn/seeds/1/spec.json").exists()
