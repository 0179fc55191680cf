"""The pseudo-measurement of sideslip (the network-informed filters), compiled (numba).

After a sample's update,
`pseudo_update` may fuse an external beta estimate (a network's) as a sequential scalar update
with h(x) = atan2(vy, vx) and variance (pseudo_beta_scale * its std)^2, as filterpy would with a
second `update` call: the EKF with the Jacobian of h and the Joseph form, the UKF with sigma
points redrawn from the posterior of the first update. With uncorrelated noise the sequential
update equals a joint one up to re-linearising at the first update's posterior, and it leaves
the Y1/Y2 updates, and so their filterpy oracle, untouched.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from pipeline.estimators._kernels.layout import (
    T_PSEUDO_SCALE,
    T_UKF_ALPHA,
    T_UKF_BETA,
    T_UKF_KAPPA,
    W_PB,
    W_PB_INNOV,
    W_SIG,
)
from pipeline.estimators._kernels.linalg import _healthy, _sigma_points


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
