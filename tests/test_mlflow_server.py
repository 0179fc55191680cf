"""The MLflow tracking server as a team runs it: PostgreSQL backend store, artifact root, and
parallel workers logging through it. Started with `make mlflow-server`, the user's command."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from tests.pg import scratch_database

REPO = Path(__file__).resolve().parents[1]

WORKER = """
import sys
import mlflow
from pipeline import tracking

worker = int(sys.argv[1])
with tracking.stage_run("tune", params={"worker": worker}, estimator=f"ekf_w{worker}"):
    for trial in range(3):
        with tracking.child_run(f"trial_{trial}", {"trial": trial}):
            tracking.log_metrics({"cost": worker * 10 + trial})
    path = f"worker_{worker}.txt"
    open(path, "w").write(str(worker))
    tracking.log_artifact(path)
"""


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _wait_healthy(url: str, proc: subprocess.Popen, timeout: float = 90.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise AssertionError(f"mlflow server exited: {proc.stdout.read()[-3000:]}")
        try:
            with urllib.request.urlopen(f"{url}/health", timeout=2) as response:
                if response.status == 200:
                    return
        except OSError:
            time.sleep(0.5)
    raise AssertionError("mlflow server did not become healthy")


@pytest.mark.postgres
def test_parallel_workers_log_through_a_postgres_backed_server(tmp_path):
    with scratch_database() as db_url:
        port = _free_port()
        server = subprocess.Popen(
            [
                "make",
                "-s",
                "-C",
                str(REPO),
                "mlflow-server",
                f"MLFLOW_PORT={port}",
                f"MLFLOW_BACKEND={db_url}",
                f"MLFLOW_ARTIFACTS={tmp_path / 'artifacts'}",
                "MLFLOW_WORKERS=1",
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,
        )
        url = f"http://127.0.0.1:{port}"
        try:
            _wait_healthy(url, server)
            env = {**os.environ, "MLFLOW_TRACKING_URI": url, "PYTHONPATH": str(REPO)}
            workers = [
                subprocess.Popen(
                    [sys.executable, "-c", WORKER, str(w)],
                    cwd=tmp_path,
                    env=env,
                    stdout=subprocess.PIPE,
                    stderr=subprocess.STDOUT,
                    text=True,
                )
                for w in range(3)
            ]
            for proc in workers:
                out, _ = proc.communicate(timeout=180)
                assert proc.returncode == 0, out[-3000:]

            import mlflow
            from mlflow.tracking import MlflowClient

            mlflow.set_tracking_uri(url)
            client = MlflowClient(url)
            experiment = client.get_experiment_by_name("sideslip-pipeline")
            runs = client.search_runs([experiment.experiment_id], max_results=100)
            parents = [r for r in runs if "mlflow.parentRunId" not in r.data.tags]
            children = [r for r in runs if "mlflow.parentRunId" in r.data.tags]
            assert (len(parents), len(children)) == (3, 9)
            assert sorted(r.data.tags["estimator"] for r in parents) == [
                "ekf_w0",
                "ekf_w1",
                "ekf_w2",
            ]
            assert sorted(r.data.metrics["cost"] for r in children) == sorted(
                w * 10 + t for w in range(3) for t in range(3)
            )
            for parent in parents:
                assert [a.path for a in client.list_artifacts(parent.info.run_id)] == [
                    f"worker_{parent.data.params['worker']}.txt"
                ]
            # artifacts went through the server into its artifact root, not the workers' folders
            assert len(list((tmp_path / "artifacts").rglob("worker_*.txt"))) == 3
        finally:
            os.killpg(server.pid, signal.SIGTERM)
            try:
                server.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(server.pid, signal.SIGKILL)
