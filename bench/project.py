"""A scratch copy of the project for benchmarks that run stages as `dvc repro` would."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

from stages.common import deep_merge

REPO = Path(__file__).resolve().parents[1]
COPY = ("pipeline", "stages", "config", "profiles", "ops", "dvc.yaml", "params.yaml")


def scratch_project(overrides: dict | None = None) -> Path:
    root = Path(tempfile.mkdtemp(prefix="sideslip-bench-"))
    for name in COPY:
        src = REPO / name
        if src.is_dir():
            shutil.copytree(src, root / name, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy(src, root / name)
    if overrides:
        params = deep_merge(yaml.safe_load((root / "params.yaml").read_text()), overrides)
        (root / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    return root


def init_repos(root: Path) -> None:
    """git and DVC in a scratch project, with the project's .dvcignore (bytecode and numba's
    cache stay out of the folder deps, or a second repro would rerun the stages)."""
    dvc = str(Path(sys.executable).parent / "dvc")
    subprocess.run(["git", "init", "-q"], cwd=root, check=True)
    subprocess.run([dvc, "init", "-q"], cwd=root, check=True)
    shutil.copy2(REPO / ".dvcignore", root / ".dvcignore")


def run_stage(root: Path, stage: str, *args: str) -> float:
    """Wall seconds of one stage script run in the scratch project."""
    env = {
        **os.environ,
        "PYTHONPATH": str(root),
        "MLFLOW_TRACKING_URI": f"sqlite:///{root}/mlflow.db",
    }
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", f"stages.{stage}", *args], cwd=root, env=env, check=True)
    return time.perf_counter() - start
