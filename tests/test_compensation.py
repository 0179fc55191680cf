"""pipeline.compensation against the effects pipeline.sim.realism makes: each compensation
undoes its effect on a run whose truth is known."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from pipeline import compensation
from pipeline.sim import model, realism

RATE = 100.0


def test_roll_compensation_inverts_the_rolled_accelerometer() -> None:
    ay = np.linspace(-9.0, 9.0, 181)
    gradient = np.radians(4.6) / 9.81  # 4.6 deg/g, the hatchback's
    phi = gradient * ay
    measured = ay * np.cos(phi) + compensation.G * np.sin(phi)
    assert np.max(np.abs(measured - ay)) > 0.5  # what is left without it
    np.testing.assert_allclose(compensation.roll_compensated_ay(measured, gradient), ay, atol=1e-9)


def test_lever_arm_compensation_removes_most_of_the_offset_terms() -> None:
    t = np.arange(0.0, 30.0, 1.0 / RATE)
    truth = {name: np.zeros(t.size) for name in model.OUTPUT_COLUMNS}
    truth["t"] = t
    truth["yaw_rate"] = 0.4 * np.sin(2 * np.pi * 0.4 * t)  # a slalom's yaw
    position = (-0.45, -0.15, 0.0)
    dax, day = realism.lever_arm(truth, t, position)
    ax_cg, ay_cg = np.zeros(t.size), 0.5 * np.sin(2 * np.pi * 0.4 * t)
    ax_cg_hat, ay_cg_hat = compensation.lever_arm_to_cg(
        ax_cg + dax, ay_cg + day, truth["yaw_rate"], position[:2], RATE
    )
    inner = slice(200, None)  # past the low-pass's start
    before = np.sqrt(np.mean(day[inner] ** 2))
    after = np.sqrt(np.mean((ay_cg_hat - ay_cg)[inner] ** 2))
    assert before > 0.3
    # what is left is the causal derivative's lag (its low-pass delays r_dot by ~45 ms)
    assert after < 0.15 * before
    assert np.sqrt(np.mean((ax_cg_hat - ax_cg)[inner] ** 2)) < 0.15 * np.sqrt(
        np.mean(dax[inner] ** 2)
    )


@pytest.mark.parametrize("lag_s", [0.0, 0.025, 0.043])
def test_can_latency_is_found_to_a_fraction_of_a_sample(lag_s: float) -> None:
    rng = np.random.default_rng(2)
    t = np.arange(0.0, 60.0, 1.0 / RATE)
    # speed changes of a handling run: accelerations and brakings of a few m/s^2
    w1, w2 = 2 * np.pi * 0.11, 2 * np.pi * 0.37
    ax = 2.5 * np.sin(w1 * t) + 1.5 * np.sin(w2 * t + 1.0)
    vx_true = 20.0 - 2.5 / w1 * np.cos(w1 * t) - 1.5 / w2 * np.cos(w2 * t + 1.0)
    vx_can = np.interp(t - lag_s, t, vx_true) + rng.normal(0.0, 0.014, t.size)
    ax_imu = ax + rng.normal(0.0, 0.5, t.size)  # vibration
    assert compensation.can_latency(vx_can, ax_imu, RATE) == pytest.approx(lag_s, abs=0.004)


def test_reference_speed_leaves_out_the_slipping_wheels() -> None:
    v = 20.0
    braking = np.array([[0.85 * v, 0.9 * v, 0.97 * v, 0.98 * v]])  # fronts lock first
    driving = np.array([[v, 1.001 * v, 1.08 * v, 1.1 * v]])  # the rear axle spins
    assert compensation.reference_speed(braking, np.array([-6.0]))[0] == pytest.approx(0.98 * v)
    assert compensation.reference_speed(driving, np.array([2.0]))[0] == pytest.approx(v)


CONFIG = compensation.CompensationConfig(
    can_latency=True,
    max_latency_s=0.2,
    lever_arm=True,
    imu_position=(-0.45, -0.15),
    yaw_acceleration_hz=5.0,
    roll=True,
    roll_gradient_deg_per_g=3.5,
)
OFF = compensation.CompensationConfig(
    **{**CONFIG.__dict__, "can_latency": False, "lever_arm": False, "roll": False}
)


def _run(seed: int, lag_s: float) -> tuple[pd.DataFrame, pd.DataFrame]:
    """A handling run as the CG sees it and as a logger with `CONFIG`'s sensors records it:
    CAN `lag_s` late, the IMU at CONFIG.imu_position, the body rolling CONFIG's gradient."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, 40.0, 1.0 / RATE)
    w = 2 * np.pi * rng.uniform(0.2, 0.6, 3)
    yaw_rate = 0.3 * np.sin(w[0] * t) + 0.1 * np.sin(w[1] * t + 1.0)
    ax = 2.0 * np.sin(w[2] * t)
    vx = 20.0 - 2.0 / w[2] * np.cos(w[2] * t)
    ay = vx * yaw_rate
    delta = 0.05 * np.sin(w[0] * t + 0.2)
    cg = pd.DataFrame({"t": t, "vx": vx, "ax": ax, "ay": ay, "yaw_rate": yaw_rate, "delta": delta})
    truth = {name: np.zeros(t.size) for name in model.OUTPUT_COLUMNS}
    truth.update(t=t, yaw_rate=yaw_rate)
    dax, day = realism.lever_arm(truth, t, (*CONFIG.imu_position, 0.0))
    phi = np.radians(CONFIG.roll_gradient_deg_per_g) / compensation.G * ay
    logged = cg.copy()
    logged["ax"] = ax + dax
    logged["ay"] = (ay + day) * np.cos(phi) + compensation.G * np.sin(phi)
    for channel in compensation.CAN_CHANNELS:
        logged[channel] = np.interp(t - lag_s, t, cg[channel].to_numpy())
    return cg, logged


def test_all_off_leaves_the_campaign_as_logged() -> None:
    _, logged = _run(0, 0.025)
    out, report = compensation.compensate_campaign({"a": logged}, OFF, RATE)
    assert report is None
    pd.testing.assert_frame_equal(out["a"], logged)


def test_the_campaign_is_brought_back_to_the_cg_and_each_compensation_can_be_taken_out() -> None:
    runs = {f"r{k}": _run(k, 0.03) for k in range(3)}
    out, report = compensation.compensate_campaign(
        {i: logged for i, (_, logged) in runs.items()}, CONFIG, RATE
    )
    assert report["applied"] == ["can_latency", "lever_arm", "roll"]
    assert report["can_latency_s"] == pytest.approx(0.03, abs=0.004)
    inner = slice(200, -50)  # past the low-pass's start, before the held end
    for i, (cg, logged) in runs.items():
        frame = out[i]
        assert compensation.applied(frame) == compensation.COMPENSATIONS
        for channel, before_at_most, after_at_most in (("ay", 0.3, 0.1), ("vx", 0.0, 0.01)):
            before = np.abs(logged[channel] - cg[channel]).to_numpy()[inner].max()
            after = np.abs(frame[channel] - cg[channel]).to_numpy()[inner].max()
            assert after < after_at_most and before > max(before_at_most, 2 * after), channel
        # one compensation out: that channel's error comes back, the others' do not
        no_roll = compensation.uncompensated(frame, "roll")
        roll_error = np.abs(no_roll["ay"] - cg["ay"]).to_numpy()[inner].max()
        assert roll_error > 0.3
        np.testing.assert_array_equal(no_roll["vx"], frame["vx"])
        no_latency = compensation.uncompensated(frame, "can_latency")
        np.testing.assert_allclose(no_latency["vx"], logged["vx"], atol=1e-12)
        np.testing.assert_array_equal(no_latency["ay"], frame["ay"])


def test_the_test_track_profile_is_a_valid_params_set() -> None:
    """profiles/test_track.yaml over params.yaml: every section it touches reads strictly, the
    car it gives the estimators is not the simulated one, and lever arm and roll are compensated."""
    import yaml

    from pipeline.settings import from_params
    from pipeline.sim.catalogue import SimulateSettings
    from pipeline.sim.vehicle import VehicleParams as SimulatedCar
    from pipeline.vehicle import vehicle_from_params
    from stages.common import deep_merge
    from tests.repo_params import REPO, repo_params

    profile = yaml.safe_load((REPO / "profiles/test_track.yaml").read_text())
    params = deep_merge(repo_params(), profile, ("type_mix",))
    simulate = from_params(SimulateSettings, params["simulate"], "simulate")
    assert simulate.realism == realism.TEST_TRACK
    assert 0.5 < simulate.mu_mean - simulate.mu_spread < simulate.mu_mean + simulate.mu_spread < 1.1
    cfg = from_params(compensation.CompensationConfig, params["compensate"], "compensate")
    assert cfg.enabled == ("lever_arm", "roll")
    assert tuple(cfg.imu_position) == realism.TEST_TRACK.imu_position[:2]
    nominal, car = vehicle_from_params(params["vehicle"]).chassis, SimulatedCar()
    assert abs(nominal.mass / car.mass - 1.0) > 0.05 and abs(nominal.izz / car.izz - 1.0) > 0.05
    assert nominal.lf != car.lf and nominal.lf + nominal.lr == pytest.approx(car.lf + car.lr)


def test_a_negative_latency_estimate_is_reported_and_not_applied() -> None:
    """The CAN cannot lead the IMU: vx ahead of ax is a biased estimate, left unapplied."""
    cg, logged = _run(3, -0.05)
    cfg = compensation.CompensationConfig(**{**OFF.__dict__, "can_latency": True})
    out, report = compensation.compensate_campaign({"a": logged}, cfg, RATE)
    assert report["can_latency_s"] == pytest.approx(-0.05, abs=0.004)
    assert report["can_latency_applied_s"] == 0.0
    np.testing.assert_array_equal(out["a"]["vx"], logged["vx"])
