"""A user's own campaign from the simulator (pipeline.sim.campaign), read back by the project's
own readers: catalogue, channel map and logs in CSV, MAT and Parquet at the logger's rate."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from scipy.io import loadmat

from pipeline.ingest import read_catalogue
from pipeline.io.channel_map import load_channel_map
from pipeline.io.logs import read_log
from pipeline.schema import REQUIRED, WHEEL_FORCES, has_tyre_forces
from pipeline.sim.campaign import main, parse_types, write_campaign
from pipeline.sim.campaign_cars import HATCHBACK, HATCHBACK_TYRE
from pipeline.sim.vehicle import DEFAULT_VEHICLE, understeer_gradient

SHORT = 6.0  # s: logs cropped to this, so the tests stay small


def _truth(files, manoeuvre_id: str) -> pd.DataFrame:
    return pd.read_parquet(files.truth_dir / f"{manoeuvre_id}.parquet")


def _check_against_truth(frame: pd.DataFrame, truth: pd.DataFrame) -> None:
    """The logged signals are the truth plus the sensor models' noise and bias."""
    t = frame["t"].to_numpy()

    def err(column: str, truth_column: str | None = None) -> np.ndarray:
        reference = np.interp(t, truth["t"], truth[truth_column or column])
        return frame[column].to_numpy() - reference

    beta = np.degrees(err("beta"))
    # optical sensor: 0.1 deg white noise and a 0.05 deg (1 sigma) bias per run
    assert abs(beta.mean()) < 0.3
    assert 0.03 < beta.std() < 0.15
    assert np.abs(err("vx")).max() < 0.1  # m/s, 0.05 km/h noise
    assert np.median(np.abs(err("ay", "ay_imu"))) < 0.5  # bias, misalignment, glitches
    assert np.degrees(np.median(np.abs(err("yaw_rate")))) < 1.0
    assert np.degrees(np.median(np.abs(err("delta")))) < 0.05


@pytest.fixture(scope="module")
def csv_campaign(tmp_path_factory):
    out = tmp_path_factory.mktemp("campaign_csv")
    files = write_campaign(
        out, types={"j_turn": 3}, seed=5, fmt="csv", rate_hz=100.0, forces=False,
        esc_column="empty", max_duration_s=SHORT, truth=True,
    )  # fmt: skip
    return files


def test_csv_campaign_at_100hz_is_read_back_to_the_truth(csv_campaign) -> None:
    files = csv_campaign
    assert files.n_logs == 3
    assert [p.name for p in files.logs] == ["run_001.csv", "run_002.csv", "run_003.csv"]
    assert files.duration_s == pytest.approx(3 * SHORT, abs=0.05)

    catalogue = read_catalogue(files.catalogue)
    assert list(catalogue["file"]) == [p.name for p in files.logs]
    assert set(catalogue["type"]) == {"j_turn"}
    assert catalogue["esc"].isna().all()  # the column is there, its cells are empty
    assert "esc" in pd.read_csv(files.catalogue).columns

    cmap = load_channel_map(files.channel_map)
    assert not set(WHEEL_FORCES) & set(cmap.channels)  # no transducers: none mapped
    assert cmap.time.channel == "Time"
    assert cmap.channels["vx"].unit == "km/h"

    raw = pd.read_csv(files.logs[0])
    assert raw.columns[0] == "Time"
    assert not any(c.startswith(("Fx", "Fy", "Fz")) for c in raw.columns)
    np.testing.assert_allclose(np.diff(raw["Time"]), 0.01, atol=1e-9)

    for path, manoeuvre_id in zip(files.logs, catalogue["manoeuvre_id"], strict=True):
        frame = read_log(path, cmap)
        assert list(frame.columns) == [*REQUIRED, "beta"]
        np.testing.assert_allclose(np.diff(frame["t"]), 0.01, atol=1e-9)
        assert frame["t"].iloc[0] == 0.0
        truth = _truth(files, manoeuvre_id)
        assert frame["t"].iloc[-1] == pytest.approx(truth["t"].iloc[-1], abs=0.011)
        _check_against_truth(frame, truth)


def test_mat_campaign_at_50hz_is_resampled_to_100hz(tmp_path) -> None:
    files = write_campaign(
        tmp_path, types={"lane_change": 3}, seed=8, fmt="mat", rate_hz=50.0, forces=False,
        esc_column="empty", max_duration_s=SHORT, truth=True,
    )  # fmt: skip
    assert all(p.suffix == ".mat" for p in files.logs)
    content = loadmat(files.logs[0], squeeze_me=True)
    variables = {k: v for k, v in content.items() if not k.startswith("__")}
    assert {"Time", "Speed", "AccX", "AccY", "YawRate", "RoadWheelAngle", "BetaOptical"} <= set(
        variables
    )
    assert len({v.size for v in variables.values()}) == 1  # one time vector for all channels
    np.testing.assert_allclose(np.diff(variables["Time"]), 0.02, atol=1e-9)

    cmap = load_channel_map(files.channel_map)
    catalogue = read_catalogue(files.catalogue)
    for path, manoeuvre_id in zip(files.logs, catalogue["manoeuvre_id"], strict=True):
        frame = read_log(path, cmap)
        np.testing.assert_allclose(np.diff(frame["t"]), 0.01, atol=1e-9)
        assert len(frame) == pytest.approx(100 * SHORT, abs=2)
        _check_against_truth(frame, _truth(files, manoeuvre_id))


@pytest.mark.parametrize("layout", ["nested", "nested_v73"])
def test_nested_mat_logs_with_dropouts_lose_only_the_holes(tmp_path, layout) -> None:
    """A test bench's MAT files (the channels in their devices' structs, v5 and v7.3) with
    logger dropouts: the campaign's own channel map reads them by bare names, and cleaning
    loses the samples inside the holes and nothing else (counted)."""
    import json

    import h5py

    from pipeline.clean import CleanConfig, clean_manoeuvre

    files = write_campaign(
        tmp_path, types={"j_turn": 2, "lane_change": 1}, seed=9, fmt="mat", rate_hz=100.0,
        forces=True, esc_column="empty", max_duration_s=SHORT, truth=True, dropouts=3,
        mat_layout=layout,
    )  # fmt: skip
    if layout == "nested":
        top = set(loadmat(files.logs[0], squeeze_me=True, struct_as_record=False))
    else:
        assert h5py.is_hdf5(files.logs[0])
        with h5py.File(files.logs[0]) as handle:
            top = set(handle)
    assert {"logger", "INS", "vehicleCAN", "optical", "WFT"} <= top
    cmap = load_channel_map(files.channel_map)
    cfg = CleanConfig()
    n_split = 0
    for path, row in zip(files.logs, files.summary.to_dict("records"), strict=True):
        assert len(json.loads(row["dropouts"])) == 3 and row["n_rows_dropped"] > 0
        frame = read_log(path, cmap, max_gap_s=cfg.max_gap_s)
        blank = sum(gap["n_samples"] for gap in frame.attrs["time_gaps"])
        segments, report = clean_manoeuvre(frame, cfg)
        slow = report.removed.get("vx", {}).get("below_vx_min", 0)
        short = report.removed.get("all", {}).get("segment_shorter_than_min_samples", 0)
        # every sample outside a hole (above vx_min, in a stretch of at least min_samples
        # between holes) is in a segment
        kept = len(frame) - blank - slow - short
        assert report.n_out == sum(map(len, segments)) == kept, report
        assert 1 <= len(segments) <= 1 + len(frame.attrs["time_gaps"])
        n_split += len(segments) > 1
    assert n_split >= 1  # some holes were too long to bridge, some (< 50 ms) were bridged


def test_a_share_of_the_logs_carries_wheel_forces(tmp_path) -> None:
    files = write_campaign(
        tmp_path, types={"j_turn": 4}, seed=2, fmt="parquet", forces=0.5, esc_column="values",
        max_duration_s=SHORT, truth=True,
    )  # fmt: skip
    cmap = load_channel_map(files.channel_map)
    assert set(WHEEL_FORCES) <= set(cmap.channels)
    assert cmap.channels["fy_fl"].channel == "FyFL"
    assert cmap.channels["fy_fl"].unit == "N"
    catalogue = read_catalogue(files.catalogue)
    assert set(catalogue["esc"]) <= {True, False}
    carried = []
    for path, manoeuvre_id in zip(files.logs, catalogue["manoeuvre_id"], strict=True):
        raw = pd.read_parquet(path)
        frame = read_log(path, cmap)
        carried.append(has_tyre_forces(frame))
        assert ("FyFL" in raw.columns) == carried[-1]
        if carried[-1]:
            truth = _truth(files, manoeuvre_id)
            fy = frame["fy_fl"] - np.interp(frame["t"], truth["t"], truth["fy_fl"])
            assert np.median(np.abs(fy)) < 60.0  # N: 20 N noise, 15 N bias
    assert sum(carried) == 2
    assert list(files.summary["forces"]) == carried


def test_same_seed_gives_identical_files(tmp_path) -> None:
    kwargs = dict(types={"j_turn": 2, "lane_change": 1}, fmt="mixed", forces=0.5,
                  max_duration_s=4.0)  # fmt: skip
    a = write_campaign(tmp_path / "a", seed=3, **kwargs)
    b = write_campaign(tmp_path / "b", seed=3, n_workers=2, **kwargs)
    c = write_campaign(tmp_path / "c", seed=4, **kwargs)
    assert sorted(p.suffix for p in a.logs) == [".csv", ".mat", ".parquet"]
    names = sorted(p.name for p in a.out_dir.iterdir())
    assert names == sorted(p.name for p in b.out_dir.iterdir())
    for name in names:
        assert (a.out_dir / name).read_bytes() == (b.out_dir / name).read_bytes(), name
    assert a.logs[0].name == c.logs[0].name == "run_001.csv"
    assert a.logs[0].read_bytes() != c.logs[0].read_bytes()


def test_esc_column_missing_and_the_cli(tmp_path, capsys) -> None:
    out = tmp_path / "cli"
    rc = main(
        ["--out", str(out), "--n", "2", "--types", "j_turn=1,braking_in_turn=1",
         "--format", "csv", "--rate-hz", "50", "--no-forces", "--esc", "missing",
         "--max-duration", "4", "--seed", "7", "--workers", "1"]
    )  # fmt: skip
    assert rc == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert line.startswith("wrote 2 logs (")
    assert "min of driving" in line and "catalogue.csv" in line and "channel_map.yaml" in line
    catalogue = pd.read_csv(out / "catalogue.csv")
    assert list(catalogue.columns) == ["file", "manoeuvre_id", "type"]
    assert sorted(catalogue["type"]) == ["braking_in_turn", "j_turn"]
    assert sorted(p.name for p in out.glob("run_*")) == ["run_001.csv", "run_002.csv"]
    assert not (out / "truth").exists()


def test_parse_types_and_the_car() -> None:
    assert parse_types("j_turn=10, lane_change=10") == {"j_turn": 10, "lane_change": 10}
    with pytest.raises(Exception, match="unknown type"):
        parse_types("drift=3")
    with pytest.raises(Exception, match="integer"):
        parse_types("j_turn=x")
    # another car than the proving ground's: lighter, front-heavy, more understeer
    assert HATCHBACK.mass < 0.7 * DEFAULT_VEHICLE.mass
    assert HATCHBACK.lf < HATCHBACK.lr
    assert HATCHBACK_TYRE.fz0 <= HATCHBACK.mass * HATCHBACK.g / 4
    k_us = understeer_gradient(HATCHBACK, HATCHBACK_TYRE, HATCHBACK_TYRE)
    assert k_us > understeer_gradient(DEFAULT_VEHICLE)


def test_an_mdf4_log_is_the_same_bytes_whenever_it_is_written(tmp_path) -> None:
    """The header's start and the file history hold a fixed time, not the clock's: the same
    simulation writes the same files (and data/raw keeps its hash in dvc.lock)."""
    import time

    from asammdf import MDF

    from pipeline.sim.vendor import MDF_START_TIME, write_mdf4

    t = np.arange(200) / 100.0
    groups = {"IMU": {"IMU_AccX": (t, np.sin(t), "m/s^2")}}
    write_mdf4(tmp_path / "a.mf4", groups)
    time.sleep(1.1)  # past the second: a clock time would differ
    write_mdf4(tmp_path / "b.mf4", groups)
    assert (tmp_path / "a.mf4").read_bytes() == (tmp_path / "b.mf4").read_bytes()
    mdf = MDF(tmp_path / "a.mf4")
    try:
        assert mdf.header.start_time == MDF_START_TIME and len(mdf.file_history) == 1
        np.testing.assert_array_equal(mdf.get("IMU_AccX").samples, np.sin(t))
    finally:
        mdf.close()
