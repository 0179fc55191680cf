"""The simulator's cars: the proving ground's saloon (the paper's car), a light hatchback and a
heavy SUV that differ from it in every quantity that shapes the dynamics, by the names the
campaign CLI's --vehicle and the simulate stage's campaigns take."""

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

# A large SUV (D-segment, 2.0 l diesel class, rear-driven as the model's driveline is): heavy,
# tall (the CG 0.65 m up keeps the inner wheels loaded at 1 g: 9.1 kN of transfer against
# 11.3 kN per side), long, slow steering, soft in roll, on tall 255/55 R19-class tyres whose
# cornering stiffness per load is below the saloon's. Plausible magnitudes, not a measured car.
SUV = VehicleParams(
    mass=2300.0,  # kg, kerb plus driver and logger
    izz=4400.0,  # kg m^2, about 1.0 m lf lr
    lf=1.42,  # m: 51 % of the weight on the front axle
    lr=1.48,  # m, wheelbase 2.90 m
    track_f=1.62,
    track_r=1.63,
    h_cg=0.65,
    unsprung_mass=230.0,
    h_rc_f=0.10,
    h_rc_r=0.15,
    ixx_s=1050.0,
    roll_stiffness=150e3,  # N m/rad: about 5 deg/g roll gradient
    roll_stiffness_front_share=0.55,
    roll_damping_ratio=0.35,
    wheel_radius=0.37,
    wheel_inertia_f=1.6,
    wheel_inertia_r=1.8,
    relax_lat=0.6,
    relax_lon=0.22,
    cda=0.95,  # Cd 0.34, A 2.8 m^2
    drive_torque_max=5000.0,
    drive_power_max=170e3,
    brake_torque_max_f=3800.0,
    brake_torque_max_r=2200.0,
    brake_bias_f=0.66,
    steering_ratio=16.5,
    road_steer_max=0.55,
)
# nominal load near m g / 4 (5640 N); less cornering stiffness per load and a stronger fall of
# friction with load than the saloon's tyres (a tall all-season SUV tyre)
SUV_FRONT_TYRE = TyreParams(fz0=5600.0, pky1=12.5, pky2=1.6, pdy2=-0.1, pdx2=-0.09)
SUV_REAR_TYRE = TyreParams(fz0=5600.0, pky1=18.0, pky2=1.9, pdy2=-0.1, pdx2=-0.09)

VEHICLES: dict[str, tuple[VehicleParams, TyreParams, TyreParams]] = {
    "hatchback": (HATCHBACK, HATCHBACK_TYRE, HATCHBACK_TYRE),
    "suv": (SUV, SUV_FRONT_TYRE, SUV_REAR_TYRE),
    "saloon": (DEFAULT_VEHICLE, FRONT_TYRE, REAR_TYRE),  # the proving ground's car
}
