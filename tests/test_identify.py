"""Tyre identification recovers the tyre that made the data, with and without force sensors."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
import yaml

from pipeline.identify import IdentifySettings, dugoff_vec, identify
from pipeline.io.canonical import content_hash, write_dataset
from pipeline.schema import WHEEL_FORCES, DataError
from pipeline.vehicle import Vehicle, dugoff_t, synthetic_frame

TRUTH = Vehicle(c_front=1.05e5, c_rear=1.45e5, mu=0.8)
CHASSIS = Vehicle()  # paper chassis, default (wrong) tyre


@pytest.fixture(scope="module")
def frames() -> list[tuple[str, pd.DataFrame]]:
    amplitudes = [0.02, 0.04, 0.06, 0.08, 0.1, 0.03]
    return [
        (f"m{i}", synthetic_frame(TRUTH, seed=i, duration_s=30.0, delta_amplitude=a))
        for i, a in enumerate(amplitudes)
    ]


@pytest.mark.parametrize("method", ["forces", "imu"])
def test_recovers_the_true_tyre(frames, method: str) -> None:
    vehicle, report = identify(frames, CHASSIS, IdentifySettings(method=method))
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
    vehicle, report = identify(bare, CHASSIS)
    assert report["method"] == "imu"
    assert vehicle.mu == pytest.approx(TRUTH.mu, rel=0.03)
    with pytest.raises(DataError, match="force transducers"):
        identify(bare, CHASSIS, IdentifySettings(method="forces"))


def test_linear_only_data_do_not_pretend_to_know_mu(frames) -> None:
    """Without saturation the stiffness is still found; the fit reports no saturated samples."""
    gentle = [
        (f"g{i}", synthetic_frame(TRUTH, seed=20 + i, duration_s=20.0, delta_amplitude=0.01))
        for i in range(3)
    ]
    vehicle, report = identify(gentle, CHASSIS, IdentifySettings(method="forces"))
    assert vehicle.c_front == pytest.approx(TRUTH.c_front, rel=0.03)
    assert report["front"]["saturated_fraction"] < 0.01


def test_vectorised_dugoff_equals_the_model() -> None:
    t = np.linspace(-0.4, 0.4, 81)
    expected = [dugoff_t(v, 1.1e5, 7000.0) for v in t]
    np.testing.assert_allclose(dugoff_vec(t, 1.1e5, 7000.0), expected, rtol=1e-14)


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


def test_stage_writes_models_vehicle_json(frames, tmp_path, monkeypatch) -> None:
    from stages import identify as stage

    write_canonical(tmp_path, frames)
    params = {"vehicle": {"mass": 1970.0, "izz": 3498.0, "lf": 1.47, "lr": 1.41}}
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path / 'mlflow.db'}")
    assert stage.main(["--params", "params.yaml"]) == 0
    blob = json.loads((tmp_path / "models" / "vehicle.json").read_text())
    assert blob["identification"]["method"] == "forces"
    assert blob["train_manoeuvres"] == 4
    vehicle = stage.load_vehicle(tmp_path / "models" / "vehicle.json")
    assert vehicle.mu == pytest.approx(TRUTH.mu, rel=0.05)
