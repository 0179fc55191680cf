"""Tyre identification recovers the tyre that made the data, with and without force sensors."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from pipeline.identify import IdentifySettings, identify, load_vehicle
from pipeline.io.canonical import content_hash, write_dataset
from pipeline.schema import WHEEL_FORCES, DataError
from pipeline.settings import SettingsError, from_params
from pipeline.vehicle import Vehicle, dugoff_array, dugoff_saturated, dugoff_t, synthetic_frame

TRUTH = Vehicle(c_front=1.05e5, c_rear=1.45e5, mu=0.8)
CHASSIS = Vehicle()  # paper chassis, default (wrong) tyre
# the project's identify section: the settings the tests run with
PARAMS = yaml.safe_load((Path(__file__).parents[1] / "params.yaml").read_text())
SETTINGS = from_params(IdentifySettings, PARAMS["identify"], "identify")


def settings(**changes) -> IdentifySettings:
    return replace(SETTINGS, **changes)


@pytest.fixture(scope="module")
def frames() -> list[tuple[str, pd.DataFrame]]:
    amplitudes = [0.02, 0.04, 0.06, 0.08, 0.1, 0.03]
    return [
        (f"m{i}", synthetic_frame(TRUTH, seed=i, duration_s=30.0, delta_amplitude=a))
        for i, a in enumerate(amplitudes)
    ]


@pytest.mark.parametrize("method", ["forces", "imu"])
def test_recovers_the_true_tyre(frames, method: str) -> None:
    vehicle, report = identify(frames, CHASSIS, settings(method=method))
    assert report["method"] == method
    assert vehicle.c_front == pytest.approx(TRUTH.c_front, rel=0.02)
    assert vehicle.c_rear == pytest.approx(TRUTH.c_rear, rel=0.02)
    assert vehicle.mu == pytest.approx(TRUTH.mu, rel=0.02)
    # chassis untouched, saturation present in the data (otherwise mu is not identifiable)
    assert (vehicle.mass, vehicle.lf) == (CHASSIS.mass, CHASSIS.lf)
    assert report["front"]["saturated_fraction"] > 0.02
    assert report["front"]["r2"] > 0.99 and report["rear"]["r2"] > 0.99
    assert 0 < report["samples_used"] < report["samples_total"]


def test_auto_falls_back_to_imu_without_force_sensors(frames) -> None:
    bare = [(mid, f.drop(columns=list(WHEEL_FORCES))) for mid, f in frames]
    vehicle, report = identify(bare, CHASSIS, settings(method="auto"))
    assert report["method"] == "imu"
    assert vehicle.mu == pytest.approx(TRUTH.mu, rel=0.03)
    with pytest.raises(DataError, match="force transducers"):
        identify(bare, CHASSIS, settings(method="forces"))


def test_linear_only_data_do_not_pretend_to_know_mu(frames) -> None:
    """Without saturation the stiffness is still found; the fit reports no saturated samples."""
    gentle = [
        (f"g{i}", synthetic_frame(TRUTH, seed=20 + i, duration_s=20.0, delta_amplitude=0.01))
        for i in range(3)
    ]
    vehicle, report = identify(gentle, CHASSIS, settings(method="forces"))
    assert vehicle.c_front == pytest.approx(TRUTH.c_front, rel=0.03)
    assert report["front"]["saturated_fraction"] < 0.01


def test_identification_fits_the_filters_dugoff_tyre() -> None:
    """One tyre: the array form is the filters' scalar dugoff_t, bit for bit, and the
    saturated samples are those past its linear region."""
    t = np.linspace(-0.4, 0.4, 81)
    expected = np.array([dugoff_t(v, 1.1e5, 7000.0) for v in t])
    assert np.array_equal(dugoff_array(t, 1.1e5, 7000.0), expected)
    linear = np.isclose(expected, 1.1e5 * t, rtol=0, atol=0)
    assert np.array_equal(dugoff_saturated(t, 1.1e5, 7000.0), ~linear)


def test_settings_are_read_strictly() -> None:
    with pytest.raises(SettingsError, match="identify.decimate"):
        from_params(
            IdentifySettings,
            {k: v for k, v in PARAMS["identify"].items() if k != "decimate"},
            "identify",
        )
    with pytest.raises(SettingsError, match="method"):
        settings(method="guess")
    assert SETTINGS.mu_bounds == (0.2, 2.0) and isinstance(SETTINGS.decimate, int)


def write_canonical(root, frames, split=None) -> None:
    manifest = pd.DataFrame(
        {
            "manoeuvre_id": [mid for mid, _ in frames],
            "type": ["random_steer"] * len(frames),
            "esc": [None] * len(frames),
            "source_file": [f"{mid}.csv" for mid, _ in frames],
            "n_samples": [len(f) for _, f in frames],
            "duration_s": [len(f) / 100 for _, f in frames],
            "content_hash": [content_hash(f) for _, f in frames],
        }
    )
    write_dataset(root / "data" / "clean", manifest, dict(frames))
    ids = [mid for mid, _ in frames]
    split = split or {"train": ids[:-2], "val": ids[-2:-1], "test": ids[-1:]}
    (root / "data" / "split.json").write_text(json.dumps(split))


def run_stage(root, monkeypatch, vehicle) -> None:
    """The identify stage as dvc.yaml runs it, in `root`, with this `vehicle:` section."""
    from stages import identify as stage

    params = {"vehicle": vehicle, "identify": PARAMS["identify"]}
    (root / "params.yaml").write_text(yaml.safe_dump(params))
    monkeypatch.chdir(root)
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{root / 'mlflow.db'}")
    paths = ["--data", "data/clean", "--split", "data/split.json", "--out", "models/vehicle.json"]
    assert stage.main([*paths, "--params", "params.yaml"]) == 0


def test_stage_writes_models_vehicle_json(frames, tmp_path, monkeypatch) -> None:
    write_canonical(tmp_path, frames)
    vehicle = {"mass": 1970.0, "izz": 3498.0, "lf": 1.47, "lr": 1.41}
    run_stage(tmp_path, monkeypatch, vehicle)
    blob = json.loads((tmp_path / "models" / "vehicle.json").read_text())
    assert blob["identification"]["method"] == "forces"
    assert blob["train_manoeuvres"] == 4
    vehicle = load_vehicle(tmp_path / "models" / "vehicle.json")
    assert vehicle.mu == pytest.approx(TRUTH.mu, rel=0.05)


def test_the_accelerometer_roll_gain_is_identified_from_the_forces() -> None:
    """A rolled body's accelerometer reads gain x the force-based ay; the forces method finds
    the gain (and the tyre, which it does not affect), the imu method cannot and keeps 1."""
    rolled = replace(TRUTH, ay_gain=1.06)
    data = [
        (f"r{i}", synthetic_frame(rolled, seed=50 + i, duration_s=15.0, delta_amplitude=a))
        for i, a in enumerate([0.03, 0.06, 0.09])
    ]
    vehicle, report = identify(data, CHASSIS, settings(method="forces"))
    assert vehicle.ay_gain == pytest.approx(1.06, rel=2e-3)
    assert report["ay_gain"]["rms_residual"] < 0.8 * report["ay_gain"]["rms_residual_unit_gain"]
    assert vehicle.mu == pytest.approx(TRUTH.mu, rel=0.02)
    assert identify(data, CHASSIS, settings(method="forces", ay_gain=False))[0].ay_gain == 1.0
    imu_vehicle, imu_report = identify(data, CHASSIS, settings(method="imu"))
    assert imu_vehicle.ay_gain == 1.0 and imu_report["ay_gain"] is None
