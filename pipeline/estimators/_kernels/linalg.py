"""The kernels' inlined linear algebra on the work array: the Gauss-Jordan inverse of S, the
divergence test, and the Merwe scaled sigma points of the 2-state Gaussian."""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from pipeline.estimators._kernels.layout import W_GJ, W_S, W_SI, W_SIG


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
