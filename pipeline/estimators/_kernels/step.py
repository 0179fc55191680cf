"""One compiled EKF / UKF step for the single-track model (numba).

The four estimators share one step function: `is_ukf` picks the EKF or UKF propagation, `nz`
picks the measurement set (2: Y1 = ay, r; 4: Y2 adds the axle lateral forces with the Eq. 6
adaptation and its hysteresis). The step follows filterpy's ExtendedKalmanFilter (Joseph-form
update) and UnscentedKalmanFilter with MerweScaledSigmaPoints operation for operation, so that
filterpy is a bit-for-bit-close oracle (tests/test_filters.py):

  EKF  predict: A = df/dx(x), x = f(x), P = A P A' + Q
       update:  S = H P H' + R, K = P H' S^-1, x += K (z - h(x)),
                P = (I - K H) P (I - K H)' + K R K'
  UKF  predict: sigma points of (x, P), propagated; x, P = UT(.) + Q; sigma points redrawn
                from the prior (filterpy does this at the end of predict)
       update:  sigmas through h; zp, S = UT(.) + R; K = Pxz S^-1; x += K (z - zp);
                P -= K S K'

Step k = 0 is an update of the initial state only; step k >= 1 predicts with the previous
sample's inputs (explicit Euler) and updates with the current sample.

The pseudo-measurement of sideslip, fused after a sample's step, is in pseudo.py.

The tyre-force adaptation (Eq. 6) compares the measured axle forces with the model forces at
the prior mean; a flag per axle switches on when |dF| > Tr and off when |dF| < Tr_low (the
hysteresis loop); while on, sigma = sigma_nom - r_max (1 - exp(-0.05 ((|dF| - Tr) / slope)^2)),
floored at SIGMA_FLOOR * sigma_nom so that R stays positive definite.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from pipeline.estimators._kernels.layout import (
    A_COS_PREV,
    A_FLAG_FRONT,
    A_FLAG_REAR,
    A_STEP,
    A_TAN_PREV,
    A_VX_PREV,
    T_ADAPT,
    T_BAND_CLIP,
    T_P0_R,
    T_P0_VY,
    T_R_MAX,
    T_SIGMA_AY,
    T_SIGMA_FY_FRONT,
    T_SIGMA_FY_REAR,
    T_SIGMA_R,
    T_SIGMA_VY,
    T_SIGMA_YAW,
    T_SLOPE,
    T_TR,
    T_TR_LOW,
    T_UKF_ALPHA,
    T_UKF_BETA,
    T_UKF_KAPPA,
    W_GJ,
    W_H,
    W_K,
    W_PXZ,
    W_R,
    W_S,
    W_SH,
    W_SI,
    W_SIG,
    W_Z,
    W_ZP,
)
from pipeline.estimators._kernels.linalg import _healthy, _invert_spd, _sigma_points
from pipeline.vehicle import (
    measurement_jacobian_trig,
    measurement_trig,
    transition_jacobian_trig,
    transition_trig,
)

SIGMA_FLOOR = 1e-3


@nb.njit(cache=True)
def adapted_sigma(
    sigma_nom: float,
    dforce: float,
    flag: float,
    tr: float,
    tr_low: float,
    r_max: float,
    slope: float,
    band_clip: bool = False,
):
    """Eq. 6 with the hysteresis loop: returns (sigma, new flag). Inside the band
    (tr_low <= dF < tr, flag on) the literal Eq. 6 squares the negative dF - tr, so the
    reduction grows again as the mismatch shrinks; `band_clip` reads it as max(dF - tr, 0):
    no reduction until the mismatch exceeds tr."""
    if flag > 0.5:
        if dforce < tr_low:
            flag = 0.0
    elif dforce > tr:
        flag = 1.0
    if flag < 0.5:
        return sigma_nom, flag
    excess = dforce - tr
    if band_clip and excess < 0.0:
        excess = 0.0
    q = excess / slope
    sigma = sigma_nom - r_max * (1.0 - math.exp(-0.05 * q * q))
    return max(sigma, SIGMA_FLOOR * sigma_nom), flag


@nb.njit(cache=True)
def init_state(
    theta: np.ndarray, yaw_rate0: float, x: np.ndarray, P: np.ndarray, aux: np.ndarray
) -> None:
    """Initial state: no lateral velocity, the measured yaw rate; diagonal P0."""
    x[0] = 0.0
    x[1] = yaw_rate0
    P[0, 0] = theta[T_P0_VY] ** 2
    P[0, 1] = 0.0
    P[1, 0] = 0.0
    P[1, 1] = theta[T_P0_R] ** 2
    for i in range(aux.shape[0]):
        aux[i] = 0.0


@nb.njit(cache=True)
def step(
    is_ukf: bool,
    nz: int,
    p: np.ndarray,
    theta: np.ndarray,
    dt: float,
    x: np.ndarray,
    P: np.ndarray,
    aux: np.ndarray,
    w: np.ndarray,
    delta: float,
    vx: float,
    ay: float,
    yaw_rate: float,
    fy_front: float,
    fy_rear: float,
) -> bool:
    """One filter step in place on (x, P, aux), `w` the work array; False on divergence."""
    alpha = theta[T_UKF_ALPHA]
    lam = alpha * alpha * (2.0 + theta[T_UKF_KAPPA]) - 2.0
    wc_i = 0.5 / (2.0 + lam)
    wm0 = lam / (2.0 + lam)
    wc0 = wm0 + (1.0 - alpha * alpha + theta[T_UKF_BETA])
    q_vy = theta[T_SIGMA_VY] ** 2
    q_r = theta[T_SIGMA_R] ** 2

    # ---- predict (not at the first sample: that is an update of the initial state)
    if aux[A_STEP] != 0.0:
        tan_p = aux[A_TAN_PREV]
        cos_p = aux[A_COS_PREV]
        vx_p = aux[A_VX_PREV]
        if is_ukf:
            if not _sigma_points(x, P, lam, w):
                return False
            m0 = 0.0
            m1 = 0.0
            for i in range(5):
                a0, a1 = transition_trig(
                    w[W_SIG + i, 0], w[W_SIG + i, 1], tan_p, cos_p, vx_p, p, dt
                )
                w[W_SIG + i, 0] = a0
                w[W_SIG + i, 1] = a1
                wi = wm0 if i == 0 else wc_i
                m0 += wi * a0
                m1 += wi * a1
            p00 = 0.0
            p01 = 0.0
            p11 = 0.0
            for i in range(5):
                wi = wc0 if i == 0 else wc_i
                e0 = w[W_SIG + i, 0] - m0
                e1 = w[W_SIG + i, 1] - m1
                p00 += wi * e0 * e0
                p01 += wi * e0 * e1
                p11 += wi * e1 * e1
            x[0] = m0
            x[1] = m1
            P[0, 0] = p00 + q_vy
            P[0, 1] = p01
            P[1, 0] = p01
            P[1, 1] = p11 + q_r
        else:
            a00, a01, a10, a11 = transition_jacobian_trig(x[0], x[1], tan_p, cos_p, vx_p, p, dt)
            x[0], x[1] = transition_trig(x[0], x[1], tan_p, cos_p, vx_p, p, dt)
            # P = A P A' + Q, as filterpy: (A P) A'
            t00 = a00 * P[0, 0] + a01 * P[1, 0]
            t01 = a00 * P[0, 1] + a01 * P[1, 1]
            t10 = a10 * P[0, 0] + a11 * P[1, 0]
            t11 = a10 * P[0, 1] + a11 * P[1, 1]
            P[0, 0] = t00 * a00 + t01 * a01 + q_vy
            P[0, 1] = t00 * a10 + t01 * a11
            P[1, 0] = t10 * a00 + t11 * a01
            P[1, 1] = t10 * a10 + t11 * a11 + q_r

    # ---- measurement noise, with the tyre-force adaptation at the prior mean
    tan_d = math.tan(delta)
    cos_d = math.cos(delta)
    h_ay, h_r, h_ff, h_fr = measurement_trig(x[0], x[1], tan_d, cos_d, vx, p)
    w[W_Z, 0] = ay
    w[W_Z, 1] = yaw_rate
    w[W_R, 0] = theta[T_SIGMA_AY] ** 2
    w[W_R, 1] = theta[T_SIGMA_YAW] ** 2
    if nz == 4:
        w[W_Z, 2] = fy_front
        w[W_Z, 3] = fy_rear
        s_f = theta[T_SIGMA_FY_FRONT]
        s_r = theta[T_SIGMA_FY_REAR]
        if theta[T_ADAPT] > 0.5:
            tr = theta[T_TR]
            tr_low = theta[T_TR_LOW]
            r_max = theta[T_R_MAX]
            slope = theta[T_SLOPE]
            clip = theta[T_BAND_CLIP] > 0.5
            s_f, aux[A_FLAG_FRONT] = adapted_sigma(
                s_f, abs(fy_front - h_ff), aux[A_FLAG_FRONT], tr, tr_low, r_max, slope, clip
            )
            s_r, aux[A_FLAG_REAR] = adapted_sigma(
                s_r, abs(fy_rear - h_fr), aux[A_FLAG_REAR], tr, tr_low, r_max, slope, clip
            )
        w[W_R, 2] = s_f * s_f
        w[W_R, 3] = s_r * s_r

    # ---- update
    if is_ukf:
        if not _sigma_points(x, P, lam, w):
            return False
        for i in range(5):
            m_ay, m_r, m_ff, m_fr = measurement_trig(
                w[W_SIG + i, 0], w[W_SIG + i, 1], tan_d, cos_d, vx, p
            )
            w[W_SH + i, 0] = m_ay
            w[W_SH + i, 1] = m_r
            w[W_SH + i, 2] = m_ff
            w[W_SH + i, 3] = m_fr
        for j in range(nz):
            acc = wm0 * w[W_SH, j]
            for i in range(1, 5):
                acc += wc_i * w[W_SH + i, j]
            w[W_ZP, j] = acc
        for a in range(nz):
            for b in range(nz):
                acc = 0.0
                for i in range(5):
                    wi = wc0 if i == 0 else wc_i
                    acc += wi * (w[W_SH + i, a] - w[W_ZP, a]) * (w[W_SH + i, b] - w[W_ZP, b])
                w[W_S + a, b] = acc
            w[W_S + a, a] += w[W_R, a]
        for a in range(2):
            for b in range(nz):
                acc = 0.0
                for i in range(5):
                    wi = wc0 if i == 0 else wc_i
                    acc += wi * (w[W_SIG + i, a] - x[a]) * (w[W_SH + i, b] - w[W_ZP, b])
                w[W_PXZ + a, b] = acc
        if not _invert_spd(w, nz):
            return False
        for a in range(2):
            for b in range(nz):
                acc = 0.0
                for c in range(nz):
                    acc += w[W_PXZ + a, c] * w[W_SI + c, b]
                w[W_K + a, b] = acc
        for a in range(2):
            acc = 0.0
            for b in range(nz):
                acc += w[W_K + a, b] * (w[W_Z, b] - w[W_ZP, b])
            x[a] += acc
        # P -= K S K'
        for a in range(2):
            for b in range(2):
                acc = 0.0
                for c in range(nz):
                    ks = 0.0
                    for d in range(nz):
                        ks += w[W_S + c, d] * w[W_K + b, d]
                    acc += w[W_K + a, c] * ks
                w[W_GJ + a, b] = acc
        P[0, 0] -= w[W_GJ, 0]
        P[0, 1] -= w[W_GJ, 1]
        P[1, 0] -= w[W_GJ + 1, 0]
        P[1, 1] -= w[W_GJ + 1, 1]
    else:
        j00, j01, j20, j21, j30, j31 = measurement_jacobian_trig(x[0], x[1], tan_d, cos_d, vx, p)
        # H rows as (hv, hr) per measurement
        w[W_H, 0] = h_ay
        w[W_H, 1] = h_r
        w[W_H, 2] = h_ff
        w[W_H, 3] = h_fr
        for b in range(nz):
            if b == 0:
                hv, hr = j00, j01
            elif b == 1:
                hv, hr = 0.0, 1.0
            elif b == 2:
                hv, hr = j20, j21
            else:
                hv, hr = j30, j31
            # H stored transposed in the sigma rows: w[W_SIG + 0/1, b] = (dh_b/dvy, dh_b/dr)
            w[W_SIG, b] = hv
            w[W_SIG + 1, b] = hr
            # P H' (2 x nz)
            w[W_PXZ, b] = P[0, 0] * hv + P[0, 1] * hr
            w[W_PXZ + 1, b] = P[1, 0] * hv + P[1, 1] * hr
        for a in range(nz):
            for b in range(nz):
                w[W_S + a, b] = w[W_SIG, a] * w[W_PXZ, b] + w[W_SIG + 1, a] * w[W_PXZ + 1, b]
            w[W_S + a, a] += w[W_R, a]
        if not _invert_spd(w, nz):
            return False
        for a in range(2):
            for b in range(nz):
                acc = 0.0
                for c in range(nz):
                    acc += w[W_PXZ + a, c] * w[W_SI + c, b]
                w[W_K + a, b] = acc
        for a in range(2):
            acc = 0.0
            for b in range(nz):
                acc += w[W_K + a, b] * (w[W_Z, b] - w[W_H, b])
            x[a] += acc
        # Joseph form: P = (I - K H) P (I - K H)' + K R K'
        i00 = 1.0
        i01 = 0.0
        i10 = 0.0
        i11 = 1.0
        for c in range(nz):
            i00 -= w[W_K, c] * w[W_SIG, c]
            i01 -= w[W_K, c] * w[W_SIG + 1, c]
            i10 -= w[W_K + 1, c] * w[W_SIG, c]
            i11 -= w[W_K + 1, c] * w[W_SIG + 1, c]
        t00 = i00 * P[0, 0] + i01 * P[1, 0]
        t01 = i00 * P[0, 1] + i01 * P[1, 1]
        t10 = i10 * P[0, 0] + i11 * P[1, 0]
        t11 = i10 * P[0, 1] + i11 * P[1, 1]
        k00 = 0.0
        k01 = 0.0
        k11 = 0.0
        for c in range(nz):
            rc = w[W_R, c]
            k00 += w[W_K, c] * rc * w[W_K, c]
            k01 += w[W_K, c] * rc * w[W_K + 1, c]
            k11 += w[W_K + 1, c] * rc * w[W_K + 1, c]
        P[0, 0] = t00 * i00 + t01 * i01 + k00
        P[0, 1] = t00 * i10 + t01 * i11 + k01
        P[1, 0] = t10 * i00 + t11 * i01 + k01
        P[1, 1] = t10 * i10 + t11 * i11 + k11

    aux[A_STEP] += 1.0
    aux[A_TAN_PREV] = tan_d
    aux[A_COS_PREV] = cos_d
    aux[A_VX_PREV] = vx
    return _healthy(x, P)
