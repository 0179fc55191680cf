"""Distributed tuning on the real PostgreSQL server: three worker processes share one study,
one is killed mid-trial, and the study still ends with exactly the requested evaluations, no
duplicates, and the same stage output a single worker gives for the same trials."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from tests.pg import scratch_database
from tests.repo_params import repo_section

REPO = Path(__file__).resolve().parents[1]
N1, N2 = 8, 6
# six tuned parameters: the GP proposal inside each trial takes most of a worker's time, so a
# kill lands inside a trial
ESTIMATOR = "ukf_tyre"


@pytest.fixture()
def workdir(tmp_path):
    from pipeline.vehicle import synthetic_frame
    from tests.test_identify import write_canonical
    from tests.test_tsbo import MODEL, TRUTH

    frames = [
        (
            f"m{i:02d}",
            synthetic_frame(
                TRUTH, seed=40 + i, duration_s=20.0, delta_amplitude=0.02 + 0.015 * (i % 5)
            ),
        )
        for i in range(8)
    ]
    ids = [m for m, _ in frames]
    write_canonical(tmp_path, frames, {"train": ids[:5], "val": ids[5:7], "test": ids[7:]})
    (tmp_path / "models").mkdir()
    (tmp_path / "models/vehicle.json").write_text(json.dumps({"vehicle": MODEL.to_dict()}))
    tune = repo_section(
        "tune",
        n_stage1=N1,
        n_stage2=N2,
        n_stage1_tyre=N1,
        n_stage2_tyre=N2,
        n_startup=3,
        n_startup_stage2=2,
        sampler="gp",
        log_trials=False,
        heartbeat_interval_s=1,
        grace_period_s=8,
    )
    params = {"seed": 3, "tune": tune, "evaluate": {"ay_nl": 4.0}}
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
    return tmp_path


def _tune(workdir: Path, *args: str, **popen) -> subprocess.Popen:
    env = {
        **os.environ,
        "PYTHONPATH": str(REPO),
        "MLFLOW_TRACKING_URI": f"sqlite:///{workdir / 'mlflow.db'}",
        "OMP_NUM_THREADS": "1",
    }
    return subprocess.Popen(
        [sys.executable, "-m", "stages.tune", ESTIMATOR, *args],
        cwd=workdir,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        **popen,
    )


def _finish(proc: subprocess.Popen, timeout: float = 300) -> str:
    out, _ = proc.communicate(timeout=timeout)
    assert proc.returncode == 0, out[-4000:]
    return out


def _studies(url: str) -> dict:
    import optuna

    from pipeline.tuning.storage import make_storage

    storage = make_storage(url, "unused")  # retries while the workers create the schema
    return {
        s.study_name: optuna.load_study(study_name=s.study_name, storage=storage)
        for s in optuna.get_all_study_summaries(storage)
    }


@pytest.mark.postgres
def test_three_workers_one_killed_share_one_study(workdir):
    import optuna
    from optuna.trial import TrialState

    from pipeline.tuning.optuna_stage import is_evaluation

    with scratch_database() as url:
        workers = [_tune(workdir, "--storage", url, "--worker") for _ in range(3)]
        # kill one worker while it is inside a trial: each trial names the process running it.
        # A trial seen RUNNING may be told before a signal lands, so the victim is stopped
        # first and the trial checked again while it cannot move
        victim = f"{socket.gethostname()}:{workers[0].pid}"

        def victim_in_trial() -> bool:
            studies = _studies(url) if _has_tables(url) else {}
            running = [
                t
                for s in studies.values()
                for t in s.get_trials(states=(TrialState.RUNNING,))
                if t.user_attrs.get("worker") == victim
            ]
            return bool(running) and (
                sum(is_evaluation(t) for s in studies.values() for t in s.trials) >= 4
            )

        deadline = time.monotonic() + 120
        while True:
            assert time.monotonic() < deadline, "the victim was never caught inside a trial"
            assert workers[0].poll() is None, "the victim finished before it was caught"
            if victim_in_trial():
                workers[0].send_signal(signal.SIGSTOP)
                time.sleep(0.5)  # statements it had already sent land first
                if victim_in_trial():
                    break
                workers[0].send_signal(signal.SIGCONT)
            time.sleep(0.05)
        workers[0].send_signal(signal.SIGKILL)
        workers[0].wait()
        for proc in workers[1:]:
            _finish(proc)

        studies = _studies(url)
        assert sorted(n.rsplit("-", 1)[1] for n in studies) == ["stage1", "stage2"]
        stale = 0
        for name, study in studies.items():
            wanted = N1 if name.endswith("stage1") else N2
            evaluated = [t for t in study.trials if is_evaluation(t)]
            assert len(evaluated) == wanted, name
            assert all(t.state in (TrialState.COMPLETE, TrialState.FAIL) for t in evaluated)
            # no trial done twice: a retried trial's dead original was never counted ...
            retried = [
                t.system_attrs["failed_trial"]
                for t in evaluated
                if "failed_trial" in t.system_attrs
            ]
            counted = {t.number for t in evaluated}
            assert not counted & set(retried), (
                f"{name}: a dead worker's trial counted and was redone"
            )
            # ... and concurrent workers did not draw the same random start-up points (stage 1's
            # three; stage 2 starts from the GP, which may propose a box corner twice)
            if name.endswith("stage1"):
                startup = sorted(evaluated, key=lambda t: t.number)[:3]
                assert len({tuple(sorted(t.params.items())) for t in startup}) == 3, name
            assert not [t for t in study.trials if t.state == TrialState.RUNNING]
            stale += sum(
                1
                for t in study.trials
                if t.state == TrialState.FAIL
                and not is_evaluation(t)
                and not t.user_attrs.get("surplus")
            )
        assert stale >= 1, "the killed worker left no trial for the heartbeat to recover"

        # the stage run (as dvc repro runs it) finds the study complete and writes the outputs
        out = _finish(_tune(workdir, "--storage", url))
        assert " 0 new evaluations" in out, [
            line for line in out.splitlines() if "evaluations" in line
        ]
        distributed = json.loads((workdir / f"models/filters/{ESTIMATOR}.json").read_text())

        # the same trials in a single worker's journal give the same tuned filter
        journal = workdir / "single.log"
        single = optuna.storages.JournalStorage(
            optuna.storages.journal.JournalFileBackend(str(journal))
        )
        for name, study in studies.items():
            copy = optuna.create_study(study_name=name, storage=single, direction="minimize")
            for key, value in study.user_attrs.items():
                copy.set_user_attr(key, value)
            for t in sorted(study.trials, key=lambda t: t.number):
                if is_evaluation(t) or t.user_attrs.get("warm"):
                    copy.add_trial(t)
        out = _finish(_tune(workdir, "--storage", f"journal://{journal}"))
        assert " 0 new evaluations" in out, [
            line for line in out.splitlines() if "evaluations" in line
        ]
        assert json.loads((workdir / f"models/filters/{ESTIMATOR}.json").read_text()) == distributed


def _has_tables(url: str) -> bool:
    import sqlalchemy

    engine = sqlalchemy.create_engine(url)
    try:
        return "studies" in sqlalchemy.inspect(engine).get_table_names()
    finally:
        engine.dispose()
