"""Compiled EKF / UKF kernels for the single-track model (numba).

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

Pseudo-measurement of sideslip (the network-informed filters): after a sample's update,
`pseudo_update` may fuse an external beta estimate (a network's) as a sequential scalar update
with h(x) = atan2(vy, vx) and variance (pseudo_beta_scale * its std)^2, as filterpy would with a
second `update` call: the EKF with the Jacobian of h and the Joseph form, the UKF with sigma
points redrawn from the posterior of the first update. With uncorrelated noise the sequential
update equals a joint one up to re-linearising at the first update's posterior, and it leaves
the Y1/Y2 updates, and so their filterpy oracle, untouched.

The tyre-force adaptation (Eq. 6) compares the measured axle forces with the model forces at
the prior mean; a flag per axle switches on when |dF| > Tr and off when |dF| < Tr_low (the
hysteresis loop); while on, sigma = sigma_nom - r_max (1 - exp(-0.05 ((|dF| - Tr) / slope)^2)),
floored at SIGMA_FLOOR * sigma_nom so that R stays positive definite.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from pipeline.vehicle import (
    measurement_jacobian_trig,
    measurement_trig,
    transition_jacobian_trig,
    transition_trig,
)

# indices into theta, the per-candidate filter parameter vector
(
    T_SIGMA_VY,
    T_SIGMA_R,
    T_SIGMA_AY,
    T_SIGMA_YAW,
    T_SIGMA_FY_FRONT,
    T_SIGMA_FY_REAR,
    T_ADAPT,
    T_TR,
    T_TR_LOW,
    T_R_MAX,
    T_SLOPE,
    T_P0_VY,
    T_P0_R,
    T_UKF_ALPHA,
    T_UKF_BETA,
    T_UKF_KAPPA,
    T_PSEUDO_SCALE,
    T_BAND_CLIP,
) = range(18)
N_THETA = 18

# aux state: hysteresis flags, step counter, previous inputs (steering as tan and cos)
A_FLAG_FRONT, A_FLAG_REAR, A_STEP, A_TAN_PREV, A_COS_PREV, A_VX_PREV = range(6)
N_AUX = 6

# diagnostics columns written by run_manoeuvre; the innovations are measurement minus the
# prior's predicted measurement (filterpy's `.y`), NaN for a force column of Y1 and for beta
# where no pseudo-measurement was fused
(
    D_BETA_STD,
    D_VY,
    D_YAW_RATE,
    D_FY_FRONT,
    D_FY_REAR,
    D_ADAPT_FRONT,
    D_ADAPT_REAR,
    D_INNOV_AY,
    D_INNOV_YAW_RATE,
    D_INNOV_FY_FRONT,
    D_INNOV_FY_REAR,
    D_INNOV_BETA,
) = range(12)
N_DIAG = 12
# the innovation block of the diagnostics, in measurement order (ay, r, Fy_f, Fy_r, beta)
D_INNOV = D_INNOV_AY
N_INNOV = 5

# per-(candidate, manoeuvre) error statistics written by batch_errors: the beta error (sums of
# squares, counts, maxima; all and in the non-linear range), the consistency sums (NIS = y'
# S^-1 y of each update, NEES of beta = e^2 / beta_std^2) and the sums of squared innovations
# per measurement (the measurement error of the TSBO cost; 0 for a force channel of Y1)
(
    E_SSE,
    E_N,
    E_SSE_NL,
    E_N_NL,
    E_MAX,
    E_MAX_NL,
    E_NIS,
    E_NEES,
    E_SSI_AY,
    E_SSI_YAW_RATE,
    E_SSI_FY_FRONT,
    E_SSI_FY_REAR,
) = range(12)
N_ERR = 12
# the squared-innovation block, in measurement order (ay, r, Fy_f, Fy_r)
E_SSI = E_SSI_AY

SIGMA_FLOOR = 1e-3
# row offsets of the blocks in the work array: sigma points (5 x 2), sigmas through h (5 x 4),
# S, S^-1, Gauss-Jordan scratch (4 x 8), gain K and cross-covariance (2 x 4), z, h(x) (EKF),
# R, zp (UKF), and the pseudo-measurement row (beta of the 5 sigma points, then the innovation
# in column W_PB_INNOV, kept there so that a causal caller can read it after the step).
# Indexing one array (no slices) keeps numba from creating reference-counted views in the hot
# loop.
W_SIG, W_SH, W_S, W_SI, W_GJ, W_K, W_PXZ, W_Z, W_H, W_R, W_ZP, W_PB = (
    0,
    5,
    10,
    14,
    18,
    22,
    24,
    26,
    27,
    28,
    29,
    30,
)
W_PB_INNOV = 5
WORK_ROWS = 31
WORK_COLS = 8


@nb.njit(cache=True, inline="always")
def _invert_spd(w: np.ndarray, n: int) -> bool:
    """Invert S (rows W_S..) into SI (rows W_SI..) by Gauss-Jordan without pivoting, using
    rows W_GJ.. as the n x 2n scratch block. False when a pivot is not positive, which for a
    symmetric matrix means it is not positive definite (the divergence test for S)."""
    for i in range(n):
        for j in range(n):
            w[W_GJ + i, j] = w[W_S + i, j]
            w[W_GJ + i, n + j] = 1.0 if i == j else 0.0
    for c in range(n):
        piv = w[W_GJ + c, c]
        if not piv > 0.0 or not math.isfinite(piv):
            return False
        inv_piv = 1.0 / piv
        for j in range(2 * n):
            w[W_GJ + c, j] *= inv_piv
        for i in range(n):
            if i != c:
                f = w[W_GJ + i, c]
                if f != 0.0:
                    for j in range(2 * n):
                        w[W_GJ + i, j] -= f * w[W_GJ + c, j]
    for i in range(n):
        for j in range(n):
            w[W_SI + i, j] = w[W_GJ + i, n + j]
    return True


@nb.njit(cache=True, inline="always")
def _healthy(x: np.ndarray, P: np.ndarray) -> bool:
    """The divergence test after an update: P positive definite, state and P finite."""
    det = P[0, 0] * P[1, 1] - P[0, 1] * P[1, 0]
    ok = P[0, 0] > 0.0 and P[1, 1] > 0.0 and det > 0.0
    return ok and math.isfinite(x[0]) and math.isfinite(x[1]) and math.isfinite(det)


@nb.njit(cache=True, inline="always")
def _sigma_points(x: np.ndarray, P: np.ndarray, lam: float, w: np.ndarray) -> bool:
    """Merwe scaled sigma points of a 2-state Gaussian into rows W_SIG.., ordered as filterpy
    orders them: the upper Cholesky factor U of (n + lambda) P (reading P's upper triangle, as
    scipy.linalg.cholesky does), sigma_{1+k} = x + U[k], sigma_{3+k} = x - U[k]."""
    s = 2.0 + lam
    a = s * P[0, 0]
    b = s * P[0, 1]
    d = s * P[1, 1]
    if not a > 0.0:
        return False
    u00 = math.sqrt(a)
    u01 = b / u00
    rem = d - u01 * u01
    if not rem > 0.0:
        return False
    u11 = math.sqrt(rem)
    w[W_SIG, 0] = x[0]
    w[W_SIG, 1] = x[1]
    w[W_SIG + 1, 0] = x[0] + u00
    w[W_SIG + 1, 1] = x[1] + u01
    w[W_SIG + 2, 0] = x[0]
    w[W_SIG + 2, 1] = x[1] + u11
    w[W_SIG + 3, 0] = x[0] - u00
    w[W_SIG + 3, 1] = x[1] - u01
    w[W_SIG + 4, 0] = x[0]
    w[W_SIG + 4, 1] = x[1] - u11
    return True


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


@nb.njit(cache=True)
def pseudo_update(
    is_ukf: bool,
    theta: np.ndarray,
    x: np.ndarray,
    P: np.ndarray,
    w: np.ndarray,
    vx: float,
    beta_pseudo: float,
    beta_pseudo_std: float,
) -> bool:
    """The sequential scalar update with an external beta after `step`; False on divergence.
    A sample without a usable pseudo-measurement (NaN, std not > 0, or a non-finite variance)
    is left alone. The innovation goes to w[W_PB, W_PB_INNOV] (NaN when skipped)."""
    w[W_PB, W_PB_INNOV] = np.nan
    r = (theta[T_PSEUDO_SCALE] * beta_pseudo_std) ** 2
    if not (math.isfinite(beta_pseudo) and beta_pseudo_std > 0.0 and math.isfinite(r)):
        return True
    if is_ukf:
        alpha = theta[T_UKF_ALPHA]
        lam = alpha * alpha * (2.0 + theta[T_UKF_KAPPA]) - 2.0
        wc_i = 0.5 / (2.0 + lam)
        wm0 = lam / (2.0 + lam)
        wc0 = wm0 + (1.0 - alpha * alpha + theta[T_UKF_BETA])
        if not _sigma_points(x, P, lam, w):
            return False
        zp = 0.0
        for i in range(5):
            hb = math.atan2(w[W_SIG + i, 0], vx)
            w[W_PB, i] = hb
            zp += (wm0 if i == 0 else wc_i) * hb
        s = 0.0
        pxz0 = 0.0
        pxz1 = 0.0
        for i in range(5):
            wi = wc0 if i == 0 else wc_i
            e = w[W_PB, i] - zp
            s += wi * e * e
            pxz0 += wi * (w[W_SIG + i, 0] - x[0]) * e
            pxz1 += wi * (w[W_SIG + i, 1] - x[1]) * e
        s += r
        if not s > 0.0 or not math.isfinite(s):
            return False
        k0 = pxz0 / s
        k1 = pxz1 / s
        y = beta_pseudo - zp
        x[0] += k0 * y
        x[1] += k1 * y
        # P -= K S K'
        P[0, 0] -= k0 * s * k0
        P[0, 1] -= k0 * s * k1
        P[1, 0] -= k1 * s * k0
        P[1, 1] -= k1 * s * k1
    else:
        vy = x[0]
        hv = vx / (vx * vx + vy * vy)  # d atan2(vy, vx) / d vy; beta does not depend on r
        ph0 = P[0, 0] * hv
        ph1 = P[1, 0] * hv
        s = hv * ph0 + r
        if not s > 0.0 or not math.isfinite(s):
            return False
        k0 = ph0 / s
        k1 = ph1 / s
        y = beta_pseudo - math.atan2(vy, vx)
        x[0] += k0 * y
        x[1] += k1 * y
        # Joseph form with H = (hv, 0): I - K H = [[1 - k0 hv, 0], [-k1 hv, 1]]
        i00 = 1.0 - k0 * hv
        i10 = -k1 * hv
        t00 = i00 * P[0, 0]
        t01 = i00 * P[0, 1]
        t10 = i10 * P[0, 0] + P[1, 0]
        t11 = i10 * P[0, 1] + P[1, 1]
        P[0, 0] = t00 * i00 + k0 * r * k0
        P[0, 1] = t00 * i10 + t01 + k0 * r * k1
        P[1, 0] = t10 * i00 + k1 * r * k0
        P[1, 1] = t10 * i10 + t11 + k1 * r * k1
    w[W_PB, W_PB_INNOV] = y
    return _healthy(x, P)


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
    `order` (filters.balanced_order: each thread takes one contiguous block of it). out[s, m]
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
