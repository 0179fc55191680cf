"""Sensor models: what the logger records from the noise-free states.

Three acquisition groups with their own clocks, as on an instrumented test car:

- vehicle CAN + IMU (100 Hz): vx, ax, ay, yaw rate, steering wheel angle;
- optical sideslip sensor (100 Hz, its own clock): beta;
- wheel force transducers (200 Hz): Fx, Fy, Fz per wheel in the wheel frame.

Every group's timestamps carry a small jitter (the logger stamps frames on arrival) and start
at a small offset; values are the true signal at the stamped instant. Noise magnitudes, per run
biases and resolutions are in SensorNoise, with where each number comes from.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

G_STANDARD = 9.80665  # the 'g' the logger's unit means (ingest uses the same value)


@dataclass(frozen=True)
class SensorNoise:
    """White-noise standard deviations, per run bias spreads and output resolutions.

    Magnitudes are of the class of production and test-instrumentation datasheets, not of one
    specific device: automotive 6-axis IMUs in ESC clusters are specified around
    0.1-0.2 deg/s rms yaw-rate noise and a few mg acceleration noise; in a running car the
    vibration raises the accelerometer scatter to a few hundredths of a m/s^2. Their offsets
    after the start-up calibration stay within a few tenths of a deg/s and about 0.1 m/s^2.
    Steering angle sensors resolve 0.1 deg at the wheel. Wheel force transducers (Kistler
    RoaDyn class) are specified to about 0.5-1 % of a 15-20 kN range, i.e. tens of newtons.
    Optical sideslip sensors (Corrsys-Datron / Kistler Correvit class) are specified to
    +-0.2 deg, which is read here as 2 sigma of white noise plus a small bias.
    """

    acc_sigma: float = 0.05  # m/s^2
    acc_bias: float = 0.08  # m/s^2, 1 sigma of the per-run offset
    yaw_rate_sigma: float = np.radians(0.12)  # rad/s
    yaw_rate_bias: float = np.radians(0.2)  # rad/s
    imu_roll_misalignment: float = np.radians(0.3)  # rad, 1 sigma mounting error
    steer_wheel_sigma: float = np.radians(0.1)  # rad at the steering wheel
    steer_wheel_resolution: float = 0.1  # deg
    vx_sigma: float = 0.05 / 3.6  # m/s
    vx_resolution: float = 0.01  # km/h
    wft_sigma_xy: float = 20.0  # N
    wft_sigma_z: float = 30.0  # N
    wft_bias: float = 15.0  # N, residual offset after zeroing on the lift
    wft_resolution: float = 1.0  # N
    beta_sigma: float = np.radians(0.1)  # rad
    beta_bias: float = np.radians(0.05)  # rad
    jitter_can: float = 0.3e-3  # s, 1 sigma timestamp jitter of the CAN/IMU group
    jitter_optical: float = 0.2e-3  # s
    jitter_wft: float = 0.05e-3  # s


def _timestamps(
    rng: np.random.Generator, t_end: float, rate: float, jitter: float, max_offset: float
) -> np.ndarray:
    """Jittered logger timestamps inside [0, t_end], strictly increasing."""
    period = 1.0 / rate
    offset = rng.uniform(0.0, max_offset)
    n = int(np.floor((t_end - offset - 0.5 * period) / period)) + 1
    nominal = offset + np.arange(n) * period
    noise = np.clip(rng.normal(0.0, jitter, n), -0.4 * period, 0.4 * period)
    return np.clip(nominal + noise, 0.0, t_end)


def quantise(x: np.ndarray, step: float) -> np.ndarray:
    return np.round(x / step) * step


def measure(
    truth: dict[str, np.ndarray],
    rng: np.random.Generator,
    steering_ratio: float,
    noise: SensorNoise = SensorNoise(),
) -> dict[str, dict[str, tuple[np.ndarray, np.ndarray, str]]]:
    """Vendor-unit channels per acquisition group: {group: {channel: (t, values, unit)}}.

    `truth` holds the 200 Hz model outputs (model.OUTPUT_COLUMNS), SI units.
    """
    t = truth["t"]
    t_end = float(t[-1])

    def at(times: np.ndarray, name: str) -> np.ndarray:
        return np.interp(times, t, truth[name])

    def white(n: int, sigma: float) -> np.ndarray:
        return rng.normal(0.0, sigma, n)

    # vehicle CAN + IMU
    tc = _timestamps(rng, t_end, 100.0, noise.jitter_can, 0.004)
    n = tc.size
    roll = at(tc, "roll") + rng.normal(0.0, noise.imu_roll_misalignment)
    pitch = at(tc, "pitch")
    # an accelerometer measures specific force in the rolled and pitched body frame
    ay = at(tc, "ay") * np.cos(roll) + G_STANDARD * np.sin(roll)
    ax = at(tc, "ax") * np.cos(pitch) - G_STANDARD * np.sin(pitch)
    ay += rng.normal(0.0, noise.acc_bias) + white(n, noise.acc_sigma)
    ax += rng.normal(0.0, noise.acc_bias) + white(n, noise.acc_sigma)
    yaw_rate = at(tc, "yaw_rate") + rng.normal(0.0, noise.yaw_rate_bias)
    yaw_rate += white(n, noise.yaw_rate_sigma)
    steer_wheel = at(tc, "delta") * steering_ratio + white(n, noise.steer_wheel_sigma)
    vx = at(tc, "vx") + white(n, noise.vx_sigma)
    can = {
        "VehSpd": (tc, quantise(vx * 3.6, noise.vx_resolution), "km/h"),
        "IMU_AccX": (tc, ax / G_STANDARD, "g"),
        "IMU_AccY": (tc, ay / G_STANDARD, "g"),
        # vendor convention: yaw rate positive clockwise seen from above (ISO: anticlockwise)
        "IMU_YawRate": (tc, -np.degrees(yaw_rate), "deg/s"),
        "SteerWhlAng": (
            tc,
            quantise(np.degrees(steer_wheel), noise.steer_wheel_resolution),
            "deg",
        ),
    }

    # optical sideslip sensor, transformed to the CG by its own software
    to = _timestamps(rng, t_end, 100.0, noise.jitter_optical, 0.008)
    beta = np.arctan2(at(to, "vy"), at(to, "vx"))
    beta += rng.normal(0.0, noise.beta_bias) + white(to.size, noise.beta_sigma)
    optical = {"Corrsys_Beta": (to, np.degrees(beta), "deg")}

    # wheel force transducers
    tw = _timestamps(rng, t_end, 200.0, noise.jitter_wft, 0.004)
    wft = {}
    for wheel in ("fl", "fr", "rl", "rr"):
        for axis in ("x", "y", "z"):
            sigma = noise.wft_sigma_z if axis == "z" else noise.wft_sigma_xy
            force = at(tw, f"f{axis}_{wheel}") + rng.normal(0.0, noise.wft_bias)
            force = quantise(force + white(tw.size, sigma), noise.wft_resolution)
            wft[f"WFT_{wheel.upper()}_F{axis}"] = (tw, force / 1000.0, "kN")
    return {"vehicle_can": can, "optical": optical, "wft": wft}


@dataclass(frozen=True)
class Glitches:
    """Isolated sensor glitches: a sample or two far off, as bus errors and ADC hiccups give.

    The clean stage must find these and leave the genuine limit dynamics alone, so the dataset
    carries them, and the truth records where they are.
    """

    rate_per_s: float = 1.0 / 90.0  # per acquisition group
    min_sigmas: float = 25.0
    max_sigmas: float = 80.0
    channels: tuple[str, ...] = (
        "IMU_AccX",
        "IMU_AccY",
        "IMU_YawRate",
        "SteerWhlAng",
        *(f"WFT_{w}_F{a}" for w in ("FL", "FR", "RL", "RR") for a in ("x", "y", "z")),
    )


def _sigma_of(channel: str, noise: SensorNoise) -> float:
    """The white-noise level of a channel in its vendor unit."""
    if channel.startswith("WFT"):
        return (noise.wft_sigma_z if channel.endswith("z") else noise.wft_sigma_xy) / 1000.0
    return {
        "IMU_AccX": noise.acc_sigma / G_STANDARD,
        "IMU_AccY": noise.acc_sigma / G_STANDARD,
        "IMU_YawRate": np.degrees(noise.yaw_rate_sigma),
        "SteerWhlAng": np.degrees(noise.steer_wheel_sigma),
    }[channel]


def inject_glitches(
    groups: dict[str, dict[str, tuple[np.ndarray, np.ndarray, str]]],
    rng: np.random.Generator,
    glitches: Glitches = Glitches(),
    noise: SensorNoise = SensorNoise(),
    sigmas: Mapping[str, float] | None = None,
) -> list[dict]:
    """Add glitches to the measured channels (in place); returns where they are.

    A glitch's size is in sigmas of the channel's noise: SensorNoise's white noise, or
    `sigmas` (vendor units) where a channel carries more (pipeline.sim.realism's vibration),
    so that a glitch stands out of what the channel really scatters.
    """
    sigmas = sigmas or {}
    where = {ch: g for g, channels in groups.items() for ch in channels if ch in glitches.channels}
    if not where:
        return []
    t_end = max(float(groups[g][ch][0][-1]) for ch, g in where.items())
    n = rng.poisson(glitches.rate_per_s * t_end * len({*where.values()}))
    names = sorted(where)
    placed = []
    for _ in range(n):
        channel = names[rng.integers(len(names))]
        t, values, unit = groups[where[channel]][channel]
        values = values.copy()
        i = int(rng.integers(5, values.size - 6))
        width = 1 if rng.uniform() < 0.8 else 2
        sigma = sigmas.get(channel, _sigma_of(channel, noise))
        size = rng.uniform(glitches.min_sigmas, glitches.max_sigmas) * sigma
        values[i : i + width] += rng.choice((-1.0, 1.0)) * size
        groups[where[channel]][channel] = (t, values, unit)
        placed.append({"channel": channel, "t": float(t[i]), "samples": width, "size": float(size)})
    return sorted(placed, key=lambda g: g["t"])
