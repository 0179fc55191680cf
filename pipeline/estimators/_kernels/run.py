"""The compiled filter over a whole manoeuvre (run_manoeuvre, with the diagnostics or the batch
kernel's per-sample statistics) and the causal step of a deployed filter (causal_step), with
the innovations and beta +- std they report."""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from pipeline.estimators._kernels.layout import (
    A_FLAG_FRONT,
    A_FLAG_REAR,
    A_STEP,
    D_ADAPT_FRONT,
    D_ADAPT_REAR,
    D_BETA_STD,
    D_FY_FRONT,
    D_FY_REAR,
    D_INNOV_AY,
    D_INNOV_BETA,
    D_INNOV_FY_FRONT,
    D_INNOV_FY_REAR,
    D_INNOV_YAW_RATE,
    D_VY,
    D_YAW_RATE,
    N_AUX,
    W_H,
    W_PB,
    W_PB_INNOV,
    W_SI,
    W_Z,
    W_ZP,
    WORK_COLS,
    WORK_ROWS,
)
from pipeline.estimators._kernels.pseudo import pseudo_update
from pipeline.estimators._kernels.step import init_state, step
from pipeline.vehicle import measurement_trig


@nb.njit(cache=True)
def innovations(is_ukf: bool, nz: int, w: np.ndarray):
    """The last step's innovations from the work array: (ay, yaw rate, Fy front, Fy rear,
    beta), measurement minus the prior's prediction (EKF h(x), UKF zp); NaN where not measured."""
    zrow = W_ZP if is_ukf else W_H
    i_ay = w[W_Z, 0] - w[zrow, 0]
    i_r = w[W_Z, 1] - w[zrow, 1]
    i_ff = w[W_Z, 2] - w[zrow, 2] if nz == 4 else np.nan
    i_fr = w[W_Z, 3] - w[zrow, 3] if nz == 4 else np.nan
    return i_ay, i_r, i_ff, i_fr, w[W_PB, W_PB_INNOV]


@nb.njit(cache=True)
def beta_and_std(x: np.ndarray, P: np.ndarray, vx: float):
    """beta = atan(vy / vx) and its standard deviation by first-order propagation of P
    (beta depends on vy only: d beta / d vy = vx / (vx^2 + vy^2))."""
    vy = x[0]
    g = vx / (vx * vx + vy * vy)
    return math.atan2(vy, vx), abs(g) * math.sqrt(max(P[0, 0], 0.0))


@nb.njit(cache=True)
def run_manoeuvre(
    is_ukf: bool,
    nz: int,
    p: np.ndarray,
    theta: np.ndarray,
    dt: float,
    delta: np.ndarray,
    vx: np.ndarray,
    ay: np.ndarray,
    yaw_rate: np.ndarray,
    fy_front: np.ndarray,
    fy_rear: np.ndarray,
    beta_out: np.ndarray,
    diag: np.ndarray,
    beta_pseudo=None,
    beta_pseudo_std=None,
    std_out=None,
    nis_out=None,
    innov_out=None,
) -> int:
    """Filter one manoeuvre; beta_hat into beta_out, diagnostics into diag when it has rows;
    with beta_pseudo and beta_pseudo_std (per sample, NaN = none) the pseudo update after each
    sample's update. With std_out, nis_out and innov_out (n, n x 4; the batch kernel's) also
    beta_std, the NIS y' S^-1 y of the sample's update and its innovations y. Returns -1, or
    the first sample at which the filter diverged (outputs NaN from there)."""
    n = delta.shape[0]
    x = np.empty(2)
    P = np.empty((2, 2))
    aux = np.empty(N_AUX)
    work = np.zeros((WORK_ROWS, WORK_COLS))
    work[W_PB, W_PB_INNOV] = np.nan  # no pseudo update has been made
    want_diag = diag.shape[0] > 0
    init_state(theta, yaw_rate[0], x, P, aux)
    for k in range(n):
        fyf = fy_front[k] if nz == 4 else 0.0
        fyr = fy_rear[k] if nz == 4 else 0.0
        ok = step(
            is_ukf, nz, p, theta, dt, x, P, aux, work, delta[k], vx[k], ay[k], yaw_rate[k], fyf, fyr
        )
        # an omitted argument is a compile-time None: the plain filter compiles without this
        if beta_pseudo is not None:
            if ok:
                ok = pseudo_update(
                    is_ukf, theta, x, P, work, vx[k], beta_pseudo[k], beta_pseudo_std[k]
                )
        if not ok:
            for j in range(k, n):
                beta_out[j] = np.nan
                if want_diag:
                    for c in range(diag.shape[1]):
                        diag[j, c] = np.nan
            return k
        beta, std = beta_and_std(x, P, vx[k])
        beta_out[k] = beta
        # omitted (the per-manoeuvre predict), this compiles away like the pseudo branch
        if std_out is not None:
            std_out[k] = std
            i_ay, i_r, i_ff, i_fr, _ = innovations(is_ukf, nz, work)
            innov_out[k, 0] = i_ay
            innov_out[k, 1] = i_r
            innov_out[k, 2] = i_ff if nz == 4 else 0.0
            innov_out[k, 3] = i_fr if nz == 4 else 0.0
            nis = 0.0
            for a in range(nz):
                for b in range(nz):
                    nis += innov_out[k, a] * work[W_SI + a, b] * innov_out[k, b]
            nis_out[k] = nis
        if want_diag:
            _, _, fyf_hat, fyr_hat = measurement_trig(
                x[0], x[1], math.tan(delta[k]), math.cos(delta[k]), vx[k], p
            )
            diag[k, D_BETA_STD] = std
            diag[k, D_VY] = x[0]
            diag[k, D_YAW_RATE] = x[1]
            diag[k, D_FY_FRONT] = fyf_hat
            diag[k, D_FY_REAR] = fyr_hat
            diag[k, D_ADAPT_FRONT] = aux[A_FLAG_FRONT]
            diag[k, D_ADAPT_REAR] = aux[A_FLAG_REAR]
            i_ay, i_r, i_ff, i_fr, i_b = innovations(is_ukf, nz, work)
            diag[k, D_INNOV_AY] = i_ay
            diag[k, D_INNOV_YAW_RATE] = i_r
            diag[k, D_INNOV_FY_FRONT] = i_ff
            diag[k, D_INNOV_FY_REAR] = i_fr
            diag[k, D_INNOV_BETA] = i_b
    return -1


@nb.njit(cache=True)
def causal_step(
    is_ukf: bool,
    nz: int,
    p: np.ndarray,
    theta: np.ndarray,
    dt: float,
    x: np.ndarray,
    P: np.ndarray,
    aux: np.ndarray,
    work: np.ndarray,
    delta: float,
    vx: float,
    ay: float,
    yaw_rate: float,
    fy_front: float,
    fy_rear: float,
    beta_pseudo: float,
    beta_pseudo_std: float,
):
    """One deployed-filter step (initialising on the first call), with the pseudo update when
    beta_pseudo and its std are usable: (ok, beta_hat, beta_std)."""
    if aux[A_STEP] == 0.0:
        init_state(theta, yaw_rate, x, P, aux)
    ok = step(is_ukf, nz, p, theta, dt, x, P, aux, work, delta, vx, ay, yaw_rate, fy_front, fy_rear)
    if ok:
        ok = pseudo_update(is_ukf, theta, x, P, work, vx, beta_pseudo, beta_pseudo_std)
    beta, std = beta_and_std(x, P, vx)
    return ok, beta, std
