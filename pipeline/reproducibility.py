"""The same bits on every x86-64 machine: the CPU-dependent code paths pinned.

Three libraries pick their floating-point code by the CPU they find at run time, and the
choices differ in the last bits of a result (measured on this project's default data: numpy
2.4's float64 exp, log and arctan give other bits with AVX-512 than with AVX2, and the
simulated campaign's peak |beta| moved from ...45954 to ...49853 between two machines):

- numba compiles for the host CPU (``NUMBA_CPU_NAME``) and keys its on-disk cache by it;
- numpy dispatches its ufunc loops to the widest SIMD extension it finds (X86_V4 = AVX-512);
- torch's ATen kernels, MKL and oneDNN each dispatch by ISA as well.

`pin_cpu_dispatch` fixes each of them at a level every x86-64 machine with AVX2 and FMA
(x86-64-v3, every server CPU since 2013) has. It must run before numpy, numba and torch are
first imported, so ``pipeline/__init__.py`` calls it: importing any part of the pipeline
(every stage does, first) pins the process. A variable the user has set is left as it is, so
setting one (even to "") opts out of that pin, and of the guarantee that comes with it.

Thread counts are the other source of last-bit differences (a reduction split over another
number of threads adds in another order): they are params (``threads:`` in params.yaml),
applied by `configure_threads`, never taken from the machine.
"""

from __future__ import annotations

import hashlib
import os
import sys
from collections.abc import Mapping, MutableMapping
from pathlib import Path
from typing import Any

# variable -> value; each a dispatch level that x86-64-v3 (AVX2 + FMA) machines all have
PINNED_ENV: dict[str, str] = {
    # LLVM's generic x86-64: the same machine code on every CPU. The filters' kernels are
    # scalar recursions: per step, generic 0.24 (EKF) / 0.39-0.41 (UKF) us against the host's
    # 0.27 / 0.36-0.63 us, two interleaved runs of bench_filters each, within their noise
    "NUMBA_CPU_NAME": "generic",
    # numpy's runtime dispatch stops at X86_V3 (AVX2): names a CPU lacks are skipped
    "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR",
    # torch: ATen's vectorised kernels, MKL's conditional numerical reproducibility, oneDNN
    "ATEN_CPU_CAPABILITY": "avx2",
    "MKL_CBWR": "AVX2",
    "ONEDNN_MAX_CPU_ISA": "AVX2",
    # OpenBLAS (numpy's and scipy's BLAS) picks its kernels by core type and splits
    # reductions over as many threads as there are cores
    "OPENBLAS_CORETYPE": "Haswell",
    "OPENBLAS_NUM_THREADS": "1",
}

# imported before the pin, these have already chosen their code paths
_DISPATCHING = ("numpy", "numba", "torch")


def pin_cpu_dispatch(environ: MutableMapping[str, str] | None = None) -> list[str]:
    """Set every PINNED_ENV variable that is not set yet; returns the names of the libraries
    that were imported before (for them, the pin comes too late in this process)."""
    environ = os.environ if environ is None else environ
    for name, value in PINNED_ENV.items():
        environ.setdefault(name, value)
    return [name for name in _DISPATCHING if name in sys.modules]


def numba_cache_dir(package: Path = Path(__file__).parent) -> Path:
    """Where numba caches this code's compiled kernels: a folder named by a digest of every
    source file of the package. numba checks only the file that defines a cached function,
    not the files of the functions it calls (a kernel inlines its callees from
    estimators/_kernels/, vehicle.py, sim/), so an edit to a callee would otherwise leave a
    caller's stale machine code running; here any edit starts a fresh cache."""
    digest = hashlib.sha256()
    for path in sorted(package.rglob("*.py")):
        digest.update(path.relative_to(package).as_posix().encode() + b"\0")
        digest.update(path.read_bytes())
    return package.parent / ".numba_cache" / digest.hexdigest()[:16]


def use_numba_cache(environ: MutableMapping[str, str] | None = None) -> None:
    """NUMBA_CACHE_DIR = numba_cache_dir(), unless set (the user's choice is kept)."""
    environ = os.environ if environ is None else environ
    environ.setdefault("NUMBA_CACHE_DIR", str(numba_cache_dir()))


def unpinned(environ: MutableMapping[str, str] | None = None) -> dict[str, str]:
    """The PINNED_ENV variables whose value differs from the pin (the user's opt-outs)."""
    environ = os.environ if environ is None else environ
    return {
        name: environ.get(name, "")
        for name, value in PINNED_ENV.items()
        if environ.get(name) != value
    }


def configure_threads(threads: Mapping[str, int]) -> dict[str, int]:
    """`threads["torch"]` torch threads in this process, also for a torch imported later, and
    `threads["numba"]` numba threads where numba is imported (its results do not depend on the
    count, only its speed); returns the counts."""
    if not isinstance(threads, Mapping) or set(threads) != {"torch", "numba"}:
        raise ValueError(f"threads must map torch and numba to counts, got {threads!r}")
    for name, count in threads.items():
        if not isinstance(count, int) or isinstance(count, bool) or count < 1:
            raise ValueError(f"threads.{name} must be a positive integer, got {count!r}")
    if "torch" in sys.modules or threads["torch"] != 1:
        import torch

        torch.set_num_threads(threads["torch"])
    else:
        # one thread reaches a torch imported later (lazily, or through a library) as
        # OMP_NUM_THREADS, which torch reads at import, so a stage that never uses torch does
        # not pay for importing it; any other count torch caps at the machine's cores there,
        # hence the import above. The param wins over a value the user set.
        os.environ["OMP_NUM_THREADS"] = "1"
    if "numba" in sys.modules:
        import numba

        # numba starts at most NUMBA_NUM_THREADS workers; the filters' results do not
        # depend on the count (tests/test_filters.py), only their speed does
        numba.set_num_threads(min(threads["numba"], int(numba.config.NUMBA_NUM_THREADS)))
    return dict(threads)


# Wall-clock figures in the stage reports. They differ on every run, so in a DVC-tracked report
# they would change its hash (and dvc.lock, and open a retrain pull request) when nothing else
# did: write_json moves them to timings_path(report), which neither git nor DVC tracks. The
# stages also log them to MLflow (tune_s, search_seconds, hybrid_seconds) and print them.
# The same goes for the ids Optuna's artifact store draws for each upload (uuid4): a rerun of
# the same commit stores the same networks under new ids, so they sit with the timings.
WALL_CLOCK_KEYS = frozenset(
    {"seconds", "elapsed_s", "bo_s", "predict_seconds", "trials_s", "model_artifacts"}
)


def split_wall_clock(payload: Any) -> tuple[Any, Any]:
    """`payload` without the WALL_CLOCK_KEYS at any depth, and those figures in the same
    nesting (a list keeps its positions, as an empty mapping where an item has none); None
    when there are none."""
    if isinstance(payload, Mapping):
        kept: dict[str, Any] = {}
        timings: dict[str, Any] = {}
        for key, value in payload.items():
            if key in WALL_CLOCK_KEYS:
                timings[key] = value
                continue
            kept[key], inner = split_wall_clock(value)
            if inner is not None:
                timings[key] = inner
        return kept, timings or None
    if isinstance(payload, list | tuple):
        pairs = [split_wall_clock(item) for item in payload]
        kept_items = [k for k, _ in pairs]
        if all(t is None for _, t in pairs):
            return kept_items, None
        return kept_items, [t if t is not None else {} for _, t in pairs]
    return payload, None


def json_default(value: Any) -> Any:
    """json.dumps' `default` for the reports: numpy scalars as Python numbers, paths as text."""
    if hasattr(value, "item"):  # numpy scalars
        return value.item()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serialisable: {type(value)}")
