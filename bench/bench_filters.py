"""Filter speed: the compiled EKF/UKF against filterpy with the same model, and over 2 cores.

- `ukf_speedup_vs_filterpy`, `ekf_speedup_vs_filterpy`: per-step time of filterpy's
  UnscentedKalmanFilter (MerweScaledSigmaPoints) / ExtendedKalmanFilter, driven by the same
  single-track model functions, noise and inputs, over the per-step time of the compiled
  filter on one core (numba single thread, one manoeuvre). Target >= 100.
- `filter_parallel_speedup`: many candidates x many manoeuvres through the batch kernel
  (`pipeline.estimators.filter_batch.candidate_errors`) on two threads against one. Target >= 1.8.
- `cpu_parallel_ceiling`: the same ratio for a compute-bound loop that shares nothing, what
  this machine's two cores allow; `filter_parallel_efficiency` = speedup / ceiling.
Medians of `repeats` (default 7) with their min and max, in one process: in each repeat the
compiled filter and filterpy run in turn, one and two threads alternate, and each ratio is
taken per repeat. The *_tyre variants are reported alongside. A figure's load_1min in
bench.json says how busy the machine was: above ~0.5 per core, other processes share the cores
and the two-thread figures are lower bounds.
"""

from __future__ import annotations

import json
import time

import numba
import numpy as np

from bench.measure import Figure, plain, ratio, repeat
from pipeline.estimators._kernels.layout import N_DIAG
from pipeline.estimators._kernels.run import run_manoeuvre
from pipeline.estimators.filter_batch import candidate_errors, pack
from pipeline.estimators.filter_config import KINDS, FilterConfig
from pipeline.vehicle import Vehicle, synthetic_frame

TRUTH = Vehicle(c_front=1.05e5, c_rear=1.45e5, mu=0.8)
AY_NL = 4.0  # m/s^2, the speed-up does not depend on it (params.yaml evaluate.ay_nl)


def _config(name: str) -> FilterConfig:
    return FilterConfig(
        name,
        sigma_ay=0.1,
        sigma_yaw_rate=0.003,
        sigma_fy_front=100.0,
        sigma_fy_rear=100.0,
        tr=300.0,
        tr_low=150.0,
        r_max=50.0,
        slope=400.0,
    )


def _step_seconds(name: str, frame, short, repeats: int) -> tuple[Figure, Figure]:
    """Seconds per step of the compiled filter (one core, the whole frame) and of filterpy (the
    `short` frame: ~0.1 ms a step, a shorter run suffices), timed in turn in each repeat so that
    their ratio is per repeat."""
    from tests.test_filters import _filterpy_run

    c = _config(name)
    kind = c.kind
    cols = [np.ascontiguousarray(frame[k].to_numpy()) for k in ("delta", "vx", "ay", "yaw_rate")]
    fyf = np.ascontiguousarray((frame["fy_fl"] + frame["fy_fr"]).to_numpy())
    fyr = np.ascontiguousarray((frame["fy_rl"] + frame["fy_rr"]).to_numpy())
    n = len(frame)
    beta = np.empty(n)
    no_diag = np.empty((0, N_DIAG))
    args = (
        kind.is_ukf,
        kind.nz,
        c.vehicle.packed(),
        c.theta(),
        c.dt,
        *cols,
        fyf,
        fyr,
        beta,
        no_diag,
    )
    run_manoeuvre(*args)  # compile
    # filterpy's first call is far slower (seen: 1.8 ms a step, then 0.03 ms): outside the timing
    _filterpy_run(c, short.iloc[:100])

    def once() -> dict[str, float]:
        t = time.perf_counter()
        run_manoeuvre(*args)
        ours = (time.perf_counter() - t) / n
        t = time.perf_counter()
        _filterpy_run(c, short)
        return {"ours": ours, "theirs": (time.perf_counter() - t) / len(short)}

    out = repeat(once, repeats)
    return out["ours"], out["theirs"]


def _parallel_speedup(repeats: int) -> tuple[Figure, Figure]:
    frames = {
        f"m{i}": synthetic_frame(
            TRUTH, seed=i, duration_s=20.0 + 15 * (i % 4), delta_amplitude=0.06
        )
        for i in range(24)
    }
    data = pack(frames, AY_NL)
    c = _config("ukf")
    rng = np.random.default_rng(0)
    thetas = np.stack(
        [c.with_tuned({"sigma_vy": float(rng.uniform(0.01, 0.1))}).theta() for _ in range(8)]
    )
    out = _one_and_two_threads(lambda: candidate_errors("ukf", c.vehicle, thetas, data), repeats)
    per_step = thetas.shape[0] * data.n_samples
    return ratio(out[1], out[2]), out[1].map(lambda s: s / per_step)


def _one_and_two_threads(work, repeats: int) -> dict[int, Figure]:
    """Seconds of `work()` on one and on two numba threads, after a warm-up call. One and two
    threads alternate in each repeat, so that a change in the machine's other load hits both."""
    work()
    before = numba.get_num_threads()

    def once() -> dict[str, float]:
        times = {}
        for threads in (1, 2):
            numba.set_num_threads(threads)
            t = time.perf_counter()
            work()
            times[str(threads)] = time.perf_counter() - t
        return times

    try:
        out = repeat(once, repeats)
    finally:
        numba.set_num_threads(before)
    return {int(k): v for k, v in out.items()}


@numba.njit(parallel=True, cache=True)
def _spin(n_tasks: int, n_steps: int) -> float:
    """A compute-bound loop with no memory traffic: a dependent floating-point chain per task."""
    total = 0.0
    for task in numba.prange(n_tasks):
        x = 1.0 + task * 1e-9
        for _ in range(n_steps):
            x = x * 0.9999999 + 1e-7
        total += x
    return total


def _machine_ceiling(repeats: int) -> Figure:
    """The two-thread speedup of `_spin` over one thread: what these two cores give to work
    that shares nothing (well below 2: cores that are SMT siblings on the host, or a CPU
    quota). The filters' figure is judged against it (filter_parallel_efficiency)."""
    out = _one_and_two_threads(lambda: _spin(64, 400_000), repeats)
    return ratio(out[1], out[2])


def run(repeats: int = 7) -> dict[str, Figure | float]:
    frame = synthetic_frame(TRUTH, seed=7, duration_s=30.0, delta_amplitude=0.07)
    short = frame.iloc[:1000]
    figures: dict[str, Figure | float] = {}
    for name in KINDS:
        ours, theirs = _step_seconds(name, frame, short, repeats)
        # not the causal latency: bench_evaluate
        figures[f"{name}_kernel_step_us"] = ours.map(lambda s: s * 1e6)
        figures[f"{name}_filterpy_step_us"] = theirs.map(lambda s: s * 1e6)
        figures[f"{name}_speedup_vs_filterpy"] = ratio(theirs, ours)
    speedup, batch_step = _parallel_speedup(repeats)
    figures["filter_parallel_speedup"] = speedup
    ceiling = _machine_ceiling(repeats)
    figures["cpu_parallel_ceiling"] = ceiling
    # 1: the kernel loses nothing; the two ratios' repeats paired in order
    figures["filter_parallel_efficiency"] = ratio(speedup, ceiling)
    figures["filter_batch_step_us_one_core"] = batch_step.map(lambda s: s * 1e6)
    figures["filter_cpu_count"] = float(numba.config.NUMBA_NUM_THREADS)
    return figures


if __name__ == "__main__":
    print(json.dumps(plain(run()), indent=2))
