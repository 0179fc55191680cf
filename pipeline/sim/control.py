"""The driver's closed loops, compiled: path following (preview) and speed / deceleration control.

Path following is pure pursuit on a preview point (Coulter 1992) plus the steady-state
understeer feed-forward K * vx^2 * kappa that a practised test driver applies: without it a
pure-pursuit driver settles outside the line in every long corner. Speed control is a PI loop on
the speed error with the driving resistances fed forward.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# columns of a path array
PATH_X, PATH_Y, PATH_PSI, PATH_KAPPA, PATH_V = range(5)
# indices into the driver parameter array (see drivers.driver_params)
(
    DP_PREVIEW_T,
    DP_PREVIEW_MIN,
    DP_K_US,
    DP_KP_V,
    DP_KI_V,
    DP_STEER_RATE,
    DP_KP_AX,
    DP_KI_AX,
    DP_E_ABORT,
    DP_BETA_ABORT,
    DP_V_STOP,
) = range(11)


@njit(cache=True)
def nearest_index(path: np.ndarray, closed: bool, x: float, y: float, i_last: int) -> int:
    """The path point nearest to (x, y), searched in a window ahead of the last one."""
    n = path.shape[0]
    best = i_last
    best_d = 1e300
    for offset in range(-20, 400):
        j = i_last + offset
        if closed:
            j = j % n
        elif j < 0 or j >= n:
            continue
        dxp = path[j, PATH_X] - x
        dyp = path[j, PATH_Y] - y
        d = dxp * dxp + dyp * dyp
        if d < best_d:
            best_d = d
            best = j
    return best


@njit(cache=True)
def lateral_error(path: np.ndarray, i: int, x: float, y: float) -> float:
    """Signed distance of (x, y) from the path at point i, positive to the left of the path."""
    psi = path[i, PATH_PSI]
    return -(x - path[i, PATH_X]) * math.sin(psi) + (y - path[i, PATH_Y]) * math.cos(psi)


@njit(cache=True)
def path_steer(
    path: np.ndarray,
    closed: bool,
    i_near: int,
    x: float,
    y: float,
    psi: float,
    vx: float,
    ds: float,
    wheelbase: float,
    dp: np.ndarray,
) -> float:
    """Road wheel angle that steers towards the preview point."""
    n = path.shape[0]
    preview = dp[DP_PREVIEW_MIN] + dp[DP_PREVIEW_T] * abs(vx)
    j = i_near + int(preview / ds)
    jm = i_near + int(0.5 * preview / ds)
    if closed:
        j = j % n
        jm = jm % n
    else:
        j = min(j, n - 1)
        jm = min(jm, n - 1)
    dxp = path[j, PATH_X] - x
    dyp = path[j, PATH_Y] - y
    xv = dxp * math.cos(psi) + dyp * math.sin(psi)
    yv = -dxp * math.sin(psi) + dyp * math.cos(psi)
    d2 = max(xv * xv + yv * yv, 1.0)
    delta = math.atan(2.0 * wheelbase * yv / d2)
    return delta + dp[DP_K_US] * vx * vx * path[jm, PATH_KAPPA]


@njit(cache=True)
def resistance_force(vx: float, mass: float, g: float, vp_cda_rho: float, frr: float) -> float:
    """Aerodynamic drag plus rolling resistance, N (positive opposes forward motion)."""
    return 0.5 * vp_cda_rho * vx * abs(vx) + frr * mass * g
