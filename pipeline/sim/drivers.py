"""The eight manoeuvre types as a proving-ground driver would run them.

Each builder turns a random generator and a severity (1 on the first attempt; the catalogue
lowers it when a run spins, as a test driver backs off after a spin) into the driver's inputs
for `model.simulate`: a reference path and speed for the closed-loop types, a steering-angle
time series for the open-loop ones, and per 100 Hz interval the lateral and longitudinal modes.

Closed loop (path following + speed control): lane_change (ISO 3888-1 style double lane
change), slalom, skidpad (ISO 4138 constant radius, speed slowly raised to the limit),
braking_in_turn (ISO 7975: steady circle, then steering held and brakes applied), track_lap
(a closed handling circuit with a friction-limited speed profile).
Open loop: j_turn (ISO 7401 step steer, throttle held), spiral (constant speed, steering slowly
increased), random_steer (band-limited random steering at a slowly varying speed).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from pipeline.sim import control as c
from pipeline.sim.model import CONTROL_DT

KMH = 1.0 / 3.6
PATH_DS = 0.25  # m between path points


@dataclass
class DriverInputs:
    """Everything `model.simulate` needs from the driver for one manoeuvre."""

    v0: float
    steer_ol: np.ndarray
    vref: np.ndarray
    axref: np.ndarray
    lat_mode: np.ndarray
    lon_mode: np.ndarray
    path: np.ndarray
    closed: bool
    driver: np.ndarray
    x0: float = 0.0
    y0: float = 0.0
    psi0: float = 0.0

    @property
    def duration(self) -> float:
        return self.steer_ol.size * CONTROL_DT


def driver_params(
    k_us: float,
    preview_time: float = 0.6,
    preview_min: float = 4.0,
    kp_v: float = 0.6,
    ki_v: float = 0.15,
    steer_rate: float = 1.0,
    kp_ax: float = 0.5,
    ki_ax: float = 2.0,
    e_abort: float = 6.0,
    beta_abort_deg: float = 20.0,
    v_stop: float = 2.0,
) -> np.ndarray:
    """Driver gains and limits in control.DP_* order.

    steer_rate is in rad/s of road wheel angle (1 rad/s is about 860 deg/s at the steering
    wheel, a fast but human rate); e_abort (m off the path), beta_abort and v_stop end a run.
    """
    return np.array(
        [
            preview_time,
            preview_min,
            k_us,
            kp_v,
            ki_v,
            steer_rate,
            kp_ax,
            ki_ax,
            e_abort,
            np.radians(beta_abort_deg),
            v_stop,
        ],
        dtype=np.float64,
    )


def path_from_xy(x: np.ndarray, y: np.ndarray, v: np.ndarray | None = None) -> np.ndarray:
    """Resample a polyline to PATH_DS spacing with heading and curvature columns."""
    seg = np.hypot(np.diff(x), np.diff(y))
    s = np.concatenate([[0.0], np.cumsum(seg)])
    s_new = np.arange(0.0, s[-1], PATH_DS)
    xs = np.interp(s_new, s, x)
    ys = np.interp(s_new, s, y)
    dxs = np.gradient(xs, PATH_DS)
    dys = np.gradient(ys, PATH_DS)
    psi = np.unwrap(np.arctan2(dys, dxs))
    kappa = np.gradient(psi, PATH_DS)
    vs = np.interp(s_new, s, v) if v is not None else np.full(s_new.size, -1.0)
    return np.column_stack([xs, ys, psi, kappa, vs])


def path_from_curvature(kappa: np.ndarray, ds: float = PATH_DS) -> np.ndarray:
    """Integrate a curvature profile (one value per ds) into a path starting at the origin."""
    psi = np.concatenate([[0.0], np.cumsum(kappa[:-1]) * ds])
    x = np.concatenate([[0.0], np.cumsum(np.cos(psi[:-1])) * ds])
    y = np.concatenate([[0.0], np.cumsum(np.sin(psi[:-1])) * ds])
    return np.column_stack([x, y, psi, kappa, np.full(kappa.size, -1.0)])


def _smoothstep(u: np.ndarray) -> np.ndarray:
    """Quintic 0 -> 1 with zero slope and curvature at both ends."""
    u = np.clip(u, 0.0, 1.0)
    return u**3 * (10.0 - 15.0 * u + 6.0 * u**2)


def _human_noise(rng: np.random.Generator, n: int, sigma: float) -> np.ndarray:
    """Small band-limited steering perturbation (0.2-2 Hz) a human adds to a closed loop."""
    t = np.arange(n) * CONTROL_DT
    freqs = rng.uniform(0.2, 2.0, 6)
    phases = rng.uniform(0.0, 2.0 * np.pi, 6)
    amps = rng.uniform(0.5, 1.0, 6) / freqs
    wave = (amps[:, None] * np.sin(2.0 * np.pi * freqs[:, None] * t + phases[:, None])).sum(0)
    return sigma * wave / max(wave.std(), 1e-12)


def _inputs(n: int, v0: float, driver: np.ndarray, **kw) -> DriverInputs:
    defaults = {
        "steer_ol": np.zeros(n),
        "vref": np.full(n, v0),
        "axref": np.zeros(n),
        "lat_mode": np.zeros(n, np.int64),
        "lon_mode": np.zeros(n, np.int64),
        "path": np.zeros((1, 5)),
        "closed": False,
    }
    defaults.update(kw)
    return DriverInputs(v0=v0, driver=driver, **defaults)


def _steer_for_ay(ay: float, v: float, wheelbase: float, k_us: float) -> float:
    """Road wheel angle of the linear steady state for lateral acceleration ay at speed v."""
    return (wheelbase / (v * v) + k_us) * ay


def lane_change(rng, severity: float, wheelbase: float, k_us: float) -> DriverInputs:
    side = rng.choice([-1.0, 1.0])
    offset = side * rng.uniform(3.0, 3.8)
    v = rng.uniform(60.0, 95.0) * KMH * np.sqrt(severity)
    approach = rng.uniform(120.0, 200.0)
    # ISO 3888-1 sections: 15 m entry, 30 m offset, 25 m lane, 25 m return, 15 m exit
    marks = np.cumsum([approach, 15.0, 30.0, 25.0, 25.0, 15.0 + rng.uniform(120.0, 200.0)])
    x = np.arange(0.0, marks[-1], 0.5)
    y = offset * (_smoothstep((x - marks[0] - 15.0) / 30.0) - _smoothstep((x - marks[2]) / 25.0))
    path = path_from_xy(x, y)
    n = int((marks[-1] - 5.0) / v / CONTROL_DT)
    driver = driver_params(k_us, preview_time=rng.uniform(0.3, 0.5), e_abort=8.0)
    return _inputs(
        n,
        v,
        driver,
        steer_ol=_human_noise(rng, n, 0.002),
        lat_mode=np.ones(n, np.int64),
        path=path,
    )


def slalom(rng, severity: float, wheelbase: float, k_us: float) -> DriverInputs:
    spacing = float(rng.choice([18.0, 24.0, 30.0]))
    n_cones = int(rng.integers(7, 12))
    v = rng.uniform(45.0, 75.0) * KMH
    ay_target = rng.uniform(4.0, 11.5) * severity
    amplitude = float(np.clip(ay_target * spacing**2 / (np.pi**2 * v**2), 0.4, 3.0))
    approach = rng.uniform(50.0, 80.0)
    length = n_cones * spacing
    x = np.arange(0.0, approach + length + 80.0, 0.25)
    xi = x - approach
    envelope = _smoothstep(xi / spacing) * (1.0 - _smoothstep((xi - length + spacing) / spacing))
    y = amplitude * envelope * np.sin(np.pi * xi / spacing) * rng.choice([-1.0, 1.0])
    path = path_from_xy(x, y)
    n = int((x[-1] - 5.0) / v / CONTROL_DT)
    driver = driver_params(k_us, preview_time=rng.uniform(0.35, 0.55))
    return _inputs(
        n,
        v,
        driver,
        steer_ol=_human_noise(rng, n, 0.002),
        lat_mode=np.ones(n, np.int64),
        path=path,
    )


def random_steer(rng, severity: float, wheelbase: float, k_us: float) -> DriverInputs:
    duration = rng.uniform(50.0, 70.0)
    n = int(duration / CONTROL_DT)
    t = np.arange(n) * CONTROL_DT
    v_mean = rng.uniform(45.0, 95.0) * KMH
    vref = v_mean * (1.0 + 0.12 * np.sin(2.0 * np.pi * t / rng.uniform(20.0, 40.0)))
    freqs = np.exp(rng.uniform(np.log(0.08), np.log(1.0), 10))
    phases = rng.uniform(0.0, 2.0 * np.pi, 10)
    amps = rng.uniform(0.5, 1.0, 10) / np.sqrt(freqs)
    wave = (amps[:, None] * np.sin(2.0 * np.pi * freqs[:, None] * t + phases[:, None])).sum(0)
    wave *= _smoothstep(t / 3.0)
    ay_peak = rng.uniform(4.0, 11.0) * severity
    steer = wave / np.abs(wave).max() * _steer_for_ay(ay_peak, v_mean, wheelbase, k_us)
    driver = driver_params(k_us)
    return _inputs(n, float(vref[0]), driver, steer_ol=steer, vref=vref)


def j_turn(rng, severity: float, wheelbase: float, k_us: float) -> DriverInputs:
    v = rng.uniform(50.0, 110.0) * KMH
    t_step = rng.uniform(1.5, 3.0)
    duration = t_step + rng.uniform(5.0, 7.0)
    n = int(duration / CONTROL_DT)
    t = np.arange(n) * CONTROL_DT
    ay_target = rng.uniform(4.0, 13.0) * severity
    amplitude = min(_steer_for_ay(ay_target, v, wheelbase, k_us), 0.3)
    rate = np.radians(rng.uniform(300.0, 700.0)) / 15.0  # steering wheel rate / ratio
    steer = np.clip((t - t_step) * rate, 0.0, amplitude) * rng.choice([-1.0, 1.0])
    lon_mode = np.where(t >= t_step, 1, 0).astype(np.int64)  # throttle held from the step
    axref = np.zeros(n)
    if rng.random() < 0.5:
        # lift-off variant: the driver closes the throttle shortly after the step; the engine
        # drag torque unloads the rear axle and brakes it: lift-off oversteer
        t_lift = t_step + amplitude / rate + rng.uniform(0.3, 1.0)
        lon_mode[t >= t_lift] = 3
        axref[t >= t_lift] = -rng.uniform(200.0, 500.0)
    driver = driver_params(k_us, steer_rate=max(1.0, 1.2 * rate))
    return _inputs(n, v, driver, steer_ol=steer, lon_mode=lon_mode, axref=axref)


def spiral(rng, severity: float, wheelbase: float, k_us: float) -> DriverInputs:
    v = rng.uniform(45.0, 90.0) * KMH
    ramp = rng.uniform(30.0, 45.0)
    t_start = 2.0
    n = int((t_start + ramp) / CONTROL_DT)
    t = np.arange(n) * CONTROL_DT
    ay_final = rng.uniform(7.5, 12.0) * severity
    final = min(_steer_for_ay(ay_final, v, wheelbase, k_us), 0.45)
    steer = np.clip((t - t_start) / ramp, 0.0, 1.0) * final * rng.choice([-1.0, 1.0])
    driver = driver_params(k_us)
    return _inputs(n, v, driver, steer_ol=steer)


def _circle_path(radius: float, lead_in: float, clothoid: float, laps: float, side: float):
    """Straight lead-in, clothoid, then `laps` of a circle, as a path array."""
    n_lead = int(lead_in / PATH_DS)
    n_clot = int(clothoid / PATH_DS)
    n_circ = int(laps * 2.0 * np.pi * radius / PATH_DS)
    kappa = np.concatenate(
        [np.zeros(n_lead), np.linspace(0.0, 1.0 / radius, n_clot), np.full(n_circ, 1.0 / radius)]
    )
    return path_from_curvature(side * kappa)


def braking_in_turn(rng, severity: float, wheelbase: float, k_us: float) -> DriverInputs:
    radius = rng.uniform(40.0, 100.0)
    ay0 = rng.uniform(3.5, 7.0)
    v = float(np.clip(np.sqrt(ay0 * radius), 40.0 * KMH, 100.0 * KMH))
    lead_in, clothoid = 30.0, 30.0
    t_brake = (lead_in + clothoid) / v + rng.uniform(4.0, 6.0)
    duration = t_brake + 8.0
    n = int(duration / CONTROL_DT)
    t = np.arange(n) * CONTROL_DT
    path = _circle_path(
        radius,
        lead_in,
        clothoid,
        (v * duration) / (2 * np.pi * radius) + 0.5,
        rng.choice([-1.0, 1.0]),
    )
    braking = t >= t_brake
    decel = rng.uniform(3.0, 9.0) * severity
    driver = driver_params(k_us, preview_time=rng.uniform(0.5, 0.8))
    return _inputs(
        n,
        v,
        driver,
        steer_ol=_human_noise(rng, n, 0.0015),
        lat_mode=np.where(braking, 2, 1).astype(np.int64),
        lon_mode=np.where(braking, 2, 0).astype(np.int64),
        axref=np.where(braking, -decel, 0.0),
        path=path,
    )


def skidpad(rng, severity: float, wheelbase: float, k_us: float) -> DriverInputs:
    radius = float(rng.choice([30.0, 40.0, 50.0, 60.0]))
    rate = rng.uniform(0.08, 0.13)  # m/s^2 of ay per second
    ay_start = 2.0
    ay_max = rng.uniform(9.0, 11.0) * severity
    lead_in, clothoid = 20.0, 25.0
    t_circle = 6.0
    duration = min(t_circle + (ay_max - ay_start) / rate + 5.0, 110.0)
    n = int(duration / CONTROL_DT)
    t = np.arange(n) * CONTROL_DT
    ay = np.clip(ay_start + rate * (t - t_circle), ay_start, ay_max)
    vref = np.sqrt(ay * radius)
    laps = float(np.sum(vref) * CONTROL_DT / (2 * np.pi * radius)) + 0.5
    path = _circle_path(radius, lead_in, clothoid, laps, rng.choice([-1.0, 1.0]))
    driver = driver_params(k_us, preview_time=rng.uniform(0.5, 0.8), e_abort=5.0)
    return _inputs(
        n,
        float(vref[0]),
        driver,
        steer_ol=_human_noise(rng, n, 0.0015),
        vref=vref,
        lat_mode=np.ones(n, np.int64),
        path=path,
    )


def handling_circuit() -> tuple[np.ndarray, np.ndarray]:
    """The closed handling circuit (x, y): 2.9 km, counter-clockwise, radii down to about 64 m."""
    theta = np.linspace(0.0, 2.0 * np.pi, 4001)[:-1]
    radius = 420.0 * (
        1.0
        + 0.22 * np.cos(2.0 * theta)
        + 0.10 * np.cos(3.0 * theta + 1.0)
        + 0.05 * np.cos(5.0 * theta + 2.0)
        + 0.025 * np.cos(8.0 * theta + 0.5)
    )
    return radius * np.cos(theta), radius * np.sin(theta)


def speed_profile(
    kappa: np.ndarray, ds: float, ay_max: float, ax_acc: float, ax_brake: float, v_max: float
) -> np.ndarray:
    """Friction-limited speed along a closed path: corner limit, then acceleration limits."""
    v = np.minimum(v_max, np.sqrt(ay_max / np.maximum(np.abs(kappa), 1e-6)))
    n = v.size
    for _ in range(2):  # two passes settle the wrap-around of a closed path
        for i in range(1, 2 * n):
            j, p = i % n, (i - 1) % n
            v[j] = min(v[j], np.sqrt(v[p] ** 2 + 2.0 * ax_acc * ds))
        for i in range(2 * n - 2, -1, -1):
            j, nx = i % n, (i + 1) % n
            v[j] = min(v[j], np.sqrt(v[nx] ** 2 + 2.0 * ax_brake * ds))
    return v


def track_lap(rng, severity: float, wheelbase: float, k_us: float) -> DriverInputs:
    x, y = handling_circuit()
    if rng.random() < 0.5:  # clockwise
        y = -y
    start = int(rng.integers(0, x.size))
    x = np.roll(x, -start)
    y = np.roll(y, -start)
    x = np.append(x, x[0])
    y = np.append(y, y[0])
    path = path_from_xy(x, y)
    ay_max = rng.uniform(6.0, 9.3) * severity
    v = speed_profile(
        path[:, c.PATH_KAPPA], PATH_DS, ay_max, 3.5, rng.uniform(5.0, 8.0), 200.0 * KMH
    )
    path[:, c.PATH_V] = v
    lap_time = float(np.sum(PATH_DS / v))
    n = int(lap_time / CONTROL_DT)
    # the speed reference is looked up along the path in the driver, so vref stays unused;
    # here it is the profile sampled at the planned time of passage
    t_plan = np.concatenate([[0.0], np.cumsum(PATH_DS / v[:-1])])
    vref = np.interp(np.arange(n) * CONTROL_DT, t_plan, v)
    driver = driver_params(k_us, preview_time=rng.uniform(0.5, 0.8))
    return _inputs(
        n,
        float(v[0]),
        driver,
        steer_ol=_human_noise(rng, n, 0.0015),
        vref=vref,
        lat_mode=np.ones(n, np.int64),
        path=path,
        closed=True,
        x0=float(path[0, 0]),
        y0=float(path[0, 1]),
        psi0=float(path[0, 2]),
    )


BUILDERS: dict[str, Callable[..., DriverInputs]] = {
    "lane_change": lane_change,
    "slalom": slalom,
    "random_steer": random_steer,
    "j_turn": j_turn,
    "spiral": spiral,
    "braking_in_turn": braking_in_turn,
    "skidpad": skidpad,
    "track_lap": track_lap,
}
