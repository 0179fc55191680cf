"""One end-to-end run of the whole DAG on the tiny profile, in a fresh copy of the project.

It runs `dvc repro` as a user does, then again to show that nothing reruns, and checks the
outputs each stage promises.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import pandas as pd
import pytest

from stages.profile import apply_profile

REPO = Path(__file__).resolve().parents[1]
COPY = ("pipeline", "stages", "config", "profiles", "dvc.yaml", "params.yaml", "pyproject.toml")
DVC = (
    str(Path(REPO / ".venv/bin/dvc")) if (REPO / ".venv/bin/dvc").exists() else shutil.which("dvc")
)


def _run(cmd: list[str], cwd: Path, timeout: int = 480) -> subprocess.CompletedProcess:
    env = {
        **os.environ,
        "PYTHONPATH": str(cwd),
        "MLFLOW_TRACKING_URI": f"sqlite:///{cwd}/mlflow.db",
    }
    env["PATH"] = f"{Path(DVC).parent}:{env['PATH']}"
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, f"{cmd} failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-5000:]}"
    return proc


@pytest.fixture(scope="module")
def project(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("project")
    for name in COPY:
        src = REPO / name
        if src.is_dir():
            shutil.copytree(src, root / name, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy(src, root / name)
    apply_profile(str(root / "profiles/tiny.yaml"), root / "params.yaml")
    _run(["git", "init", "-q"], root)
    _run([DVC, "init", "-q"], root)
    _run([DVC, "repro"], root, timeout=540)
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
    assert "Running stage" not in proc.stdout, proc.stdout
    status = _run([DVC, "status"], project)
    assert "changed" not in status.stdout, status.stdout
