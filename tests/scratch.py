"""A fresh git + DVC copy of the project for the end-to-end tests, as a clone would be."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

from stages.profile import apply_profile

REPO = Path(__file__).resolve().parents[1]
# what a clone has that the pipeline reads; copy2 keeps modification times, so `make install`
# in a copy with the repository's .venv linked in finds it up to date
TRACKED = (
    "pipeline",
    "stages",
    "config",
    "profiles",
    "ops",
    "Makefile",
    "README.md",
    "dvc.yaml",
    "params.yaml",
    "pyproject.toml",
    "constraints.txt",
)
DVC = str(REPO / ".venv/bin/dvc") if (REPO / ".venv/bin/dvc").exists() else shutil.which("dvc")


def scratch_project(root: Path, ignore: str = "", link_venv: bool = False) -> Path:
    """`root` holding the project on the tiny profile, committed on a fresh `main` branch with
    DVC initialised; `ignore` is added to its .gitignore."""
    root.mkdir(parents=True, exist_ok=True)
    for name in TRACKED:
        src = REPO / name
        if src.is_dir():
            shutil.copytree(src, root / name, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy2(src, root / name)
    if link_venv:
        (root / ".venv").symlink_to(REPO / ".venv")
    apply_profile(str(root / "profiles/tiny.yaml"), root / "params.yaml")
    # as the repository's: the reports' set-aside timings and ops/retrain.sh's per-run files
    per_run = "/reports/**/timings/\nreports/gate.md\n/.retrain/\n"
    (root / ".gitignore").write_text(
        "mlflow.db\n__pycache__/\n/.numba_cache/\n/studies/\n/.venv\n" + per_run + ignore
    )
    for cmd in (["git", "init", "-q", "-b", "main"], [DVC, "init", "-q"]):
        subprocess.run(cmd, cwd=root, check=True, capture_output=True)
    # after `dvc init`, which writes its own: the project's keeps bytecode and numba's cache out
    # of the folder deps, which the stages write into while they run
    shutil.copy2(REPO / ".dvcignore", root / ".dvcignore")
    for cmd in (
        ["git", "add", "-A"],
        ["git", "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "-m", "init"],
    ):
        subprocess.run(cmd, cwd=root, check=True, capture_output=True)
    return root
