"""What the field does to a real car's inertial channels before an estimator sees them.

Each function takes a run's channels (canonical names, SI) and returns the compensated ones;
all are causal (they use no sample after the one they correct), so the filters' deployable
protocol and the networks' causal one can use them as the zero-phase protocol does. The
effects they undo are those `pipeline.sim.realism` gives the proving ground's `test_track`
sensors and a real logger gives a real car (docs/realism.md):

- `roll_compensated_ay`: an accelerometer fixed to the body reads gravity through the body's
  roll, ay_m = ay cos(phi) + g sin(phi), and the body rolls with ay (the roll gradient);
- `lever_arm_to_cg`: an IMU away from the CG reads the yaw acceleration and the centripetal
  terms of its offset;
- `can_latency`: the CAN's channels (vx, steering) arrive later than the IMU's; the lag is
  estimated from the two channels that see the same motion, d(vx)/dt and ax;
- `reference_speed`: the ABS's wheel speeds carry the wheels' slip; braking slip makes the
  speed of the slowest wheels read low, drive slip the fastest high.
"""

from __future__ import annotations

import numpy as np
from scipy import signal

G = 9.80665  # the accelerometer's g (pipeline.sim.sensors.G_STANDARD)


def roll_compensated_ay(ay_measured: np.ndarray, roll_gradient: float) -> np.ndarray:
    """The CG's ay from a body-fixed accelerometer's, for a body that rolls by
    phi = roll_gradient * ay (rad per m/s^2, positive: rolls out of the turn, ISO 8855).

    Solves ay_m = ay cos(phi) + g sin(phi) by Newton's method pointwise (it converges in a
    few steps: the map is monotonic for any roll gradient of a road car).
    """
    ay_measured = np.asarray(ay_measured, dtype=float)
    ay = ay_measured / (1.0 + G * roll_gradient)  # the small-angle solution
    for _ in range(6):
        phi = roll_gradient * ay
        residual = ay * np.cos(phi) + G * np.sin(phi) - ay_measured
        slope = np.cos(phi) - ay * roll_gradient * np.sin(phi) + G * roll_gradient * np.cos(phi)
        ay = ay - residual / slope
    return ay


def causal_derivative(values: np.ndarray, rate_hz: float, cutoff_hz: float) -> np.ndarray:
    """d/dt of a noisy signal, low-passed causally (2nd-order Butterworth) before the backward
    difference: a yaw acceleration usable in real time, delayed by the low-pass."""
    sos = signal.butter(2, cutoff_hz, fs=rate_hz, output="sos")
    values = np.asarray(values, dtype=float)
    smooth = signal.sosfilt(sos, values - values[0]) + values[0]
    return np.concatenate([[0.0], np.diff(smooth) * rate_hz])


def lever_arm_to_cg(
    ax: np.ndarray,
    ay: np.ndarray,
    yaw_rate: np.ndarray,
    position: tuple[float, float],
    rate_hz: float,
    yaw_acceleration_hz: float = 5.0,
) -> tuple[np.ndarray, np.ndarray]:
    """ax and ay at the CG from an IMU at `position` (x forward, y left of the CG, m), planar:
    a_imu = a_cg + r_dot x r_s + r x (r x r_s). The yaw acceleration is the causal derivative
    of the yaw rate (`causal_derivative` low-passed at yaw_acceleration_hz)."""
    x, y = position
    r = np.asarray(yaw_rate, dtype=float)
    r_dot = causal_derivative(r, rate_hz, yaw_acceleration_hz)
    ax_cg = np.asarray(ax, dtype=float) + r_dot * y + r * r * x
    ay_cg = np.asarray(ay, dtype=float) - r_dot * x + r * r * y
    return ax_cg, ay_cg


def can_latency(
    vx: np.ndarray,
    ax: np.ndarray,
    rate_hz: float,
    max_lag_s: float = 0.2,
    smoothing_hz: float = 2.0,
) -> float:
    """How much later (s) the CAN's vx arrives than the IMU's ax: the lag that best aligns
    d(vx)/dt with ax, both low-passed alike (zero phase: this is an estimate over the whole
    run, not a correction of a sample), to a fraction of a sample by a parabola through the
    correlation's peak. Positive: vx is late."""
    sos = signal.butter(2, smoothing_hz, fs=rate_hz, output="sos")
    dvx = signal.sosfiltfilt(sos, np.gradient(np.asarray(vx, dtype=float)) * rate_hz)
    acc = signal.sosfiltfilt(sos, np.asarray(ax, dtype=float))
    dvx, acc = dvx - dvx.mean(), acc - acc.mean()
    max_lag = int(round(max_lag_s * rate_hz))
    lags = np.arange(-max_lag, max_lag + 1)
    n = dvx.size
    score = np.array(
        [np.dot(dvx[max(k, 0) : n + min(k, 0)], acc[max(-k, 0) : n - max(k, 0)]) for k in lags]
    )
    i = int(np.argmax(score))
    shift = 0.0
    if 0 < i < lags.size - 1:
        a, b, c = score[i - 1], score[i], score[i + 1]
        denominator = a - 2.0 * b + c
        shift = 0.5 * (a - c) / denominator if denominator != 0.0 else 0.0
    return float((lags[i] + shift) / rate_hz)


def reference_speed(wheel_speeds: np.ndarray, ax: np.ndarray, brake_ax: float = -0.5) -> np.ndarray:
    """The vehicle speed from four wheel speeds (columns, m/s) as an ABS computes it: the
    fastest wheel while braking (ax below `brake_ax`, m/s^2: every wheel slips backwards), the
    slowest otherwise (a driven wheel slips forwards), so the slip of the wheels that slip
    most is left out."""
    wheel_speeds = np.asarray(wheel_speeds, dtype=float)
    braking = np.asarray(ax, dtype=float) < brake_ax
    return np.where(braking, wheel_speeds.max(axis=1), wheel_speeds.min(axis=1))
