"""The proving-ground dataset: catalogue, determinism, MDF4 logs, channel map, ingest."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from pipeline.io.channel_map import load_channel_map
from pipeline.io.logs import read_log
from pipeline.schema import MANOEUVRE_TYPES, WHEEL_FORCES
from pipeline.sim import build_catalogue, channel_map_yaml, generate_dataset, type_counts
from pipeline.sim.catalogue import CATALOGUE_FILE, TRUTH_DIR

ROOT = Path(__file__).resolve().parents[1]
CHANNEL_MAP = ROOT / "config" / "channel_maps" / "proving_ground.yaml"
SMALL_MIX = {"j_turn": 2, "braking_in_turn": 1, "lane_change": 1}


def default_params() -> dict:
    with (ROOT / "params.yaml").open() as handle:
        params = yaml.safe_load(handle)
    return params


def test_default_catalogue_has_the_type_mix_esc_split_and_mu_range() -> None:
    params = default_params()
    sim = params["simulate"]
    specs = build_catalogue(
        sim["n_manoeuvres"], sim["type_mix"], sim["esc_on_fraction"],
        sim["mu_mean"], sim["mu_spread"], params["seed"],
    )  # fmt: skip
    assert len(specs) == sim["n_manoeuvres"] == 216
    counts = pd.Series([s.type for s in specs]).value_counts().to_dict()
    assert counts == sim["type_mix"]
    for kind, n in counts.items():
        n_on = sum(s.esc for s in specs if s.type == kind)
        assert abs(n_on - sim["esc_on_fraction"] * n) <= 0.5
    mu = np.array([s.mu for s in specs])
    assert mu.min() >= sim["mu_mean"] - sim["mu_spread"]
    assert mu.max() <= sim["mu_mean"] + sim["mu_spread"]
    assert len({s.manoeuvre_id for s in specs}) == len(specs)
    assert {s.manoeuvre_id for s in specs if s.type == "j_turn"} >= {"j_turn_000", "j_turn_045"}


def test_catalogue_is_deterministic_from_the_seed() -> None:
    a = build_catalogue(216, default_params()["simulate"]["type_mix"], 0.5, 1.0, 0.05, 7)
    b = build_catalogue(216, default_params()["simulate"]["type_mix"], 0.5, 1.0, 0.05, 7)
    c = build_catalogue(216, default_params()["simulate"]["type_mix"], 0.5, 1.0, 0.05, 8)
    assert a == b
    assert a != c


def test_type_counts_scale_to_the_requested_size() -> None:
    mix = default_params()["simulate"]["type_mix"]
    counts = type_counts(24, mix)
    assert sum(counts.values()) == 24
    assert set(counts) <= set(MANOEUVRE_TYPES)
    assert counts["j_turn"] >= counts["track_lap"]
    with pytest.raises(ValueError, match="unknown manoeuvre types"):
        type_counts(10, {"drift": 3})


def test_committed_channel_map_is_the_generated_one() -> None:
    assert CHANNEL_MAP.read_text() == channel_map_yaml()
    cmap = load_channel_map(CHANNEL_MAP)
    assert cmap.channels["yaw_rate"].sign == -1.0
    assert cmap.channels["delta"].scale == pytest.approx(1.0 / 15.0)
    assert set(WHEEL_FORCES) <= set(cmap.channels)


@pytest.fixture(scope="module")
def small_dataset(tmp_path_factory) -> tuple[Path, list, pd.DataFrame]:
    out = tmp_path_factory.mktemp("proving_ground")
    specs = build_catalogue(4, SMALL_MIX, 0.5, 1.0, 0.05, 11)
    summary = generate_dataset(specs, out, n_workers=2, progress=False)
    return out, specs, summary


def test_dataset_files_and_catalogue(small_dataset) -> None:
    out, specs, summary = small_dataset
    catalogue = pd.read_csv(out / CATALOGUE_FILE, dtype=str)
    assert list(catalogue.columns) == ["file", "manoeuvre_id", "type", "esc", "set"]
    assert list(catalogue["manoeuvre_id"]) == [s.manoeuvre_id for s in specs]
    assert set(catalogue["esc"]) <= {"true", "false"}
    for spec in specs:
        assert (out / spec.file).is_file()
        truth = pd.read_parquet(out / TRUTH_DIR / f"{spec.manoeuvre_id}.parquet")
        assert list(truth.columns[:8]) == ["t", "vx", "vy", "ax", "ay", "yaw_rate", "delta", "beta"]
        np.testing.assert_allclose(np.diff(truth["t"]), 0.01, atol=1e-9)
        # a braking_in_turn may end slow; everything else stays above the clean threshold
        slow = np.mean(truth["vx"] < 2.5)
        assert slow < (0.05 if spec.type == "braking_in_turn" else 1e-9)
    assert (summary["duration_s"] > 5.0).all()


def test_generation_is_deterministic_and_independent_of_workers(small_dataset, tmp_path) -> None:
    out, specs, _ = small_dataset
    generate_dataset(specs[:2], tmp_path, n_workers=1, progress=False)
    for spec in specs[:2]:
        a = pd.read_parquet(out / TRUTH_DIR / f"{spec.manoeuvre_id}.parquet")
        b = pd.read_parquet(tmp_path / TRUTH_DIR / f"{spec.manoeuvre_id}.parquet")
        pd.testing.assert_frame_equal(a, b)
        from asammdf import MDF

        with MDF(out / spec.file) as ma, MDF(tmp_path / spec.file) as mb:
            for name in ("IMU_AccY", "WFT_FL_Fy", "Corrsys_Beta"):
                np.testing.assert_array_equal(ma.get(name).samples, mb.get(name).samples)
                np.testing.assert_array_equal(ma.get(name).timestamps, mb.get(name).timestamps)


def test_mdf4_round_trip_of_channel_names_units_and_rates(small_dataset) -> None:
    from asammdf import MDF

    out, specs, _ = small_dataset
    cmap = yaml.safe_load(CHANNEL_MAP.read_text())["channels"]
    with MDF(out / specs[0].file) as mdf:
        for column, entry in cmap.items():
            sig = mdf.get(entry["channel"])
            assert sig.unit == entry["unit"], column
            steps = np.diff(sig.timestamps)
            assert np.all(steps > 0)
            rate = 1.0 / np.median(steps)
            expected = 200.0 if entry["channel"].startswith("WFT_") else 100.0
            assert rate == pytest.approx(expected, rel=0.01), column
            # timestamps jitter around the nominal grid
            assert steps.std() > 0.0


def test_ingest_reads_the_logs_back_to_the_truth(small_dataset) -> None:
    out, specs, _ = small_dataset
    cmap = load_channel_map(CHANNEL_MAP)
    for spec in specs:
        frame = read_log(out / spec.file, cmap)
        truth = pd.read_parquet(out / TRUTH_DIR / f"{spec.manoeuvre_id}.parquet")
        # ingest starts the time at the latest first sample; align on the truth's clock
        log_t0 = max(
            float(np.min(t))
            for t in _first_timestamps(out / spec.file, [e.channel for e in cmap.channels.values()])
        )
        t = frame["t"].to_numpy() + log_t0
        for column, tol in (
            ("vx", 0.05), ("yaw_rate", 0.02), ("delta", 0.002), ("beta", 0.006),
            ("fy_fl", 80.0), ("fz_rr", 120.0),
        ):  # fmt: skip
            err = frame[column].to_numpy() - np.interp(t, truth["t"], truth[column])
            assert np.sqrt(np.mean(err**2)) < tol, (spec.manoeuvre_id, column)
        # the IMU ay differs from the truth by the roll gravity leakage (plus noise and bias)
        leak = np.interp(t, truth["t"], truth["ay_imu"])
        assert np.sqrt(np.mean((frame["ay"].to_numpy() - leak) ** 2)) < 0.4


def _first_timestamps(path: Path, names: list[str]) -> list[np.ndarray]:
    from asammdf import MDF

    with MDF(path) as mdf:
        return [mdf.get(n).timestamps[:1] for n in names]


def test_the_powered_test_campaign_is_independent_and_held_out() -> None:
    from pipeline.schema import POWERED_TEST
    from pipeline.settings import from_params
    from pipeline.sim import SimulateSettings
    from pipeline.split import SplitConfig, split_manoeuvres

    values = {
        "n_manoeuvres": 40,
        "type_mix": {"lane_change": 20, "j_turn": 20},
        "esc_on_fraction": 0.5,
        "mu_mean": 1.0,
        "mu_spread": 0.05,
        "step_s": 0.0025,
        "n_workers": 1,
        "powered_test_manoeuvres": 0,
        "sensors": "ideal",
    }
    plain = from_params(SimulateSettings, values, "simulate").catalogue(5)
    values["powered_test_manoeuvres"] = 12
    both = from_params(SimulateSettings, values, "simulate").catalogue(5)
    # the campaign itself does not change; the powered one has its own draws
    assert both[: len(plain)] == plain
    powered = both[len(plain) :]
    assert len(powered) == 12 and all(s.set == POWERED_TEST for s in powered)
    assert all(s.manoeuvre_id.startswith("pt_") for s in powered)
    assert {s.type for s in powered} == {"lane_change", "j_turn"}
    assert not {s.seed for s in powered} & {s.seed for s in plain}

    def manifest(specs):
        return pd.DataFrame(
            {
                "manoeuvre_id": [s.manoeuvre_id for s in specs],
                "type": [s.type for s in specs],
                "esc": [s.esc for s in specs],
                "set": [s.set for s in specs],
            }
        )

    cfg = SplitConfig(0.7, 0.15, 0.15)
    split = split_manoeuvres(manifest(both), cfg, seed=3)
    assert split[POWERED_TEST] == sorted(s.manoeuvre_id for s in powered)
    # train / val / test are what the campaign without the powered set gives
    assert {k: split[k] for k in ("train", "val", "test")} == split_manoeuvres(
        manifest(plain), cfg, seed=3
    )
