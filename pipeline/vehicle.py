"""Single-track vehicle model with Dugoff axle tyres (paper Eq. 4 and 5).

One implementation serves the EKF, the UKF, identification and the tests. Every function here
is a numba ``njit`` kernel taking plain floats and a packed parameter vector, so the compiled
filters can call it per sigma point without Python overhead; the same functions run from
Python (numba dispatches them) for the filterpy oracle.

States x = (vy, r) [m/s, rad/s], inputs u = (delta, vx) [rad, m/s], ISO 8855 axes.
Slip angles (positive delta -> positive alpha_f -> positive Fy -> left turn):

    alpha_f = delta - atan((vy + lf r) / vx)
    alpha_r =       - atan((vy - lr r) / vx)

Dugoff axle force, pure lateral slip, t = tan(alpha), lambda = mu Fz / (2 C |t|):

    Fy = C t                                  if lambda >= 1   (linear region)
    Fy = sign(t) mu Fz - (mu Fz)^2 / (4 C t)  if lambda <  1   (= C t (2 - lambda) lambda)

which is continuous with a continuous first derivative at lambda = 1, so the EKF Jacobian has
no jump there. The axle loads Fz are the static ones (m g lr / L, m g lf / L): the filters'
measurement set Y1 has no load information, and identification uses the same loads so that the
identified (C, mu) are consistent with the model that uses them.

Discretisation: explicit Euler at the sample time, x_k = x_{k-1} + dt f(x_{k-1}, u_{k-1}).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass

import numba as nb
import numpy as np
import pandas as pd

from pipeline.settings import SettingsError

GRAVITY = 9.80665
VX_MIN = 1.0  # m/s; the data are cleaned to vx >= 2.5 m/s, this only guards the division
# the paper's BMW 3 series (section 2.3): the car the defaults are for; tuning bounds in newtons
# scale with mass / REFERENCE_MASS (pipeline.tuning.objective)
REFERENCE_MASS = 1970.0  # kg

# indices into the packed vehicle parameter vector
P_MASS, P_IZZ, P_LF, P_LR, P_C_FRONT, P_C_REAR, P_MU, P_FZ_FRONT, P_FZ_REAR, P_AY_GAIN = range(10)
N_VEHICLE_PARAMS = 10


@dataclass(frozen=True)
class Vehicle:
    """Chassis (from params.yaml `vehicle:`) and axle tyre parameters (from `identify`)."""

    mass: float = REFERENCE_MASS
    izz: float = 3498.0
    lf: float = 1.47
    lr: float = 1.41
    c_front: float = 1.2e5  # N/rad, axle cornering stiffness
    c_rear: float = 1.6e5
    mu: float = 1.0
    # what the body-fixed accelerometer reads per unit of the single-track model's ay: a rolled
    # body adds g sin(roll) ~ g k_roll ay (the roll gradient k_roll), so ~1.06 at 4.6 deg/g;
    # identified from the axle forces (pipeline.identify), 1: no roll leakage modelled
    ay_gain: float = 1.0

    @property
    def wheelbase(self) -> float:
        return self.lf + self.lr

    @property
    def fz_front(self) -> float:
        return self.mass * GRAVITY * self.lr / self.wheelbase

    @property
    def fz_rear(self) -> float:
        return self.mass * GRAVITY * self.lf / self.wheelbase

    def packed(self) -> np.ndarray:
        """The float64 vector the compiled kernels take (indices P_*)."""
        return np.array(
            [
                self.mass,
                self.izz,
                self.lf,
                self.lr,
                self.c_front,
                self.c_rear,
                self.mu,
                self.fz_front,
                self.fz_rear,
                self.ay_gain,
            ],
            dtype=np.float64,
        )

    def to_dict(self) -> dict[str, float]:
        return asdict(self)

    @classmethod
    def from_dict(cls, values: Mapping[str, float]) -> Vehicle:
        """The inverse of `to_dict` (models/vehicle.json, a filter's JSON); missing fields take
        the defaults, an unknown one is an error."""
        unknown = sorted(set(values) - set(cls.__dataclass_fields__))
        if unknown:
            raise ValueError(
                f"vehicle: unknown field '{unknown[0]}' (known: {', '.join(cls.__dataclass_fields__)})"
            )
        return cls(**{k: float(v) for k, v in values.items()})


# ------------------------------------------------------------- the car from params.yaml

# params.yaml `vehicle:` keys -> unit; mass, lf and lr are required, the others may be null
VEHICLE_PARAMS: dict[str, str] = {
    "mass": "kg",
    "izz": "kg m^2, yaw inertia; null: izz_approximation",
    "lf": "m, CG to front axle",
    "lr": "m, CG to rear axle",
    "cf": "N/rad, front axle cornering stiffness; null: identified",
    "cr": "N/rad, rear axle cornering stiffness; null: identified",
    "mu": "friction coefficient of both axles; null: identified",
}
REQUIRED_VEHICLE_PARAMS = ("mass", "lf", "lr")
# params key -> Vehicle field, for the tyre values that otherwise come from identification
TYRE_OVERRIDES = {"cf": "c_front", "cr": "c_rear", "mu": "mu"}
# keys someone describing another car is likely to try, and why the code has no use for them
_NOT_USED = {
    "steering_ratio": "canonical delta is the road-wheel angle; a steering-wheel angle is "
    "converted once, at ingest, by the channel map (delta: {..., scale: 1 / ratio})",
    "track_f": "the single-track model has no track width",
    "track_r": "the single-track model has no track width",
    "wheel_radius": "no estimator or identification uses the wheel speeds",
}


def izz_approximation(mass: float, lf: float, lr: float, dynamic_index: float = 1.0) -> float:
    """Yaw inertia [kg m^2] from mass and axle distances when it is not known: the dynamic
    index k^2 / (lf lr) (k the yaw radius of gyration) is close to 1 for passenger cars, so
    Izz ~ dynamic_index * m lf lr. (The paper's BMW: 3498 kg m^2 stated, 4083 approximated,
    i.e. a dynamic index of 0.86.)"""
    return dynamic_index * mass * lf * lr


@dataclass(frozen=True)
class VehicleParams:
    """A `vehicle:` section read and checked: the chassis (with the default tyre, replaced by
    identification), where izz came from, and the tyre values that override identification."""

    chassis: Vehicle
    izz_approximated: bool
    overrides: dict[str, float]  # Vehicle field (c_front, c_rear, mu) -> value


def vehicle_from_params(section: Mapping[str, object] | None) -> VehicleParams:
    """Build the vehicle from params.yaml's `vehicle:` mapping (keys VEHICLE_PARAMS). Unknown
    keys, missing required ones and non-positive values are errors naming the key."""
    section = dict(section or {})
    for key in section:
        if key not in VEHICLE_PARAMS:
            hint = f": {_NOT_USED[key]}" if key in _NOT_USED else ""
            raise SettingsError(
                f"params vehicle: unknown key '{key}'{hint} (known: {', '.join(VEHICLE_PARAMS)})"
            )
    for key in REQUIRED_VEHICLE_PARAMS:
        if section.get(key) is None:
            raise SettingsError(f"params vehicle: '{key}' ({VEHICLE_PARAMS[key]}) must be set")
    values: dict[str, float] = {}
    for key, value in section.items():
        if value is None:
            continue
        try:
            number = float(value)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            raise SettingsError(
                f"params vehicle: '{key}' must be a number, got {value!r}"
            ) from None
        if not (math.isfinite(number) and number > 0):
            raise SettingsError(f"params vehicle: '{key}' must be finite and > 0, got {value!r}")
        values[key] = number
    approximated = "izz" not in values
    if approximated:
        values["izz"] = izz_approximation(values["mass"], values["lf"], values["lr"])
    chassis = Vehicle(**{k: values[k] for k in ("mass", "izz", "lf", "lr")})
    overrides = {name: values[key] for key, name in TYRE_OVERRIDES.items() if key in values}
    return VehicleParams(chassis, approximated, overrides)


@nb.njit(cache=True, inline="always")
def dugoff_t(t: float, c: float, mu_fz: float) -> float:
    """Axle lateral force [N] of the Dugoff tyre at t = tan(alpha)."""
    if 2.0 * c * abs(t) <= mu_fz:
        return c * t
    return math.copysign(mu_fz, t) - mu_fz * mu_fz / (4.0 * c * t)


@nb.njit(cache=True, inline="always")
def dugoff_dt(t: float, c: float, mu_fz: float) -> float:
    """d Fy / d tan(alpha) of `dugoff_t`."""
    if 2.0 * c * abs(t) <= mu_fz:
        return c
    return mu_fz * mu_fz / (4.0 * c * t * t)


@nb.njit(cache=True)
def dugoff_array(t: np.ndarray, c: float, mu_fz: float) -> np.ndarray:
    """`dugoff_t` at every element of a 1-D array of tan(alpha): the same tyre for the
    identification's least squares as for the filters."""
    out = np.empty(t.shape[0])
    for i in range(t.shape[0]):
        out[i] = dugoff_t(t[i], c, mu_fz)
    return out


def dugoff_saturated(t: np.ndarray, c: float, mu_fz: float) -> np.ndarray:
    """Where `dugoff_t` is past its linear region (lambda < 1), elementwise."""
    return 2.0 * c * np.abs(np.asarray(t, dtype=float)) > mu_fz


@nb.njit(cache=True)
def dugoff(alpha: float, c: float, mu_fz: float) -> float:
    """Axle lateral force [N] of the Dugoff tyre at slip angle alpha [rad]."""
    return dugoff_t(math.tan(alpha), c, mu_fz)


@nb.njit(cache=True)
def dugoff_dalpha(alpha: float, c: float, mu_fz: float) -> float:
    """d Fy / d alpha of `dugoff` [N/rad]."""
    t = math.tan(alpha)
    return dugoff_dt(t, c, mu_fz) * (1.0 + t * t)


@nb.njit(cache=True)
def slip_angles(vy: float, r: float, delta: float, vx: float, lf: float, lr: float):
    vx = max(vx, VX_MIN)
    return delta - math.atan((vy + lf * r) / vx), -math.atan((vy - lr * r) / vx)


# The kernels below work on tan(alpha) directly: with q = (vy + lf r) / vx,
# tan(delta - atan q) = (tan delta - q) / (1 + q tan delta) and tan(alpha_r) = -(vy - lr r) / vx,
# so a force evaluation needs no transcendental function once tan(delta) and cos(delta) are
# known (computed once per filter step, not once per sigma point). Mathematically identical to
# the slip-angle form above (tested).


@nb.njit(cache=True, inline="always")
def _tan_slips(vy: float, r: float, tan_d: float, vx: float, lf: float, lr: float):
    vxs = max(vx, VX_MIN)
    qf = (vy + lf * r) / vxs
    qr = (vy - lr * r) / vxs
    return (tan_d - qf) / (1.0 + qf * tan_d), -qr, qf, vxs


@nb.njit(cache=True, inline="always")
def forces_trig(vy: float, r: float, tan_d: float, vx: float, p: np.ndarray):
    tf, tr, _, _ = _tan_slips(vy, r, tan_d, vx, p[P_LF], p[P_LR])
    return (
        dugoff_t(tf, p[P_C_FRONT], p[P_MU] * p[P_FZ_FRONT]),
        dugoff_t(tr, p[P_C_REAR], p[P_MU] * p[P_FZ_REAR]),
    )


@nb.njit(cache=True, inline="always")
def force_jacobian_trig(vy: float, r: float, tan_d: float, vx: float, p: np.ndarray):
    """Partial derivatives (dFf/dvy, dFf/dr, dFr/dvy, dFr/dr)."""
    lf = p[P_LF]
    lr = p[P_LR]
    tf, tr, qf, vxs = _tan_slips(vy, r, tan_d, vx, lf, lr)
    kf = dugoff_dt(tf, p[P_C_FRONT], p[P_MU] * p[P_FZ_FRONT])
    kr = dugoff_dt(tr, p[P_C_REAR], p[P_MU] * p[P_FZ_REAR])
    # d tf / d qf = -(1 + tan_d^2) / (1 + qf tan_d)^2, d qf / d vy = 1 / vx, d qf / d r = lf / vx
    den = 1.0 + qf * tan_d
    dtf_dq = -(1.0 + tan_d * tan_d) / (den * den)
    gf = kf * dtf_dq / vxs
    gr = -kr / vxs
    return gf, gf * lf, gr, -gr * lr


@nb.njit(cache=True, inline="always")
def transition_trig(
    vy: float, r: float, tan_d: float, cos_d: float, vx: float, p: np.ndarray, dt: float
):
    fy_front, fy_rear = forces_trig(vy, r, tan_d, vx, p)
    dvy = (fy_front * cos_d + fy_rear) / p[P_MASS] - vx * r
    dr = (p[P_LF] * fy_front * cos_d - p[P_LR] * fy_rear) / p[P_IZZ]
    return vy + dt * dvy, r + dt * dr


@nb.njit(cache=True, inline="always")
def transition_jacobian_trig(
    vy: float, r: float, tan_d: float, cos_d: float, vx: float, p: np.ndarray, dt: float
):
    """(A00, A01, A10, A11) of the Euler step; tuples, not arrays, keep the kernels free of
    reference-counted temporaries."""
    dff_dvy, dff_dr, dfr_dvy, dfr_dr = force_jacobian_trig(vy, r, tan_d, vx, p)
    m = p[P_MASS]
    izz = p[P_IZZ]
    lf = p[P_LF]
    lr = p[P_LR]
    return (
        1.0 + dt * (dff_dvy * cos_d + dfr_dvy) / m,
        dt * ((dff_dr * cos_d + dfr_dr) / m - vx),
        dt * (lf * dff_dvy * cos_d - lr * dfr_dvy) / izz,
        1.0 + dt * (lf * dff_dr * cos_d - lr * dfr_dr) / izz,
    )


@nb.njit(cache=True, inline="always")
def measurement_trig(vy: float, r: float, tan_d: float, cos_d: float, vx: float, p: np.ndarray):
    """(ay, r, Fy_front, Fy_rear) of Eq. 5; ay as the body-fixed accelerometer reads it (the
    force-based ay times ay_gain, the roll-gravity leakage)."""
    fy_front, fy_rear = forces_trig(vy, r, tan_d, vx, p)
    return (fy_front * cos_d + fy_rear) / p[P_MASS] * p[P_AY_GAIN], r, fy_front, fy_rear


@nb.njit(cache=True, inline="always")
def measurement_jacobian_trig(
    vy: float, r: float, tan_d: float, cos_d: float, vx: float, p: np.ndarray
):
    """Rows 0, 2, 3 of H = d (ay, r, Ff, Fr) / d (vy, r) (row 1 is (0, 1))."""
    dff_dvy, dff_dr, dfr_dvy, dfr_dr = force_jacobian_trig(vy, r, tan_d, vx, p)
    m = p[P_MASS] / p[P_AY_GAIN]
    return (
        (dff_dvy * cos_d + dfr_dvy) / m,
        (dff_dr * cos_d + dfr_dr) / m,
        dff_dvy,
        dff_dr,
        dfr_dvy,
        dfr_dr,
    )


@nb.njit(cache=True)
def axle_forces(vy: float, r: float, delta: float, vx: float, p: np.ndarray):
    """Front and rear axle lateral forces [N] (wheel frame) at state (vy, r)."""
    return forces_trig(vy, r, math.tan(delta), vx, p)


@nb.njit(cache=True)
def state_derivative(vy: float, r: float, delta: float, vx: float, p: np.ndarray):
    """Eq. 4: (d vy / dt, d r / dt)."""
    fy_front, fy_rear = axle_forces(vy, r, delta, vx, p)
    cos_d = math.cos(delta)
    dvy = (fy_front * cos_d + fy_rear) / p[P_MASS] - vx * r
    dr = (p[P_LF] * fy_front * cos_d - p[P_LR] * fy_rear) / p[P_IZZ]
    return dvy, dr


@nb.njit(cache=True)
def transition(vy: float, r: float, delta: float, vx: float, p: np.ndarray, dt: float):
    """One explicit Euler step of Eq. 4."""
    return transition_trig(vy, r, math.tan(delta), math.cos(delta), vx, p, dt)


@nb.njit(cache=True)
def transition_jacobian(
    vy: float, r: float, delta: float, vx: float, p: np.ndarray, dt: float, out: np.ndarray
) -> None:
    """Eq. 1: A = d transition / d x (2 x 2) written into `out`, analytically."""
    a = transition_jacobian_trig(vy, r, math.tan(delta), math.cos(delta), vx, p, dt)
    out[0, 0] = a[0]
    out[0, 1] = a[1]
    out[1, 0] = a[2]
    out[1, 1] = a[3]


@nb.njit(cache=True)
def measurement(
    vy: float, r: float, delta: float, vx: float, p: np.ndarray, out: np.ndarray, nz: int
) -> None:
    """Eq. 5: (ay, r) for Y1 (nz = 2), plus (Fy_front, Fy_rear) for Y2 (nz = 4)."""
    h = measurement_trig(vy, r, math.tan(delta), math.cos(delta), vx, p)
    for i in range(nz):
        out[i] = h[i]


@nb.njit(cache=True)
def measurement_jacobian(
    vy: float, r: float, delta: float, vx: float, p: np.ndarray, out: np.ndarray, nz: int
) -> None:
    """H = d measurement / d x (nz x 2) written into `out`, analytically."""
    h = measurement_jacobian_trig(vy, r, math.tan(delta), math.cos(delta), vx, p)
    out[0, 0] = h[0]
    out[0, 1] = h[1]
    out[1, 0] = 0.0
    out[1, 1] = 1.0
    if nz == 4:
        out[2, 0] = h[2]
        out[2, 1] = h[3]
        out[3, 0] = h[4]
        out[3, 1] = h[5]


@nb.njit(cache=True)
def simulate(
    p: np.ndarray, delta: np.ndarray, vx: np.ndarray, dt: float, vy0: float, r0: float
) -> np.ndarray:
    """Integrate the model over an input history: rows (vy, r, ay, Fy_front, Fy_rear).

    Used to build test data and as the open-loop reference; it steps with the filters' own
    Euler discretisation (sub-stepping would be a different model)."""
    n = delta.shape[0]
    out = np.empty((n, 5))
    vy = vy0
    r = r0
    for k in range(n):
        if k > 0:
            vy, r = transition(vy, r, delta[k - 1], vx[k - 1], p, dt)
        fy_front, fy_rear = axle_forces(vy, r, delta[k], vx[k], p)
        out[k, 0] = vy
        out[k, 1] = r
        out[k, 2] = (fy_front * math.cos(delta[k]) + fy_rear) / p[P_MASS] * p[P_AY_GAIN]
        out[k, 3] = fy_front
        out[k, 4] = fy_rear
    return out


def synthetic_frame(
    truth: Vehicle,
    seed: int,
    duration_s: float = 20.0,
    vx_mean: float = 20.0,
    delta_amplitude: float = 0.04,
    noise: Mapping[str, float] | None = None,
    dt: float = 0.01,
) -> pd.DataFrame:
    """A canonical manoeuvre made by the model itself: random multi-sine steering at a slowly
    varying speed, noisy sensors, axle forces split evenly onto the wheels. For unit tests,
    oracle comparisons and benchmarks where the real data producers are not needed; a filter
    run on it with other tyre parameters than `truth` sees a genuine model mismatch."""
    rng = np.random.default_rng(seed)
    noise = {"ay": 0.1, "yaw_rate": 0.003, "fy": 80.0, **(noise or {})}
    n = int(round(duration_s / dt))
    t = np.arange(n) * dt
    delta = np.zeros(n)
    for _ in range(4):
        freq = rng.uniform(0.1, 1.2)
        delta += rng.uniform(0.3, 1.0) * np.sin(2 * np.pi * freq * t + rng.uniform(0, 2 * np.pi))
    delta *= delta_amplitude / max(np.abs(delta).max(), 1e-9)
    delta *= np.clip(t / 1.0, 0.0, 1.0)  # start from straight running
    vx = vx_mean + 2.0 * np.sin(2 * np.pi * t / max(duration_s, 1.0) + rng.uniform(0, 6.28))
    states = simulate(truth.packed(), delta, vx, dt, 0.0, 0.0)
    vy, r, ay, fy_front, fy_rear = states.T
    frame = pd.DataFrame(
        {
            "t": t,
            "vx": vx,
            "ax": np.gradient(vx, dt),
            "ay": ay + rng.normal(0, noise["ay"], n),
            "yaw_rate": r + rng.normal(0, noise["yaw_rate"], n),
            "delta": delta,
        }
    )
    for wheel, axle_force, fz in (
        ("fl", fy_front, truth.fz_front),
        ("fr", fy_front, truth.fz_front),
        ("rl", fy_rear, truth.fz_rear),
        ("rr", fy_rear, truth.fz_rear),
    ):
        frame[f"fx_{wheel}"] = 0.0
        frame[f"fy_{wheel}"] = axle_force / 2 + rng.normal(0, noise["fy"] / math.sqrt(2), n)
        frame[f"fz_{wheel}"] = fz / 2
    frame["beta"] = np.arctan2(vy, vx)
    return frame
