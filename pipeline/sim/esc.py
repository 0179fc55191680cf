"""Electronic stability control: a yaw-rate-error brake controller.

The reference yaw rate is the linear single-track steady state for the measured speed and road
wheel angle, capped by what the friction allows (|r| <= mu g / vx). Too much yaw (oversteer)
brakes the outer front wheel, too little (understeer) the inner rear wheel; torque grows with
the error past a dead band and the engine torque is cut while it acts. This is the textbook
structure (van Zanten, 'Bosch ESP systems: 5 years of experience', SAE 2000-01-1633), not any
production calibration.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# indices into the ESC parameter array (see esc_params)
EP_K_US, EP_WHEELBASE, EP_TH0, EP_TH1, EP_TH_US, EP_GAIN, EP_T_MAX, EP_DRIVE_CUT, EP_V_MIN = range(
    9
)


def esc_params(
    understeer_gradient: float,
    wheelbase: float,
    threshold: float = 0.03,
    threshold_rel: float = 0.08,
    threshold_understeer: float = 0.06,
    gain: float = 20000.0,
    torque_max: float = 2500.0,
    drive_cut: float = 0.2,
    v_min: float = 5.0,
) -> np.ndarray:
    """Controller calibration: dead band (rad/s, plus a share of |r_ref|), gain (N m per rad/s)."""
    return np.array(
        [
            understeer_gradient,
            wheelbase,
            threshold,
            threshold_rel,
            threshold_understeer,
            gain,
            torque_max,
            drive_cut,
            v_min,
        ],
        dtype=np.float64,
    )


@njit(cache=True)
def esc_brake(
    vx: float, yaw_rate: float, delta: float, g: float, ep: np.ndarray, torque: np.ndarray
) -> float:
    """Write per-wheel ESC brake torques (fl, fr, rl, rr) into `torque`; return the drive factor.

    A drive factor below 1 means the controller is active and cuts the engine torque.
    """
    torque[:] = 0.0
    if vx < ep[EP_V_MIN]:
        return 1.0
    r_ref = vx * delta / (ep[EP_WHEELBASE] + ep[EP_K_US] * vx * vx)
    # the controller assumes dry asphalt: it does not know the road's mu
    r_cap = 0.85 * g / vx
    if r_ref > r_cap:
        r_ref = r_cap
    elif r_ref < -r_cap:
        r_ref = -r_cap
    direction = 1.0 if r_ref >= 0.0 else -1.0
    if abs(r_ref) < 0.02:
        # nearly straight steering: the turn direction is the one the car is yawing in
        direction = 1.0 if yaw_rate >= 0.0 else -1.0
    excess = direction * (yaw_rate - r_ref)  # > 0: oversteer, < 0: understeer
    band = ep[EP_TH0] + ep[EP_TH1] * abs(r_ref)
    if excess > band:
        t = min(ep[EP_GAIN] * (excess - band), ep[EP_T_MAX])
        # outer front wheel: fr in a left turn, fl in a right turn
        torque[1 if direction > 0.0 else 0] = t
        return ep[EP_DRIVE_CUT]
    if -excess > band + ep[EP_TH_US] and abs(delta) > 0.01:
        t = min(ep[EP_GAIN] * (-excess - band - ep[EP_TH_US]), 0.6 * ep[EP_T_MAX])
        # inner rear wheel: rl in a left turn, rr in a right turn
        torque[2 if direction > 0.0 else 3] = t
        return ep[EP_DRIVE_CUT]
    return 1.0 if math.isfinite(excess) else 0.0
