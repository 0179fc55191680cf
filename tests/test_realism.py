"""The realistic sensor profile (pipeline.sim.realism) against oracles: a sine's RMS, a
finite-differenced sensor position for the lever arm, a steering ramp for the CAN latency."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from pipeline.dataset import hf_rms
from pipeline.sim import model, realism, sensors
from pipeline.sim.realism import IDEAL, TEST_TRACK, SensorRealism

RATE = 200.0


def _truth(duration: float = 30.0, vx: float = 20.0) -> dict[str, np.ndarray]:
    """A smooth planar run on model.OUTPUT_COLUMNS: a slalom of yaw at constant speed."""
    t = np.arange(0.0, duration, 1.0 / RATE)
    out = {name: np.zeros(t.size) for name in model.OUTPUT_COLUMNS}
    out["t"] = t
    out["vx"] = np.full(t.size, vx)
    out["yaw_rate"] = 0.3 * np.sin(2.0 * np.pi * 0.5 * t)
    out["psi"] = 0.3 / np.pi * (1.0 - np.cos(np.pi * t))  # the yaw rate's integral
    out["ay"] = out["vx"] * out["yaw_rate"]
    out["delta"] = 0.02 * t  # a ramp: its delay is its offset
    for wheel in ("fl", "fr", "rl", "rr"):
        out[f"omega_{wheel}"] = out["vx"] / 0.32
    for axis in ("fz",):
        for wheel in ("fl", "fr", "rl", "rr"):
            out[f"{axis}_{wheel}"] = np.full(t.size, 4500.0)
    return out


def test_hf_rms_of_sines_above_and_below_the_cutoff() -> None:
    t = np.arange(0.0, 60.0, 0.01)
    assert hf_rms(2.0 * np.sin(2 * np.pi * 20.0 * t), 100.0) == pytest.approx(
        2.0 / np.sqrt(2.0), rel=0.01
    )
    assert hf_rms(2.0 * np.sin(2 * np.pi * 0.5 * t), 100.0) < 0.01


def test_vibration_has_unit_hf_rms_and_grows_with_speed() -> None:
    truth = _truth(60.0)
    truth["vx"] = np.linspace(5.0, 35.0, truth["t"].size)
    times = np.arange(0.0, 59.0, 0.01)
    shake = realism.vibration(truth, times, np.random.default_rng(1), 0.0, 0.32)  # road only
    assert hf_rms(shake, 100.0) == pytest.approx(1.0, rel=0.02)
    first, last = shake[: times.size // 3], shake[-times.size // 3 :]
    assert hf_rms(last, 100.0) > 2.0 * hf_rms(first, 100.0)


def test_engine_speed_stays_in_the_shift_band_above_first_gear() -> None:
    vx = np.linspace(0.0, 40.0, 2000)  # up to 144 km/h, below top gear's 3500 rpm
    rpm = realism.engine_speed_rpm(vx, 0.32)
    assert rpm.min() == 850.0
    assert rpm[vx > 10.0].max() <= 3500.0 + 1e-9
    assert rpm[vx > 10.0].min() >= 1500.0 - 1e-9


def test_lever_arm_against_the_finite_differenced_sensor_position() -> None:
    truth = _truth()
    t, psi = truth["t"], truth["psi"]
    # the CG's ground path from the body velocities
    heading = np.stack([np.cos(psi), np.sin(psi)], axis=1)
    x_cg = np.cumsum(truth["vx"][:, None] * heading, axis=0) / RATE
    position = (-0.45, -0.15, 0.0)
    offset = np.stack(
        [
            position[0] * np.cos(psi) - position[1] * np.sin(psi),
            position[0] * np.sin(psi) + position[1] * np.cos(psi),
        ],
        axis=1,
    )

    def body_acceleration(path: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        acc = np.gradient(np.gradient(path, t, axis=0), t, axis=0)
        ax = acc[:, 0] * np.cos(psi) + acc[:, 1] * np.sin(psi)
        ay = -acc[:, 0] * np.sin(psi) + acc[:, 1] * np.cos(psi)
        return ax, ay

    ax_cg, ay_cg = body_acceleration(x_cg)
    ax_s, ay_s = body_acceleration(x_cg + offset)
    dax, day = realism.lever_arm(truth, t, position)
    inner = slice(100, -100)
    assert np.max(np.abs(day[inner])) > 0.05  # the test would see a missing term
    np.testing.assert_allclose(dax[inner], (ax_s - ax_cg)[inner], atol=2e-4)
    np.testing.assert_allclose(day[inner], (ay_s - ay_cg)[inner], atol=2e-4)


def _measured(profile: SensorRealism, truth=None, seed: int = 3):
    truth = truth or _truth()
    rng = np.random.default_rng(seed)
    groups = sensors.measure(truth, rng, 15.0)
    drawn = realism.apply(groups, truth, rng, profile, sensors.SensorNoise(), 0.32, 15.0)
    return truth, groups, drawn


def test_the_can_signals_lag_the_imu_by_the_latency() -> None:
    profile = replace(IDEAL, can_latency_s=0.04)
    truth, groups, _ = _measured(profile)
    tc, steer, _ = groups["vehicle_can"]["SteerWhlAng"]
    expected = np.degrees(0.02 * (tc - 0.04)) * 15.0
    # steering noise 0.1 deg rms at the wheel, quantised to 0.1 deg: the lag is 12 deg
    assert np.mean(steer - expected) == pytest.approx(0.0, abs=0.05)
    assert np.mean(steer - np.degrees(0.02 * tc) * 15.0) == pytest.approx(
        -np.degrees(0.02 * 0.04) * 15.0, abs=0.05
    )


def test_vehicle_speed_from_the_front_wheels_carries_their_slip_and_radius_error() -> None:
    truth = _truth()
    truth["omega_fl"] = truth["omega_fr"] = 0.9 * truth["vx"] / 0.32  # braking slip 10 %
    profile = replace(IDEAL, vx_from_wheel_speeds=True, wheel_radius_error=0.01)
    _, groups, drawn = _measured(profile, truth)
    vx = groups["vehicle_can"]["VehSpd"][1] / 3.6
    expected = 0.9 * 20.0 * (1.0 + drawn["wheel_radius_error"])
    assert abs(drawn["wheel_radius_error"]) > 0.0
    assert np.mean(vx) == pytest.approx(expected, abs=0.005)
    assert {"WhlSpd_FL", "WhlSpd_RR"} <= set(groups["vehicle_can"])
    optical = groups["optical"]["Corrsys_Vx"][1] / 3.6
    assert np.mean(optical) == pytest.approx(20.0, abs=0.005)


def test_dropouts_remove_every_channel_inside_the_holes_and_nothing_else() -> None:
    profile = replace(IDEAL, dropouts_per_min=6.0)
    truth = _truth(60.0)
    _, ideal_groups, _ = _measured(IDEAL, truth)
    rng = np.random.default_rng(3)
    groups = sensors.measure(truth, rng, 15.0)
    drawn = realism.apply(groups, truth, rng, profile, sensors.SensorNoise(), 0.32, 15.0)
    assert drawn["n_dropouts"] >= 2
    for group, channels in groups.items():
        for name, (times, _, _) in channels.items():
            full = ideal_groups[group][name][0] if name in ideal_groups[group] else None
            if full is None:
                continue
            lost = full.size - times.size
            assert lost > 0
            # every removed instant lies in a hole: the gaps left are the holes' length
            gaps = np.diff(times)
            period = np.median(gaps)
            assert np.sum(gaps[gaps > 1.5 * period] - period) == pytest.approx(
                drawn["dropout_s"], abs=drawn["n_dropouts"] * 2.5 * period
            )


def test_test_track_hf_noise_lies_in_the_real_cars_range() -> None:
    truth, groups, drawn = _measured(TEST_TRACK, _truth(60.0))
    can = groups["vehicle_can"]
    tc = can["IMU_AccY"][0]
    # resample the dropped-out channels onto their nominal grid before filtering
    grid = np.arange(tc[0], tc[-1], 0.01)
    ay = np.interp(grid, tc, can["IMU_AccY"][1]) * sensors.G_STANDARD
    yaw = np.interp(grid, tc, can["IMU_YawRate"][1])
    assert 1.0 <= drawn["vibration_ay"] <= 3.8
    assert hf_rms(ay, 100.0) == pytest.approx(drawn["vibration_ay"], rel=0.1)
    assert hf_rms(yaw, 100.0) == pytest.approx(drawn["vibration_yaw_rate_deg"], rel=0.15)


def test_glitches_stand_out_of_the_vibration() -> None:
    truth, groups, drawn = _measured(TEST_TRACK, _truth(120.0))
    sigmas = realism.glitch_sigmas(drawn, sensors.SensorNoise())
    placed = sensors.inject_glitches(
        groups, np.random.default_rng(9), sensors.Glitches(rate_per_s=0.5), sigmas=sigmas
    )
    imu = [g for g in placed if g["channel"] == "IMU_AccY"]
    assert imu
    for glitch in imu:
        assert glitch["size"] >= 25.0 * drawn["vibration_ay"] / sensors.G_STANDARD


def test_the_realistic_profile_leaves_the_wheel_forces_and_beta_as_measured() -> None:
    assert not IDEAL.enabled and TEST_TRACK.enabled
    truth = _truth()
    rng_a, rng_b = np.random.default_rng(4), np.random.default_rng(4)
    a = sensors.measure(truth, rng_a, 15.0)
    b = sensors.measure(truth, rng_b, 15.0)
    no_holes = replace(TEST_TRACK, dropouts_per_min=0.0)
    realism.apply(b, truth, rng_b, no_holes, sensors.SensorNoise(), 0.32, 15.0)
    assert not np.array_equal(a["vehicle_can"]["IMU_AccY"][1], b["vehicle_can"]["IMU_AccY"][1])
    for group, channel in (("wft", "WFT_FL_Fz"), ("optical", "Corrsys_Beta")):
        np.testing.assert_array_equal(a[group][channel][1], b[group][channel][1])


def test_dataset_hf_noise_is_the_median_per_campaign_in_reported_units() -> None:
    import pandas as pd

    from pipeline.dataset import hf_noise

    t = np.arange(0.0, 20.0, 0.01)

    def run(ay_amplitude: float) -> pd.DataFrame:
        return pd.DataFrame(
            {
                "t": t,
                "ay": 3.0 + ay_amplitude * np.sin(2 * np.pi * 15.0 * t),  # a steady turn
                "ax": 0.5 * np.sin(2 * np.pi * 0.2 * t),  # all below the cutoff
                "yaw_rate": np.radians(0.4) * np.sin(2 * np.pi * 30.0 * t),
            }
        )

    frames = {"a": run(1.0), "b": run(2.0), "c": run(4.0), "p": run(0.1)}
    manifest = pd.DataFrame({"manoeuvre_id": list(frames), "set": ["", "", "", "powered_test"]})
    noise = hf_noise(frames, manifest)
    assert set(noise) == {"campaign", "powered_test"}
    assert noise["campaign"]["n_runs"] == 3
    assert noise["campaign"]["ay"] == pytest.approx(2.0 / np.sqrt(2.0), rel=0.01)
    assert noise["campaign"]["ax"] < 0.01
    assert noise["campaign"]["yaw_rate_deg_s"] == pytest.approx(0.4 / np.sqrt(2.0), rel=0.01)
    assert noise["powered_test"]["ay"] == pytest.approx(0.1 / np.sqrt(2.0), rel=0.01)


def test_the_suv_campaign_is_driven_by_the_suv_and_mapped_by_its_steering_ratio(tmp_path):
    import pandas as pd

    from pipeline.io.channel_map import parse_channel_map
    from pipeline.sim import generate_dataset, vendor
    from pipeline.sim.campaign_cars import SUV, VEHICLES
    from pipeline.sim.catalogue import ManoeuvreSpec
    from stages.simulate import CAMPAIGNS

    vehicle, front, rear = VEHICLES[CAMPAIGNS["proving_ground_suv"]]
    assert vehicle == SUV and CAMPAIGNS["proving_ground"] == "saloon"
    cmap = parse_channel_map(yaml_of(vendor.channel_map_yaml(vehicle)))
    assert cmap.channels["delta"].scale == pytest.approx(1.0 / SUV.steering_ratio)
    specs = [ManoeuvreSpec("j_turn_000", "j_turn", False, 1.0, 5)]
    summary = generate_dataset(
        specs, tmp_path, n_workers=1, vehicle=vehicle, tyres=(front, rear),
        realism=TEST_TRACK, progress=False,
    )  # fmt: skip
    assert (summary["status"] == 0).all()
    assert summary["vibration_ay"].between(1.0, 3.8).all()
    truth = pd.read_parquet(tmp_path / "truth" / "j_turn_000.parquet")
    assert (tmp_path / "j_turn_000.mf4").exists() and len(truth) > 100


def yaml_of(text: str) -> dict:
    import yaml

    return yaml.safe_load(text)
