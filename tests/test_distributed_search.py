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
