"""Physics checks of the proving-ground simulator (pipeline/sim) against first principles."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.sim import drivers, model, sensors
from pipeline.sim.esc import esc_params
from pipeline.sim.tyre import FRONT_TYRE, REAR_TYRE
from pipeline.sim.vehicle import VehicleParams, understeer_gradient

VEHICLE = VehicleParams()
VP = VEHICLE.pack()
K_US = understeer_gradient(VEHICLE)
EP = esc_params(K_US, VEHICLE.wheelbase)
COL = {name: i for i, name in enumerate(model.OUTPUT_COLUMNS)}
G = VEHICLE.g


def run(inputs: drivers.DriverInputs, mu: float = 1.0, esc: bool = False, dt: float = 0.0025):
    x0 = model.initial_state(VP, inputs.x0, inputs.y0, inputs.psi0, inputs.v0)
    out, status = model.simulate(
        VP, FRONT_TYRE.pack(), REAR_TYRE.pack(), mu, dt, x0,
        inputs.steer_ol, inputs.vref, inputs.axref, inputs.lat_mode, inputs.lon_mode,
        inputs.path, inputs.closed, drivers.PATH_DS, inputs.driver, esc, EP,
    )  # fmt: skip
    return {name: out[:, i] for name, i in COL.items()}, status


def open_loop(v0: float, steer: np.ndarray, **kw) -> drivers.DriverInputs:
    return drivers._inputs(steer.size, v0, drivers.driver_params(K_US), steer_ol=steer, **kw)


def beta(out) -> np.ndarray:
    return np.arctan2(out["vy"], out["vx"])


def test_straight_line_has_no_sideslip_and_no_yaw() -> None:
    n = 1500
    # cruise, then full throttle, then hard braking: still straight
    vref = np.where(np.arange(n) < 500, 20.0, 40.0)
    lon = np.where(np.arange(n) < 1000, 0, 2)
    out, status = run(open_loop(20.0, np.zeros(n), vref=vref, lon_mode=lon, axref=np.full(n, -6.0)))
    assert status in (model.STATUS_DONE, model.STATUS_STOPPED)
    assert np.abs(out["vx"]).max() > 20.0  # it did accelerate
    assert out["ax"].min() < -5.0  # and brake
    assert np.abs(beta(out)).max() < 1e-12
    assert np.abs(out["yaw_rate"]).max() < 1e-12
    assert np.abs(out["fy_fl"]).max() < 1e-6


def test_mirrored_steering_gives_mirrored_response() -> None:
    inputs = drivers.random_steer(np.random.default_rng(3), 1.0, VEHICLE.wheelbase, K_US)
    left, s1 = run(inputs, esc=True)
    inputs.steer_ol = -inputs.steer_ol
    right, s2 = run(inputs, esc=True)
    assert s1 == s2 == model.STATUS_DONE
    assert np.abs(left["ay"]).max() > 6.0  # a demanding run, ESC and limit included
    for name in ("vy", "yaw_rate", "ay", "delta", "roll"):
        scale = np.abs(left[name]).max()
        np.testing.assert_allclose(right[name], -left[name], atol=1e-9 * scale)
    np.testing.assert_allclose(right["vx"], left["vx"], rtol=1e-10)
    for side_a, side_b in (("fl", "fr"), ("rl", "rr")):
        np.testing.assert_allclose(right[f"fz_{side_a}"], left[f"fz_{side_b}"], atol=1e-6)
        np.testing.assert_allclose(right[f"fy_{side_a}"], -left[f"fy_{side_b}"], atol=1e-6)
        np.testing.assert_allclose(right[f"fx_{side_a}"], left[f"fx_{side_b}"], atol=1e-6)


def _slow_spiral(mu: float, v: float, final_steer: float, ramp_s: float = 60.0):
    n = int(ramp_s / model.CONTROL_DT)
    steer = np.linspace(0.0, final_steer, n)
    return run(open_loop(v, steer), mu=mu)


def test_low_ay_understeer_matches_tyre_and_load_data() -> None:
    """delta = L/R + K ay in the linear range; K from the axle cornering stiffnesses.

    Tolerance 10 % of K: the remaining differences are the non-linearity of the Magic Formula
    at 1-2 deg slip, the lateral load transfer on the degressive cornering stiffness, and the
    small rear drive slip.
    """
    out, _ = _slow_spiral(1.0, 20.0, 0.05)
    ay = out["vx"] * out["yaw_rate"]
    sel = (np.abs(ay) > 0.5) & (np.abs(ay) < 2.0)
    excess = out["delta"][sel] - VEHICLE.wheelbase * out["yaw_rate"][sel] / out["vx"][sel]
    k_fit = np.polyfit(ay[sel], excess, 1)[0]
    assert K_US > 0.0  # the documented vehicle understeers
    assert k_fit == pytest.approx(K_US, rel=0.10)


@pytest.mark.parametrize("mu", [1.0, 0.8])
def test_steady_cornering_saturates_near_mu_g(mu: float) -> None:
    """The limit lies between 0.85 and 1.0 mu g.

    Below mu g because the lateral load transfer meets the tyres' load sensitivity (about 3 %
    at the limit), the rear tyres also carry the drive force that holds the speed against the
    cornering drag (combined slip) and the understeering car saturates its front axle first.
    """
    out, _ = _slow_spiral(mu, 22.0, 0.12)
    ay = np.abs(out["ay"])
    assert ay.max() <= mu * G * 1.001
    assert ay.max() >= 0.85 * mu * G
    # beyond the peak, more steering does not buy more lateral acceleration
    late = ay[-len(ay) // 5 :]
    assert late.max() - late.min() < 0.05 * mu * G


def test_braking_deceleration_never_exceeds_mu_g() -> None:
    n = 600
    for mu in (1.0, 0.9):
        out, status = run(
            open_loop(30.0, np.zeros(n), lon_mode=np.full(n, 2), axref=np.full(n, -15.0)),
            mu=mu,
        )
        assert status == model.STATUS_STOPPED
        tyre_fx = sum(out[f"fx_{w}"] for w in ("fl", "fr", "rl", "rr")) / VEHICLE.mass
        assert tyre_fx.min() >= -mu * G * (1.0 + 1e-9)
        drag = 0.5 * VEHICLE.air_density * VEHICLE.cda * out["vx"] ** 2 / VEHICLE.mass
        assert np.all(-out["ax"] <= mu * G + drag + 1e-9)
        # ABS keeps the deceleration near the limit rather than locking the wheels
        assert -np.median(out["ax"][100:-50]) >= 0.85 * mu * G


def test_measured_ay_matches_tyre_forces_over_mass_within_noise() -> None:
    inputs = drivers.random_steer(np.random.default_rng(5), 1.0, VEHICLE.wheelbase, K_US)
    out, _ = run(inputs)
    wheels = ("fl", "fr", "rl", "rr")
    # Newton in the model: body-frame sum of the tyre forces over m is the lateral acceleration
    fy_body = (
        (out["fx_fl"] + out["fx_fr"]) * np.sin(out["delta"])
        + (out["fy_fl"] + out["fy_fr"]) * np.cos(out["delta"])
        + out["fy_rl"]
        + out["fy_rr"]
    )
    np.testing.assert_allclose(fy_body / VEHICLE.mass, out["ay"], atol=1e-9)
    # and through the sensors: IMU ay against the transducers' forces
    noise = sensors.SensorNoise()
    logs = sensors.measure(out, np.random.default_rng(9), VEHICLE.steering_ratio, noise)
    t_imu, ay_g, _ = logs["vehicle_can"]["IMU_AccY"]
    ay_imu = ay_g * sensors.G_STANDARD
    wft = {k: np.interp(t_imu, v[0], v[1] * 1000.0) for k, v in logs["wft"].items()}
    delta = np.interp(t_imu, out["t"], out["delta"])
    roll = np.interp(t_imu, out["t"], out["roll"])
    fy_meas = (
        (wft["WFT_FL_Fx"] + wft["WFT_FR_Fx"]) * np.sin(delta)
        + (wft["WFT_FL_Fy"] + wft["WFT_FR_Fy"]) * np.cos(delta)
        + sum(wft[f"WFT_{w.upper()}_Fy"] for w in wheels[2:])
    )
    predicted = fy_meas / VEHICLE.mass * np.cos(roll) + sensors.G_STANDARD * np.sin(roll)
    residual = ay_imu - predicted
    assert np.abs(ay_imu).max() > 5.0
    # white noise of the IMU and of the four lateral transducer channels; bias and
    # mounting misalignment are constant per run
    expected = np.hypot(noise.acc_sigma, 2.0 * noise.wft_sigma_xy / VEHICLE.mass)
    detrended = residual - np.polyval(np.polyfit(predicted, residual, 1), predicted)
    assert detrended.std() < 1.3 * expected
    assert abs(residual.mean()) < 4.0 * noise.acc_bias + 0.1


@pytest.mark.parametrize("kind", ["j_turn", "braking_in_turn", "track_lap"])
def test_halving_the_step_changes_the_response_by_less_than_tolerance(kind: str) -> None:
    """Tolerance: 1e-4 deg of sideslip, 1e-3 m/s^2 of ay, 1 N of tyre force (docs/simulator.md)."""
    inputs = drivers.BUILDERS[kind](np.random.default_rng(1), 1.0, VEHICLE.wheelbase, K_US)
    if kind == "track_lap":  # the first 20 s are enough and keep the test fast
        n = 2000
        inputs = drivers._inputs(
            n, inputs.v0, inputs.driver, steer_ol=inputs.steer_ol[:n], vref=inputs.vref[:n],
            lat_mode=inputs.lat_mode[:n], path=inputs.path, closed=True,
            x0=inputs.x0, y0=inputs.y0, psi0=inputs.psi0,
        )  # fmt: skip
    coarse, s1 = run(inputs, dt=model.DEFAULT_STEP)
    fine, s2 = run(inputs, dt=model.DEFAULT_STEP / 2)
    assert s1 == s2
    assert len(coarse["t"]) == len(fine["t"])
    assert np.degrees(np.abs(beta(coarse) - beta(fine))).max() < 1e-4
    assert np.abs(coarse["ay"] - fine["ay"]).max() < 1e-3
    for w in ("fl", "fr", "rl", "rr"):
        for axis in ("x", "y", "z"):
            col = f"f{axis}_{w}"
            assert np.abs(coarse[col] - fine[col]).max() < 1.0
