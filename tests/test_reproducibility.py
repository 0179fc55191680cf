"""The CPU-dispatch pin and the thread counts that make a run's bits the machine's no more."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from pipeline.reproducibility import PINNED_ENV, configure_threads, pin_cpu_dispatch, unpinned

REPO = Path(__file__).resolve().parents[1]

PROBE = """
import json, sys
import stages.common  # what every stage imports first
import numba, numpy, torch
from numpy._core._multiarray_umath import __cpu_features__ as npy
params = stages.common.load_params(__import__('pathlib').Path(sys.argv[1]))
print(json.dumps({
    "numba_cpu": numba.config.CPU_NAME,
    "numpy_x86_v4": npy.get("X86_V4", False),
    "torch_capability": torch.backends.cpu.get_cpu_capability(),
    "torch_threads": torch.get_num_threads(),
    "numba_threads": numba.get_num_threads(),
}))
"""


def _probe(tmp_path: Path, params: dict, **env: str) -> dict:
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(params))
    clean = {k: v for k, v in os.environ.items() if k not in PINNED_ENV}
    proc = subprocess.run(
        [sys.executable, "-c", PROBE, str(path)],
        cwd=REPO,
        env={**clean, **env},
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_a_stage_process_runs_the_pinned_code_paths_and_the_params_threads(tmp_path) -> None:
    seen = _probe(tmp_path, {"threads": {"torch": 1, "numba": 1}})
    assert seen["numba_cpu"] == "generic"
    assert seen["numpy_x86_v4"] is False  # AVX-512 loops off, also where the CPU has them
    assert seen["torch_capability"] in ("AVX2", "DEFAULT")
    assert seen["torch_threads"] == 1 and seen["numba_threads"] == 1


def test_a_variable_the_user_set_is_left_alone(tmp_path) -> None:
    seen = _probe(tmp_path, {"threads": {"torch": 1, "numba": 1}}, NUMBA_CPU_NAME="host")
    assert seen["numba_cpu"] == "host"
    env = {"NUMBA_CPU_NAME": "host"}
    pin_cpu_dispatch(env)
    assert env["NUMBA_CPU_NAME"] == "host"
    assert {k: env[k] for k in PINNED_ENV if k != "NUMBA_CPU_NAME"} == {
        k: v for k, v in PINNED_ENV.items() if k != "NUMBA_CPU_NAME"
    }
    assert unpinned(env) == {"NUMBA_CPU_NAME": "host"}


@pytest.mark.parametrize("bad", [0, -2, 1.5, True, None, "2"])
def test_threads_must_be_positive_counts(bad) -> None:
    with pytest.raises(ValueError, match="positive integer"):
        configure_threads({"torch": 1, "numba": bad})
    with pytest.raises(ValueError, match="map torch and numba"):
        configure_threads(bad)


def test_the_repository_params_fix_the_thread_count() -> None:
    params = yaml.safe_load((REPO / "params.yaml").read_text())
    assert all(isinstance(n, int) and n >= 1 for n in params["threads"].values())
    # no budget of the repository is bounded by wall-clock seconds
    for name, kinds in params["search"]["budgets"].items():
        for kind, budget in kinds.items():
            assert budget["timeout_s"] is None and budget["final_max_s"] is None, (name, kind)


def test_the_evaluate_stage_runs_its_networks_on_the_threads_param(tmp_path):
    """stages.evaluate imports no torch at import time; its threads.torch must still reach
    torch (load_params imports torch for any count but 1). 3: neither 1 nor most machines'
    core count, torch's default."""
    params = yaml.safe_load(Path("params.yaml").read_text())
    params["threads"] = {"torch": 3, "numba": 1}
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
    script = f"""
import stages.evaluate as stage
seen = {{}}
def record(*args, **kwargs):
    import torch
    seen["threads"] = torch.get_num_threads()
    raise SystemExit(0)
stage.read_split = lambda path: {{"test": []}}
stage.read_dataset = lambda *a, **k: []
stage.evaluate_protocols = record
try:
    stage.main(["--data", "d", "--split", "s", "--models", "m", "--causal", "m/c",
                "--reports", "r", "--causal-reports", "r/c",
                "--params", {str(tmp_path / "params.yaml")!r}])
finally:
    print("threads", seen.get("threads"))
"""
    proc = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=120
    )
    assert "threads 3" in proc.stdout, proc.stdout + proc.stderr


def test_one_torch_thread_reaches_a_torch_imported_after_the_params(tmp_path):
    """A stage that imports torch only after load_params (lazily, through a library) runs it on
    threads.torch = 1 too, and load_params does not import torch for it. Torch's own default
    is the machine's core count (2 on the CI machine), so this fails without the setting."""
    params = yaml.safe_load(Path("params.yaml").read_text())
    params["threads"] = {"torch": 1, "numba": 1}
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
    script = f"""
import sys
from stages.common import load_params
load_params(__import__("pathlib").Path({str(tmp_path / "params.yaml")!r}))
print("imported", "torch" in sys.modules)
import torch
print("threads", torch.get_num_threads())
"""
    env = {k: v for k, v in os.environ.items() if k != "OMP_NUM_THREADS"}
    proc = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=120, env=env
    )
    assert "imported False" in proc.stdout, proc.stdout + proc.stderr
    assert "threads 1" in proc.stdout, proc.stdout + proc.stderr


def test_the_numba_cache_folder_changes_with_any_source_file(tmp_path):
    """numba revalidates a cached kernel by its own file only; a callee edited in another
    file must still give a fresh cache, so the folder is named by every file's bytes."""
    from pipeline.reproducibility import numba_cache_dir

    package = tmp_path / "pipeline"
    (package / "estimators").mkdir(parents=True)
    (package / "__init__.py").write_text("")
    callee = package / "estimators" / "step.py"
    callee.write_text("def step(x):\n    return x + 1\n")
    first = numba_cache_dir(package)
    assert first.parent == tmp_path / ".numba_cache"
    assert numba_cache_dir(package) == first
    callee.write_text("def step(x):\n    return x + 2\n")
    assert numba_cache_dir(package) != first
    env = {"NUMBA_CACHE_DIR": "/somewhere"}
    from pipeline.reproducibility import use_numba_cache

    use_numba_cache(env)
    assert env["NUMBA_CACHE_DIR"] == "/somewhere"
