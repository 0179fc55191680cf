"""What a real test car's sensors add to the datasheet noise of `sensors.SensorNoise`.

`sensors.measure` with `IDEAL` records the states as a bench-calibrated IMU at the CG would:
white noise, a constant bias, a roll misalignment. A logger in a running car records more
(issue 24: the ideal IMU's content above 5 Hz was 20-80 times below two real cars'). The
effects here are applied on top of the ideal measurement, from the same random stream after
the ideal draws, so `IDEAL` keeps the ideal logs byte for byte and a realistic profile differs
from the ideal one only by these effects (their cost is measured, not assumed):

- vibration: the engine's 2nd and 1st orders (a four-cylinder's firing and imbalance, at the
  engine speed of a gear schedule) and road excitation (wheel hop and body-structure modes,
  growing with speed), each run scaled to a level drawn in the range two real cars span;
- the IMU away from the CG (lever arm: yaw and roll accelerations and centripetal terms) and
  turned on its mount (yaw misalignment mixes ax into ay);
- bias drift: a first-order Gauss-Markov walk of each inertial channel's offset;
- CAN latency: vehicle speed and steering angle arrive later than the IMU's frames that the
  logger stamps with them;
- vehicle speed from wheel speeds (the ABS reference speed of the undriven front axle, with a
  rolling-radius error; braking slip goes into it), the optical sensor's vx logged beside it;
- logger dropouts: every channel missing for 10-100 ms.

Road bank and grade are not here: they change the vehicle's motion, not only what the sensors
read, so they belong in the vehicle model (pipeline/sim/model.py), which has a flat road.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal

from pipeline.dataset import hf_rms
from pipeline.sim import sensors
from pipeline.sim.sensors import G_STANDARD, SensorNoise, quantise

FINE_RATE_HZ = 1000.0  # the grid the road's random processes are made on, then sampled


@dataclass(frozen=True)
class SensorRealism:
    """The effects of a test car's logger beyond SensorNoise; zero or off is the ideal sensor.

    Vibration levels are the RMS above 5 Hz per run, drawn uniformly in (low, high): the
    defaults are the medians over runs of two real cars' logs (issue 24's table: car A ay 1.04,
    ax 0.67 m/s^2, yaw rate 0.30 deg/s; car B 3.76, 0.21, 0.39), so the default spans both.
    """

    ay_vibration: tuple[float, float] = (0.0, 0.0)  # m/s^2 rms above 5 Hz
    ax_vibration: tuple[float, float] = (0.0, 0.0)  # m/s^2
    yaw_rate_vibration: tuple[float, float] = (0.0, 0.0)  # deg/s
    # share of the vibration power from the engine orders (the rest from the road), per axis:
    # lateral motion is mostly road (wheel hop, body modes), longitudinal mostly engine
    # (torque pulsation through the mounts)
    engine_share: tuple[float, float, float] = (0.4, 0.6, 0.3)  # ay, ax, yaw rate
    # IMU position relative to the CG, ISO 8855 body axes (x forward, y left, z up), m: a
    # logger IMU on the tunnel behind the front seats of a saloon sits about here
    imu_position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    imu_yaw_misalignment_deg: float = 0.0  # mounting error about z, 1 sigma per run
    # bias drift (MEMS automotive class: a few hundredths of a deg/s and of a m/s^2 over
    # minutes, temperature-driven): Gauss-Markov 1-sigma and correlation time
    acc_bias_drift: float = 0.0  # m/s^2
    yaw_rate_bias_drift_deg: float = 0.0  # deg/s
    bias_drift_tau_s: float = 120.0
    # vehicle CAN behind the IMU: an ABS/ESC ECU's 10-20 ms cycle plus its filtering
    can_latency_s: float = 0.0
    vx_from_wheel_speeds: bool = False
    wheel_radius_error: float = 0.0  # 1 sigma per run, relative (pressure, wear, load)
    wheel_speed_resolution_kph: float = 0.03125  # ABS wheel-speed signals' usual LSB
    dropouts_per_min: float = 0.0
    dropout_s: tuple[float, float] = (0.01, 0.1)

    @property
    def enabled(self) -> bool:
        return self != IDEAL


IDEAL = SensorRealism()
# the default proving ground of issue 24: the real cars' vibration, a tunnel-mounted IMU,
# CAN 25 ms behind it, speed from the ABS, a dropout every other minute
TEST_TRACK = SensorRealism(
    ay_vibration=(1.0, 3.8),
    ax_vibration=(0.2, 0.7),
    yaw_rate_vibration=(0.3, 0.4),
    imu_position=(-0.45, -0.15, -0.1),
    imu_yaw_misalignment_deg=0.5,
    acc_bias_drift=0.03,
    yaw_rate_bias_drift_deg=0.05,
    can_latency_s=0.025,
    vx_from_wheel_speeds=True,
    wheel_radius_error=0.01,
    dropouts_per_min=0.5,
)
PROFILES = {"ideal": IDEAL, "test_track": TEST_TRACK}


def engine_speed_rpm(vx: np.ndarray, wheel_radius: float) -> np.ndarray:
    """Engine speed of a five-speed gearbox that upshifts at 3500 and downshifts at 1500 rpm,
    idling at 850 rpm below walking pace."""
    ratios = np.array([3.6, 2.1, 1.4, 1.0, 0.8]) * 3.5  # gear x final drive
    wheel_rpm = np.abs(vx) / wheel_radius * 60.0 / (2.0 * np.pi)
    gear = 0
    rpm = np.empty_like(wheel_rpm)
    for i, w in enumerate(wheel_rpm):
        while gear < ratios.size - 1 and w * ratios[gear] > 3500.0:
            gear += 1
        while gear > 0 and w * ratios[gear] < 1500.0:
            gear -= 1
        rpm[i] = max(850.0, w * ratios[gear])
    return rpm


def _resonance(rng: np.random.Generator, n: int, f0: float, q: float) -> np.ndarray:
    """White noise through a resonator at f0 (Hz) of quality q, on the fine grid, unit std."""
    b, a = signal.iirpeak(f0, q, fs=FINE_RATE_HZ)
    x = signal.lfilter(b, a, rng.normal(0.0, 1.0, n + 2000))[2000:]  # drop the start-up
    return x / x.std()


def vibration(
    truth: dict[str, np.ndarray],
    times: np.ndarray,
    rng: np.random.Generator,
    engine_share: float,
    wheel_radius: float,
) -> np.ndarray:
    """One axis's vibration at `times`, unit HF RMS: engine orders plus road modes."""
    t, vx = truth["t"], truth["vx"]
    fine = np.arange(0.0, float(t[-1]) + 1.0 / FINE_RATE_HZ, 1.0 / FINE_RATE_HZ)
    # the engine: phase of each order is the integral of its frequency
    rpm = engine_speed_rpm(vx, wheel_radius)
    revolutions = np.concatenate([[0.0], np.cumsum(0.5 * (rpm[1:] + rpm[:-1]) * np.diff(t))]) / 60.0
    phases = rng.uniform(0.0, 2.0 * np.pi, 2)
    at_times = np.interp(times, t, revolutions)
    engine = np.sin(2.0 * np.pi * 2.0 * at_times + phases[0])
    engine += 0.5 * np.sin(2.0 * np.pi * at_times + phases[1])
    # the road: wheel hop near 12 Hz, a body-structure mode near 25 Hz, broadband roughness,
    # all growing with speed (none at rest)
    road_fine = (
        _resonance(rng, fine.size, rng.uniform(10.0, 15.0), 3.0)
        + 0.6 * _resonance(rng, fine.size, rng.uniform(20.0, 30.0), 4.0)
        + 0.3 * rng.normal(0.0, 1.0, fine.size)
    )
    road = np.interp(times, fine, road_fine) * np.interp(times, t, np.abs(vx)) / 20.0
    rate = 1.0 / float(np.median(np.diff(times)))
    parts = [(engine, engine_share), (road, 1.0 - engine_share)]
    out = np.zeros(times.size)
    for part, share in parts:
        level = hf_rms(part, rate)
        if share > 0.0 and np.isfinite(level) and level > 0.0:
            out += np.sqrt(share) * part / level
    level = hf_rms(out, rate)
    return out / level if np.isfinite(level) and level > 0.0 else out


def gauss_markov(
    times: np.ndarray, rng: np.random.Generator, sigma: float, tau: float
) -> np.ndarray:
    """A first-order Gauss-Markov walk from zero at 1 Hz, interpolated to `times`."""
    if sigma <= 0.0:
        return np.zeros(times.size)
    knots = np.arange(0.0, float(times[-1]) + 2.0)
    a = np.exp(-1.0 / tau)
    steps = rng.normal(0.0, sigma * np.sqrt(1.0 - a * a), knots.size)
    walk = np.zeros(knots.size)
    for k in range(1, knots.size):
        walk[k] = a * walk[k - 1] + steps[k]
    return np.interp(times, knots, walk)


def lever_arm(
    truth: dict[str, np.ndarray], times: np.ndarray, position: tuple[float, float, float]
) -> tuple[np.ndarray, np.ndarray]:
    """What an accelerometer at `position` reads beyond the CG's ax and ay (m/s^2):
    a_s = a_cg + dw/dt x r + w x (w x r) for w = (roll rate, 0, yaw rate)."""
    x, y, z = position
    t = truth["t"]
    r, p = truth["yaw_rate"], truth["roll_rate"]
    r_dot, p_dot = np.gradient(r, t), np.gradient(p, t)
    r, p, r_dot, p_dot = (np.interp(times, t, s) for s in (r, p, r_dot, p_dot))
    dax = -r_dot * y - r * r * x + r * p * z
    day = r_dot * x - p_dot * z - (r * r + p * p) * y
    return dax, day


def front_wheel_speed(truth: dict[str, np.ndarray], times: np.ndarray, radius: float) -> np.ndarray:
    """The ABS reference speed of the front (undriven) axle, m/s: the mean of its wheels'
    circumferential speeds."""
    omega = 0.5 * (truth["omega_fl"] + truth["omega_fr"])
    return np.interp(times, truth["t"], omega) * radius


def dropout_holes(
    t_end: float, rng: np.random.Generator, per_min: float, length_s: tuple[float, float]
) -> list[tuple[float, float]]:
    """Logger dropouts [start, end) in log time, none in the first and last second."""
    n = int(rng.poisson(per_min * t_end / 60.0)) if per_min > 0.0 else 0
    if n == 0 or t_end < 4.0:
        return []
    starts = np.sort(rng.uniform(1.0, t_end - 1.0 - length_s[1], n))
    return [(float(a), float(a + rng.uniform(*length_s))) for a in starts]


def apply(
    groups: dict[str, dict[str, tuple[np.ndarray, np.ndarray, str]]],
    truth: dict[str, np.ndarray],
    rng: np.random.Generator,
    realism: SensorRealism,
    noise: SensorNoise,
    wheel_radius: float,
    steering_ratio: float,
) -> dict[str, float]:
    """Add the effects of `realism` to the ideal measurement `groups` (in place); return what
    was drawn for this run (the summary row's realism columns)."""
    can = groups["vehicle_can"]
    tc = can["IMU_AccX"][0]
    t = truth["t"]
    g = G_STANDARD

    ax = can["IMU_AccX"][1] * g
    ay = can["IMU_AccY"][1] * g
    yaw_rate_deg = -can["IMU_YawRate"][1]  # ISO sign
    dax, day = lever_arm(truth, tc, realism.imu_position)
    ax, ay = ax + dax, ay + day
    psi_m = np.radians(rng.normal(0.0, realism.imu_yaw_misalignment_deg))
    ax, ay = ax * np.cos(psi_m) + ay * np.sin(psi_m), ay * np.cos(psi_m) - ax * np.sin(psi_m)

    levels = {
        axis: float(rng.uniform(*span))
        for axis, span in (
            ("ay", realism.ay_vibration),
            ("ax", realism.ax_vibration),
            ("yaw_rate", realism.yaw_rate_vibration),
        )
    }
    shares = dict(zip(("ay", "ax", "yaw_rate"), realism.engine_share, strict=True))
    shake = {
        axis: level * vibration(truth, tc, rng, shares[axis], wheel_radius)
        if level > 0.0
        else np.zeros(tc.size)
        for axis, level in levels.items()
    }
    tau = realism.bias_drift_tau_s
    ax = ax + shake["ax"] + gauss_markov(tc, rng, realism.acc_bias_drift, tau)
    ay = ay + shake["ay"] + gauss_markov(tc, rng, realism.acc_bias_drift, tau)
    yaw_rate_deg = (
        yaw_rate_deg
        + shake["yaw_rate"]
        + gauss_markov(tc, rng, realism.yaw_rate_bias_drift_deg, tau)
    )
    can["IMU_AccX"] = (tc, ax / g, "g")
    can["IMU_AccY"] = (tc, ay / g, "g")
    can["IMU_YawRate"] = (tc, -yaw_rate_deg, "deg/s")

    # the CAN's own signals are older than the frame the logger stamps them into
    lag = realism.can_latency_s
    t_can = tc - lag
    steer = can["SteerWhlAng"][1]
    shift = np.degrees(np.interp(t_can, t, truth["delta"]) - np.interp(tc, t, truth["delta"]))
    steer = quantise(steer + shift * steering_ratio, noise.steer_wheel_resolution)
    can["SteerWhlAng"] = (tc, steer, "deg")

    radius_error = float(rng.normal(0.0, realism.wheel_radius_error))
    if realism.vx_from_wheel_speeds:
        radius = wheel_radius * (1.0 + radius_error)
        for wheel in ("fl", "fr", "rl", "rr"):
            omega = np.interp(t_can, t, truth[f"omega_{wheel}"])
            kph = quantise(omega * radius * 3.6, realism.wheel_speed_resolution_kph)
            can[f"WhlSpd_{wheel.upper()}"] = (tc, kph, "km/h")
        vx = front_wheel_speed(truth, t_can, radius) + rng.normal(0.0, noise.vx_sigma, tc.size)
    else:
        vx = np.interp(t_can, t, truth["vx"]) + rng.normal(0.0, noise.vx_sigma, tc.size)
    can["VehSpd"] = (tc, quantise(vx * 3.6, noise.vx_resolution), "km/h")
    to = groups["optical"]["Corrsys_Beta"][0]
    vx_optical = np.interp(to, t, truth["vx"]) + rng.normal(0.0, noise.vx_sigma, to.size)
    groups["optical"]["Corrsys_Vx"] = (to, vx_optical * 3.6, "km/h")

    holes = dropout_holes(float(t[-1]), rng, realism.dropouts_per_min, realism.dropout_s)
    for channels in groups.values():
        for name, (times, values, unit) in list(channels.items()):
            keep = np.ones(times.size, bool)
            for a, b in holes:
                keep &= ~((times >= a) & (times < b))
            channels[name] = (times[keep], values[keep], unit)
    return {
        "vibration_ay": levels["ay"],
        "vibration_ax": levels["ax"],
        "vibration_yaw_rate_deg": levels["yaw_rate"],
        "imu_yaw_misalignment_deg": float(np.degrees(psi_m)),
        "wheel_radius_error": radius_error,
        "n_dropouts": len(holes),
        "dropout_s": float(sum(b - a for a, b in holes)),
    }


def glitch_sigmas(drawn: dict[str, float], noise: SensorNoise) -> dict[str, float]:
    """Each vibrating channel's scatter in its vendor unit (white noise and vibration), so a
    glitch is sized against what the channel really carries (sensors.inject_glitches)."""
    return {
        "IMU_AccX": float(np.hypot(noise.acc_sigma, drawn["vibration_ax"])) / G_STANDARD,
        "IMU_AccY": float(np.hypot(noise.acc_sigma, drawn["vibration_ay"])) / G_STANDARD,
        "IMU_YawRate": float(
            np.hypot(np.degrees(noise.yaw_rate_sigma), drawn["vibration_yaw_rate_deg"])
        ),
    }


def record(
    outputs: dict[str, np.ndarray],
    seed: int,
    steering_ratio: float,
    wheel_radius: float,
    realism: SensorRealism,
    *,
    forces: bool = True,
    glitches: bool = True,
) -> tuple[dict, list[dict], dict[str, float]]:
    """What the logger records of one simulated run: the ideal measurement (stream
    [seed, 1]), this profile's effects after it (IDEAL adds none and draws nothing, so ideal
    logs stay byte for byte), the wheel force group only where the car carries transducers,
    and the glitches (stream [seed, 2]). Returns the groups, the glitches placed and what the
    profile drew."""
    rng = np.random.default_rng([seed, 1])
    groups = sensors.measure(outputs, rng, steering_ratio)
    noise, drawn, sigmas = sensors.SensorNoise(), {}, None
    if realism.enabled:
        drawn = apply(groups, outputs, rng, realism, noise, wheel_radius, steering_ratio)
        sigmas = glitch_sigmas(drawn, noise)
    if not forces:
        groups = {g: ch for g, ch in groups.items() if g != "wft"}
    placed = (
        sensors.inject_glitches(groups, np.random.default_rng([seed, 2]), sigmas=sigmas)
        if glitches
        else []
    )
    return groups, placed, drawn
