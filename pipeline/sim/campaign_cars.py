"""The cars of a user's campaign (pipeline.sim.campaign): a hatchback that differs from the
proving ground's saloon, and the saloon itself, by the names the CLI's --vehicle takes."""

from __future__ import annotations

from pipeline.sim.tyre import FRONT_TYRE, REAR_TYRE, TyreParams
from pipeline.sim.vehicle import DEFAULT_VEHICLE, VehicleParams

# A light front-heavy hatchback (C-segment, 1.4 l petrol class), chosen to differ from the
# proving ground's saloon in every quantity that shapes the dynamics. The simulator's driveline
# drives the rear axle (model.py), so this is a rear-driven hatchback of the BMW 1-series kind
# with a front-heavy 61/39 weight split. Values are plausible magnitudes, not a measured car.
HATCHBACK = VehicleParams(
    mass=1250.0,  # kg, kerb plus driver and logger
    izz=1800.0,  # kg m^2, about 0.58 m lf lr (dynamic index 0.9)
    lf=1.0,  # m: 61 % of the weight on the front axle
    lr=1.55,  # m, wheelbase 2.55 m
    track_f=1.47,
    track_r=1.46,
    h_cg=0.53,
    unsprung_mass=140.0,
    h_rc_f=0.06,  # McPherson front
    h_rc_r=0.10,  # twist beam rear
    ixx_s=380.0,
    roll_stiffness=70e3,  # N m/rad: about 4.6 deg/g roll gradient
    roll_stiffness_front_share=0.6,
    roll_damping_ratio=0.35,
    wheel_radius=0.30,  # 195/55 R16
    wheel_inertia_f=0.9,
    wheel_inertia_r=0.8,
    relax_lat=0.45,
    relax_lon=0.18,
    cda=0.62,  # Cd 0.30, A 2.07 m^2
    drive_torque_max=2000.0,  # N m at the driven axle
    drive_power_max=80e3,  # W at the wheels
    brake_torque_max_f=2000.0,
    brake_torque_max_r=800.0,
    brake_bias_f=0.72,
    steering_ratio=14.0,
    road_steer_max=0.6,
)
# one tyre on all four wheels (no staggered fitment): K = 2.21e-3 rad/(m/s^2), 1.24 deg/g (the
# saloon: 1.76e-3); nominal load 3000 N <= m g / 4 keeps the total friction at or below mu m g;
# slightly stronger load sensitivity than the saloon's tyre
HATCHBACK_TYRE = TyreParams(fz0=3000.0, pky1=16.0, pky2=1.3, pdy2=-0.1, pdx2=-0.08)

VEHICLES: dict[str, tuple[VehicleParams, TyreParams, TyreParams]] = {
    "hatchback": (HATCHBACK, HATCHBACK_TYRE, HATCHBACK_TYRE),
    "saloon": (DEFAULT_VEHICLE, FRONT_TYRE, REAR_TYRE),  # the proving ground's car
}
