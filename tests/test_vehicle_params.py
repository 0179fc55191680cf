"""Another car: the `vehicle:` section of params.yaml, the yaw-inertia approximation, the tyre
overrides of identification and the tuning bounds that follow the car's mass."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest
import yaml

from pipeline.estimators.filter_config import FilterConfig
from pipeline.identify import identify, load_vehicle
from pipeline.tuning.objective import FORCE_BOUNDS, scaled_box, search_space
from pipeline.vehicle import (
    REFERENCE_MASS,
    VEHICLE_PARAMS,
    Vehicle,
    izz_approximation,
    synthetic_frame,
    vehicle_from_params,
)
from tests.repo_params import repo_section
from tests.test_identify import run_stage, settings, write_canonical

TRUTH = Vehicle(c_front=1.05e5, c_rear=1.45e5, mu=0.8)
CHASSIS = Vehicle()
EVERY_KEY = {
    "mass": 1250.0,
    "izz": 1800.0,
    "lf": 1.1,
    "lr": 1.5,
    "cf": 8.0e4,
    "cr": 9.0e4,
    "mu": 0.95,
}


@pytest.fixture(scope="module")
def frames() -> list[tuple[str, pd.DataFrame]]:
    return [
        (f"m{i}", synthetic_frame(TRUTH, seed=i, duration_s=30.0, delta_amplitude=a))
        for i, a in enumerate([0.02, 0.05, 0.08, 0.1, 0.04, 0.03])
    ]


# ------------------------------------------------------------------ params -> vehicle


def test_every_key_builds_the_vehicle() -> None:
    assert set(EVERY_KEY) == set(VEHICLE_PARAMS)
    car = vehicle_from_params(EVERY_KEY)
    c = car.chassis
    assert (c.mass, c.izz, c.lf, c.lr) == (1250.0, 1800.0, 1.1, 1.5)
    assert not car.izz_approximated
    assert car.overrides == {"c_front": 8.0e4, "c_rear": 9.0e4, "mu": 0.95}
    # the paper's section (as in params.yaml) gives the default chassis and no overrides
    paper = vehicle_from_params(
        {"mass": 1970.0, "izz": 3498.0, "lf": 1.47, "lr": 1.41, "cf": None, "mu": None}
    )
    assert paper.chassis == Vehicle() and paper.overrides == {}


def test_params_yaml_vehicle_section_is_valid() -> None:
    params = yaml.safe_load((Path(__file__).parents[1] / "params.yaml").read_text())
    car = vehicle_from_params(params["vehicle"])
    assert car.chassis.mass == REFERENCE_MASS == Vehicle().mass


@pytest.mark.parametrize("key", ["track_f", "massa", "steering_ratio"])
def test_unknown_key_is_rejected_by_name(key: str) -> None:
    with pytest.raises(ValueError, match=f"unknown key '{key}'"):
        vehicle_from_params({**EVERY_KEY, key: 1.0})


def test_steering_ratio_points_to_the_channel_map() -> None:
    with pytest.raises(ValueError, match="channel map"):
        vehicle_from_params({**EVERY_KEY, "steering_ratio": 15.0})


@pytest.mark.parametrize("key", ["mass", "lf", "lr"])
def test_required_keys(key: str) -> None:
    with pytest.raises(ValueError, match=f"'{key}'.*must be set"):
        vehicle_from_params({k: v for k, v in EVERY_KEY.items() if k != key})
    with pytest.raises(ValueError, match=f"'{key}'.*must be set"):
        vehicle_from_params({**EVERY_KEY, key: None})


@pytest.mark.parametrize("value", [0.0, -3.0, float("nan"), "heavy"])
def test_bad_values_are_rejected_by_name(value) -> None:
    with pytest.raises(ValueError, match="'cf'"):
        vehicle_from_params({**EVERY_KEY, "cf": value})


def test_json_vehicle_rejects_unknown_fields() -> None:
    assert Vehicle.from_dict(TRUTH.to_dict()) == TRUTH
    with pytest.raises(ValueError, match="unknown field 'track_f'"):
        Vehicle.from_dict({**TRUTH.to_dict(), "track_f": 1.5})


# ------------------------------------------------------------------ yaw inertia


def test_izz_null_or_absent_takes_the_approximation() -> None:
    assert izz_approximation(1970.0, 1.47, 1.41) == pytest.approx(1970.0 * 1.47 * 1.41)
    assert izz_approximation(1000.0, 1.2, 1.3, dynamic_index=0.9) == pytest.approx(1404.0)
    # the paper's BMW: 3498 stated against 4083 approximated (dynamic index 0.86)
    assert 3498.0 / izz_approximation(1970.0, 1.47, 1.41) == pytest.approx(0.857, abs=1e-3)
    for section in ({**EVERY_KEY, "izz": None}, {k: v for k, v in EVERY_KEY.items() if k != "izz"}):
        car = vehicle_from_params(section)
        assert car.izz_approximated
        assert car.chassis.izz == pytest.approx(1250.0 * 1.1 * 1.5)


def test_stage_logs_and_records_the_approximated_izz(frames, tmp_path, monkeypatch, capsys):
    write_canonical(tmp_path, frames)
    run_stage(tmp_path, monkeypatch, {"mass": 1970.0, "izz": None, "lf": 1.47, "lr": 1.41})
    assert "vehicle.izz is null" in capsys.readouterr().err
    blob = json.loads((tmp_path / "models" / "vehicle.json").read_text())
    assert blob["vehicle"]["izz"] == pytest.approx(1970.0 * 1.47 * 1.41)
    assert blob["izz_source"].startswith("approximation")


# ------------------------------------------------------------------ tyre overrides


def test_overrides_replace_the_identified_values(frames) -> None:
    forces = settings(method="forces")
    free, free_report = identify(frames, CHASSIS, forces)
    given = {"c_front": 9.0e4, "c_rear": 1.3e5, "mu": 1.1}
    used, report = identify(frames, CHASSIS, forces, overrides=given)
    assert (used.c_front, used.c_rear, used.mu) == (9.0e4, 1.3e5, 1.1)
    assert (used.mass, used.izz, used.lf, used.lr) == (CHASSIS.mass, CHASSIS.izz, 1.47, 1.41)
    # identification still ran: its values and fit statistics are reported as without overrides
    o = report["overrides"]
    assert o["given"] == given and o["refitted"] == []
    assert o["identified"] == {"c_front": free.c_front, "c_rear": free.c_rear, "mu": free.mu}
    assert o["identified"]["mu"] == pytest.approx(TRUTH.mu, rel=0.02)
    assert o["used"] == given and o["std"] == {}
    assert report["front"] == free_report["front"] and report["std"] == free_report["std"]
    # the given (wrong) tyre fits the data worse than the identified one
    assert o["front"]["rmse_n"] > report["front"]["rmse_n"]
    assert "overrides" not in free_report


def test_a_given_friction_refits_the_cornering_stiffnesses(frames) -> None:
    used, report = identify(frames, CHASSIS, settings(method="forces"), overrides={"mu": TRUTH.mu})
    assert used.mu == TRUTH.mu
    assert report["overrides"]["refitted"] == ["c_front", "c_rear"]
    assert set(report["overrides"]["std"]) == {"c_front", "c_rear"}
    assert used.c_front == pytest.approx(TRUTH.c_front, rel=0.02)
    assert used.c_rear == pytest.approx(TRUTH.c_rear, rel=0.02)


def test_stage_honours_the_overrides(frames, tmp_path, monkeypatch) -> None:
    write_canonical(tmp_path, frames)
    vehicle = {"mass": 1970.0, "izz": 3498.0, "lf": 1.47, "lr": 1.41}
    run_stage(tmp_path, monkeypatch, {**vehicle, "cf": 1.0e5, "cr": 1.5e5, "mu": 0.9})
    loaded = load_vehicle(tmp_path / "models" / "vehicle.json")
    assert (loaded.c_front, loaded.c_rear, loaded.mu) == (1.0e5, 1.5e5, 0.9)
    blob = json.loads((tmp_path / "models" / "vehicle.json").read_text())
    assert blob["izz_source"] == "params"
    identified = blob["identification"]["overrides"]["identified"]
    assert identified["mu"] == pytest.approx(TRUTH.mu, rel=0.05)
    assert identified["c_front"] == pytest.approx(TRUTH.c_front, rel=0.05)


# ------------------------------------------------------------------ tuning bounds


def test_bounds_for_the_paper_car_are_unchanged() -> None:
    today = {
        "sigma_vy": (1e-7, 0.1),
        "sigma_r": (1e-6, 0.1),
        "tr": (50.0, 5000.0),
        "tr_low_ratio": (0.05, 1.0),
        "r_max": (1.0, 1000.0),
        "slope": (20.0, 5000.0),
    }
    box = repo_section("tune")["box"]
    assert scaled_box(box, 1970.0) == today
    config = FilterConfig("ukf_tyre", vehicle=TRUTH, sigma_fy_front=80.0, sigma_fy_rear=120.0)
    assert search_space(config, box) == {**today, "r_max": (1.0, 0.95 * 80.0)}
    with pytest.raises(ValueError, match="tune.box.*slope"):
        scaled_box({k: v for k, v in box.items() if k != "slope"}, 1970.0)


def test_force_bounds_follow_the_mass() -> None:
    box = repo_section("tune")["box"]
    light = scaled_box(box, 1000.0)
    for k, (lo, hi) in box.items():
        ratio = 1000.0 / 1970.0 if k in FORCE_BOUNDS else 1.0
        assert light[k] == pytest.approx((lo * ratio, hi * ratio), rel=1e-12)
    assert light["tr"] == pytest.approx((25.0, 2500.0), rel=0.02)  # roughly halved
    assert light["slope"][1] == pytest.approx(2500.0, rel=0.02)
    car = Vehicle(mass=1000.0, izz=1400.0, lf=1.1, lr=1.3)
    config = FilterConfig("ekf_tyre", vehicle=car, sigma_fy_front=5000.0, sigma_fy_rear=5000.0)
    space = search_space(config, box)
    assert space["tr"] == light["tr"] and space["slope"] == light["slope"]
    assert space["r_max"] == light["r_max"]  # the noise cap (4750 N) is above the scaled box
    # bounds given in params.yaml tune.bounds are absolute newtons, not scaled
    assert search_space(config, box, {"tr": [50.0, 5000.0]})["tr"] == (50.0, 5000.0)
    with pytest.raises(ValueError, match="mass"):
        scaled_box(box, 0.0)
