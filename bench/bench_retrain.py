"""retrain_noop_s, retrain_noop_mb: what a scheduled retrain costs in a week that changed nothing.

    git clone REPO /tmp/a && make -C /tmp/a run
    git -C /tmp/a commit -qam "the run's dvc.lock and reports"    # what the last retrain merged
    python -m bench bench_retrain --a /tmp/a

Not in the default `python -m bench` set: it needs a finished clone whose dvc.lock and reports
are committed (the state a merged retrain leaves on main). The clone's outputs are pushed once
to a local-directory DVC remote; then, per repeat, a fresh `git clone` of it runs ops/retrain.sh
against that remote, as the weekly workflow's fresh runner does (the runner's install is not
part of the figure: the clone uses the finished clone's .venv).

Figures:
- ``retrain_noop_s``: seconds of ops/retrain.sh from start to exit (median of the repeats).
- ``retrain_noop_mb``: MB that reached the fresh clone's DVC cache (what it pulled), the largest
  of the repeats.
- ``retrain_noop_stages_run``: stages the no-change run executed (target 0).
- ``retrain_noop_data``: the campaign the clone ran (the cost does not grow with it: nothing is
  pulled, and dvc status hashes the code and params only).
- ``retrain_pull_all_mb``: the baseline, what a `dvc pull` of the whole remote (the previous
  retrain's first step) transfers: the remote's size.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

from bench.measure import Figure, git_state

MB = 1e6


def _tree_bytes(folder: Path) -> int:
    if not folder.exists():
        return 0
    return sum(p.stat().st_size for p in folder.rglob("*") if p.is_file() and not p.is_symlink())


def _check(cmd: list[str], cwd: Path, env: dict[str, str]) -> subprocess.CompletedProcess:
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(
            f"{' '.join(cmd)} in {cwd} failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-3000:]}"
        )
    return proc


def run(a: Path, repeats: int = 3) -> dict:
    source = Path(a).resolve()
    dvc = source / ".venv/bin/dvc"
    if not dvc.exists():
        raise FileNotFoundError(f"{source}: no .venv/bin/dvc (run `make run` there first)")
    env = {**os.environ, "PATH": f"{dvc.parent}:{os.environ['PATH']}"}
    env.pop("MLFLOW_TRACKING_URI", None)
    commit, dirty = git_state(source)
    if dirty is not False:
        raise RuntimeError(f"{source} ({commit}): commit its dvc.lock and reports first")
    work = Path(tempfile.mkdtemp(prefix="bench_retrain_"))
    try:
        remote = work / "remote"
        remote.mkdir()
        _check([str(dvc), "remote", "add", "--local", "--force", "bench", str(remote)], source, env)
        _check([str(dvc), "push", "-r", "bench", "--run-cache"], source, env)
        seconds, pulled, ran = [], [], []
        for k in range(repeats):
            clone = work / f"clone{k}"
            _check(["git", "clone", "-q", str(source), str(clone)], work, env)
            (clone / ".venv").symlink_to(source / ".venv")
            retrain_env = {
                **env,
                "DVC": str(dvc),
                "PYTHON": str(dvc.parent / "python"),
                "DVC_REMOTE": str(remote),
                "RETRAIN_BRANCH": f"retrain/bench{k}",
                "MLFLOW_TRACKING_URI": f"sqlite:///{clone}/mlflow.db",
            }
            start = time.perf_counter()
            proc = _check(["bash", "ops/retrain.sh"], clone, retrain_env)
            seconds.append(time.perf_counter() - start)
            log = proc.stdout + proc.stderr
            if "nothing changed since the last pushed run" not in log:
                raise RuntimeError(f"{clone}: not a no-change week:\n{log[-3000:]}")
            ran.append(len(re.findall(r"Running stage '([^']+)'", log)))
            pulled.append(_tree_bytes(clone / ".dvc/cache"))
        return {
            "retrain_noop_data": _campaign(source),
            "retrain_noop_s": Figure.of(seconds),
            "retrain_noop_mb": round(max(pulled) / MB, 3),
            "retrain_noop_stages_run": max(ran),
            "retrain_pull_all_mb": round(_tree_bytes(remote) / MB, 1),
        }
    finally:
        subprocess.run([str(dvc), "remote", "remove", "--local", "bench"], cwd=source, env=env)
        shutil.rmtree(work, ignore_errors=True)


def _campaign(source: Path) -> str:
    import yaml

    params = yaml.safe_load((source / "params.yaml").read_text())
    data = params.get("data", {})
    if data.get("simulate"):
        n = params.get("simulate", {}).get("n_manoeuvres")
        return f"simulated {', '.join(data['simulate'])}: {n} manoeuvres"
    return f"logs in {data.get('log_dir')}"
