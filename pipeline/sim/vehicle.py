"""The simulated vehicle: the paper's BMW 3 series (section 2.3) plus documented values.

Mass, yaw inertia and axle distances are the paper's. Everything else is a plausible value for
a rear-wheel-drive D-segment saloon of that class (F30-like), chosen and justified in
docs/simulator.md; none of it is measured.
"""

from __future__ import annotations

from dataclasses import astuple, dataclass

import numpy as np

from pipeline.sim.tyre import FRONT_TYRE, REAR_TYRE, TyreParams

G = 9.81


@dataclass(frozen=True)
class VehicleParams:
    mass: float = 1970.0  # kg, paper
    izz: float = 3498.0  # kg m^2, paper
    lf: float = 1.47  # m, paper
    lr: float = 1.41  # m, paper
    track_f: float = 1.535  # m
    track_r: float = 1.575  # m
    h_cg: float = 0.55  # m, whole-vehicle CG height
    unsprung_mass: float = 180.0  # kg, four corners together
    h_rc_f: float = 0.08  # m, front roll-centre height
    h_rc_r: float = 0.12  # m, rear roll-centre height
    ixx_s: float = 700.0  # kg m^2, sprung-mass roll inertia about the roll axis
    roll_stiffness: float = 137e3  # N m/rad, both axles: about 3.5 deg/g roll gradient
    roll_stiffness_front_share: float = 0.5
    roll_damping_ratio: float = 0.4
    wheel_radius: float = 0.32  # m, loaded radius
    wheel_inertia_f: float = 1.1  # kg m^2, wheel, tyre, disc, hub
    wheel_inertia_r: float = 1.3  # kg m^2, plus a share of the driveline
    relax_lat: float = 0.5  # m, lateral relaxation length
    relax_lon: float = 0.2  # m, longitudinal relaxation length
    cda: float = 0.64  # m^2, drag coefficient 0.29 times frontal area 2.2 m^2
    air_density: float = 1.2  # kg/m^3
    rolling_resistance: float = 0.012  # moment / (Fz R)
    pitch_gradient: float = 0.0027  # rad per m/s^2 (about 1.5 deg/g nose down in braking)
    tau_load_transfer: float = 0.03  # s, lag of the quasi-static load transfer (pitch/heave)
    tau_steer: float = 0.03  # s, steering system lag behind the driver's command
    tau_drive: float = 0.12  # s, engine torque build-up
    tau_brake: float = 0.05  # s, brake pressure build-up
    drive_torque_max: float = 4200.0  # N m at the rear axle (both wheels)
    drive_power_max: float = 185e3  # W at the wheels
    brake_torque_max_f: float = 3200.0  # N m per front wheel
    brake_torque_max_r: float = 1800.0  # N m per rear wheel
    brake_bias_f: float = 0.68  # front share of the driver's brake torque
    abs_slip: float = 0.15  # ABS releases the brake fully at this slip ratio
    abs_width: float = 0.05  # and starts releasing this much earlier
    steering_ratio: float = 15.0  # steering wheel angle / road wheel angle
    road_steer_max: float = 0.55  # rad, road wheel lock (about 470 deg at the steering wheel)
    g: float = G

    @property
    def wheelbase(self) -> float:
        return self.lf + self.lr

    @property
    def sprung_mass(self) -> float:
        return self.mass - self.unsprung_mass

    @property
    def h_cg_sprung(self) -> float:
        """Sprung-mass CG height, so that the whole vehicle's CG sits at h_cg."""
        unsprung_moment = self.unsprung_mass * self.wheel_radius
        return (self.mass * self.h_cg - unsprung_moment) / self.sprung_mass

    @property
    def roll_arm(self) -> float:
        """Sprung CG height above the roll axis."""
        h_axis = self.h_rc_f + (self.h_rc_r - self.h_rc_f) * self.lf / self.wheelbase
        return self.h_cg_sprung - h_axis

    def static_axle_loads(self) -> tuple[float, float]:
        """Front and rear axle loads at rest, N."""
        weight = self.mass * self.g
        return weight * self.lr / self.wheelbase, weight * self.lf / self.wheelbase

    def pack(self) -> np.ndarray:
        """Parameters plus the derived values the integrator needs, in VP_* order."""
        k_f = self.roll_stiffness * self.roll_stiffness_front_share
        k_r = self.roll_stiffness - k_f
        c_total = 2.0 * self.roll_damping_ratio * np.sqrt(self.roll_stiffness * self.ixx_s)
        derived = (
            self.wheelbase,
            self.sprung_mass,
            self.roll_arm,
            k_f,
            k_r,
            c_total * self.roll_stiffness_front_share,
            c_total * (1.0 - self.roll_stiffness_front_share),
        )
        return np.array((*astuple(self), *derived), dtype=np.float64)


_FIELDS = [f for f in VehicleParams.__dataclass_fields__]
_DERIVED = ["wheelbase", "sprung_mass", "roll_arm", "k_roll_f", "k_roll_r", "c_roll_f", "c_roll_r"]
VP = {name: i for i, name in enumerate([*_FIELDS, *_DERIVED])}


def axle_cornering_stiffness(
    vehicle: VehicleParams, front: TyreParams = FRONT_TYRE, rear: TyreParams = REAR_TYRE
) -> tuple[float, float]:
    """Front and rear axle cornering stiffness at the static loads, N/rad."""
    fz_f, fz_r = vehicle.static_axle_loads()
    return 2.0 * front.cornering_stiffness(fz_f / 2.0), 2.0 * rear.cornering_stiffness(fz_r / 2.0)


def understeer_gradient(
    vehicle: VehicleParams, front: TyreParams = FRONT_TYRE, rear: TyreParams = REAR_TYRE
) -> float:
    """Linear-range understeer gradient K (rad of road wheel angle per m/s^2 of ay).

    delta = L / R + K * ay, with K = m / L * (lr / C_f - lf / C_r) (Gillespie 1992, ch. 6).
    """
    c_f, c_r = axle_cornering_stiffness(vehicle, front, rear)
    return vehicle.mass / vehicle.wheelbase * (vehicle.lr / c_f - vehicle.lf / c_r)


DEFAULT_VEHICLE = VehicleParams()
