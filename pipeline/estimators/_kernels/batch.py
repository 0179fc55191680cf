"""The compiled batch kernel: every candidate parameter set on every manoeuvre, in parallel
over (candidate, manoeuvre) pairs, reduced to the error statistics E_* (the tuning inner loop).
"""

from __future__ import annotations

import numba as nb
import numpy as np

from pipeline.estimators._kernels.layout import (
    E_MAX,
    E_MAX_NL,
    E_N,
    E_N_NL,
    E_NEES,
    E_NIS,
    E_SSE,
    E_SSE_NL,
    E_SSI_AY,
    E_SSI_FY_FRONT,
    E_SSI_FY_REAR,
    E_SSI_YAW_RATE,
    N_DIAG,
    N_ERR,
)
from pipeline.estimators._kernels.run import run_manoeuvre


@nb.njit(cache=True, inline="always")
def _span(arr, a: int, b: int):
    """arr[a:b], and None for None (so that the kernel's None branches stay compile-time)."""
    return arr if arr is None else arr[a:b]


@nb.njit(cache=True, parallel=True)
def batch_errors(
    is_ukf: bool,
    nz: int,
    p: np.ndarray,
    thetas: np.ndarray,
    dt: float,
    offsets: np.ndarray,
    order: np.ndarray,
    delta: np.ndarray,
    vx: np.ndarray,
    ay: np.ndarray,
    yaw_rate: np.ndarray,
    fy_front: np.ndarray,
    fy_rear: np.ndarray,
    beta_ref: np.ndarray,
    nonlinear: np.ndarray,
    out: np.ndarray,
    beta_pseudo=None,
    beta_pseudo_std=None,
) -> None:
    """Every candidate theta on every manoeuvre (concatenated, manoeuvre m spans
    offsets[m]:offsets[m+1]), in parallel over (candidate, manoeuvre) pairs, taken in the order
    `order` (filter_batch.balanced_order: each thread takes one contiguous block of it). out[s, m]
    holds error statistics E_*, NaN for a diverged run. Pseudo-measurements, when given, are concatenated like the inputs;
    omitted, the plain filter's kernel is compiled (the tuning inner loop stays as fast)."""
    n_sets = thetas.shape[0]
    n_man = offsets.shape[0] - 1
    no_diag = np.empty((0, N_DIAG))
    for task in nb.prange(n_sets * n_man):
        t = order[task]
        s = t // n_man
        m = t % n_man
        a = offsets[m]
        b = offsets[m + 1]
        beta_hat = np.empty(b - a)
        std_hat = np.empty(b - a)
        nis = np.empty(b - a)
        innov = np.empty((b - a, 4))
        status = run_manoeuvre(
            is_ukf,
            nz,
            p,
            thetas[s],
            dt,
            delta[a:b],
            vx[a:b],
            ay[a:b],
            yaw_rate[a:b],
            fy_front[a:b],
            fy_rear[a:b],
            beta_hat,
            no_diag,
            _span(beta_pseudo, a, b),
            _span(beta_pseudo_std, a, b),
            std_hat,
            nis,
            innov,
        )
        if status >= 0:
            for c in range(N_ERR):
                out[s, m, c] = np.nan
            continue
        sse = 0.0
        sse_nl = 0.0
        n_nl = 0.0
        e_max = 0.0
        e_max_nl = 0.0
        nis_sum = 0.0
        nees_sum = 0.0
        ssi0 = 0.0
        ssi1 = 0.0
        ssi2 = 0.0
        ssi3 = 0.0
        for k in range(b - a):
            e = beta_hat[k] - beta_ref[a + k]
            e2 = e * e
            sse += e2
            nis_sum += nis[k]
            nees_sum += e2 / (std_hat[k] * std_hat[k]) if std_hat[k] > 0.0 else np.inf
            ssi0 += innov[k, 0] * innov[k, 0]
            ssi1 += innov[k, 1] * innov[k, 1]
            ssi2 += innov[k, 2] * innov[k, 2]
            ssi3 += innov[k, 3] * innov[k, 3]
            if abs(e) > e_max:
                e_max = abs(e)
            if nonlinear[a + k]:
                sse_nl += e2
                n_nl += 1.0
                if abs(e) > e_max_nl:
                    e_max_nl = abs(e)
        out[s, m, E_SSE] = sse
        out[s, m, E_N] = b - a
        out[s, m, E_SSE_NL] = sse_nl
        out[s, m, E_N_NL] = n_nl
        out[s, m, E_MAX] = e_max
        out[s, m, E_MAX_NL] = e_max_nl
        out[s, m, E_NIS] = nis_sum
        out[s, m, E_NEES] = nees_sum
        out[s, m, E_SSI_AY] = ssi0
        out[s, m, E_SSI_YAW_RATE] = ssi1
        out[s, m, E_SSI_FY_FRONT] = ssi2
        out[s, m, E_SSI_FY_REAR] = ssi3
