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

`compensate` applies the switched-on ones to a cleaned run (params.yaml `compensate:`, read by
the clean stage and by `sideslip predict`, so training and deployment see the same inputs) and
keeps, per compensation, a column with what it changed, so that a tuned estimator can be
scored with one compensation taken back out (`uncompensated`: the ablation, no retuning).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy import signal

log = logging.getLogger(__name__)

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


def _lag_scores(
    vx: np.ndarray, ax: np.ndarray, rate_hz: float, max_lag: int, smoothing_hz: float
) -> np.ndarray:
    """Correlation of d(vx)/dt with ax at each lag -max_lag..max_lag samples (unnormalised:
    a run with more speed change weighs more when runs are pooled)."""
    sos = signal.butter(2, smoothing_hz, fs=rate_hz, output="sos")
    dvx = signal.sosfiltfilt(sos, np.gradient(np.asarray(vx, dtype=float)) * rate_hz)
    acc = signal.sosfiltfilt(sos, np.asarray(ax, dtype=float))
    dvx, acc = dvx - dvx.mean(), acc - acc.mean()
    n = dvx.size
    return np.array(
        [
            np.dot(dvx[max(k, 0) : n + min(k, 0)], acc[max(-k, 0) : n - max(k, 0)])
            for k in range(-max_lag, max_lag + 1)
        ]
    )


def _peak_lag(score: np.ndarray, max_lag: int, rate_hz: float) -> float:
    """The lag (s) of the correlation's peak, to a fraction of a sample by a parabola."""
    i = int(np.argmax(score))
    shift = 0.0
    if 0 < i < score.size - 1:
        a, b, c = score[i - 1], score[i], score[i + 1]
        denominator = a - 2.0 * b + c
        shift = 0.5 * (a - c) / denominator if denominator != 0.0 else 0.0
    return float((i - max_lag + shift) / rate_hz)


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
    return campaign_latency([(vx, ax)], rate_hz, max_lag_s, smoothing_hz)


def campaign_latency(
    runs: Sequence[tuple[np.ndarray, np.ndarray]],
    rate_hz: float,
    max_lag_s: float = 0.2,
    smoothing_hz: float = 2.0,
) -> float:
    """`can_latency` over several runs (vx, ax) of one car: their correlations summed before
    the peak is taken. The lag is the car's wiring, the same in every run, and a steady run
    (a skidpad: d(vx)/dt near zero) cannot place it alone."""
    max_lag = int(round(max_lag_s * rate_hz))
    usable = [(vx, ax) for vx, ax in runs if len(vx) > 2 * max_lag + 12]
    if not usable:
        return 0.0
    score = sum(_lag_scores(vx, ax, rate_hz, max_lag, smoothing_hz) for vx, ax in usable)
    return _peak_lag(score, max_lag, rate_hz)


def reference_speed(wheel_speeds: np.ndarray, ax: np.ndarray, brake_ax: float = -0.5) -> np.ndarray:
    """The vehicle speed from four wheel speeds (columns, m/s) as an ABS computes it: the
    fastest wheel while braking (ax below `brake_ax`, m/s^2: every wheel slips backwards), the
    slowest otherwise (a driven wheel slips forwards), so the slip of the wheels that slip
    most is left out."""
    wheel_speeds = np.asarray(wheel_speeds, dtype=float)
    braking = np.asarray(ax, dtype=float) < brake_ax
    return np.where(braking, wheel_speeds.max(axis=1), wheel_speeds.min(axis=1))


# the order they are applied in: the CAN group aligned with the IMU first, then the IMU's
# accelerations moved to the CG, then the CG's ay freed of the roll (the roll gradient relates
# the CG's ay to the roll)
COMPENSATIONS = ("can_latency", "lever_arm", "roll")
CAN_CHANNELS = ("vx", "delta")


@dataclass(frozen=True)
class CompensationConfig:
    """params.yaml `compensate:`: which compensations the clean stage applies, and what the
    user knows of the car's sensors for them (docs/realism.md). All off: the cleaned data
    are what was logged."""

    can_latency: bool  # estimate the CAN's lag behind the IMU over the campaign, undo it
    max_latency_s: float  # the largest lag searched for, s
    lever_arm: bool  # move the IMU's ax and ay to the CG
    imu_position: Sequence[float]  # (x forward, y left) of the IMU from the CG, m
    yaw_acceleration_hz: float  # low-pass of the yaw rate before its derivative (lever arm)
    roll: bool  # take gravity through the body's roll out of ay
    roll_gradient_deg_per_g: float  # body roll per g of lateral acceleration, deg/g

    @property
    def enabled(self) -> tuple[str, ...]:
        return tuple(name for name in COMPENSATIONS if getattr(self, name))


def correction_column(name: str, channel: str) -> str:
    """The column with what compensation `name` added to `channel`."""
    return f"correction_{name}_{channel}"


def estimate_latency(
    frames: Mapping[str, pd.DataFrame], cfg: CompensationConfig, rate_hz: float
) -> float | None:
    """The campaign's CAN latency (s) when `cfg` compensates it, else None."""
    if not cfg.can_latency:
        return None
    runs = [(f["vx"].to_numpy(), f["ax"].to_numpy()) for f in frames.values()]
    return campaign_latency(runs, rate_hz, cfg.max_latency_s)


def compensate(
    frame: pd.DataFrame, cfg: CompensationConfig, rate_hz: float, latency_s: float | None
) -> pd.DataFrame:
    """A copy of a cleaned run with `cfg`'s compensations applied, in COMPENSATIONS' order,
    and a `correction_column` per compensation and channel it changed. `latency_s` is the
    CAN's lag (estimate_latency): its channels are read `latency_s` later, which uses that
    much of the future at the run's end (held there), the price of aligning a log offline."""
    out = frame.copy()

    def record(name: str, channel: str, values: np.ndarray) -> None:
        out[correction_column(name, channel)] = values - out[channel].to_numpy()
        out[channel] = values

    if cfg.can_latency and latency_s:
        t = out["t"].to_numpy()
        for channel in CAN_CHANNELS:
            record("can_latency", channel, np.interp(t + latency_s, t, out[channel].to_numpy()))
    if cfg.lever_arm:
        x, y = (float(v) for v in cfg.imu_position)
        ax, ay = lever_arm_to_cg(
            out["ax"].to_numpy(),
            out["ay"].to_numpy(),
            out["yaw_rate"].to_numpy(),
            (x, y),
            rate_hz,
            cfg.yaw_acceleration_hz,
        )
        record("lever_arm", "ax", ax)
        record("lever_arm", "ay", ay)
    if cfg.roll:
        gradient = np.radians(cfg.roll_gradient_deg_per_g) / G
        record("roll", "ay", roll_compensated_ay(out["ay"].to_numpy(), gradient))
    return out


def uncompensated(frame: pd.DataFrame, name: str) -> pd.DataFrame:
    """A compensated run with compensation `name` taken back out (its corrections
    subtracted), the others kept: what an estimator sees with that one switched off. Exact
    for the linear ones (latency, lever arm); for roll, to the other corrections' coupling."""
    out = frame.copy()
    prefix = correction_column(name, "")
    for column in [c for c in out.columns if c.startswith(prefix)]:
        channel = column[len(prefix) :]
        out[channel] = out[channel].to_numpy() - out[column].to_numpy()
    return out


def applied(frame: pd.DataFrame) -> tuple[str, ...]:
    """The compensations a run carries correction columns of."""
    return tuple(
        name
        for name in COMPENSATIONS
        if any(c.startswith(correction_column(name, "")) for c in frame.columns)
    )


def compensate_campaign(
    frames: Mapping[str, pd.DataFrame], cfg: CompensationConfig, rate_hz: float
) -> tuple[dict[str, pd.DataFrame], dict | None]:
    """Every cleaned run compensated (`compensate`), with what was done for the clean report
    (None when every compensation is off, and the runs as they were)."""
    if not cfg.enabled:
        return dict(frames), None
    latency = estimate_latency(frames, cfg, rate_hz)
    applied_latency = latency
    if latency is not None and latency < 0.0:
        # a CAN frame cannot carry a motion before the IMU sees it: a negative estimate says
        # the two channels disagree for another reason (the wheels' braking slip leads the
        # ABS speed by 0.1-0.2 s; ax = dvx/dt - r vy in a turn), so nothing is shifted
        log.warning(
            "CAN latency estimated at %.3f s (vx ahead of ax): not applied; the campaign's "
            "speed changes are braking or cornering, which bias the estimate (docs/realism.md)",
            latency,
        )
        applied_latency = 0.0
    out = {i: compensate(f, cfg, rate_hz, applied_latency) for i, f in frames.items()}
    corrections = sorted(
        {c for f in out.values() for c in f.columns if c.startswith("correction_")}
    )
    report = {
        "applied": list(cfg.enabled),
        "can_latency_s": latency,  # as estimated
        "can_latency_applied_s": applied_latency,
        "imu_position_m": [float(v) for v in cfg.imu_position] if cfg.lever_arm else None,
        "roll_gradient_deg_per_g": cfg.roll_gradient_deg_per_g if cfg.roll else None,
        # how much each compensation changed its channel, RMS over the campaign's samples
        "rms_correction": {
            c: float(np.sqrt(np.mean(np.concatenate([f[c].to_numpy() ** 2 for f in out.values()]))))
            for c in corrections
        },
    }
    return out, report
