"""Bad input: a clear error naming file, channel and problem, or a counted warning."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from pipeline.ingest import IngestReport, list_logs, match_catalogue, read_catalogue
from pipeline.io.channel_map import load_channel_map, parse_channel_map
from pipeline.io.logs import read_log
from pipeline.schema import DataError
from tests import logfactory

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def channel_map(tmp_path):
    return load_channel_map(logfactory.write_channel_map(tmp_path / "map.yaml"))


def test_missing_required_channel(tmp_path, channel_map):
    vendor = logfactory.to_vendor(logfactory.canonical_manoeuvre(n=200)).drop(columns=["IMU_AccY"])
    path = tmp_path / "run.parquet"
    vendor.to_parquet(path)
    with pytest.raises(DataError) as err:
        read_log(path, channel_map)
    assert err.value.channel == "IMU_AccY" and "run.parquet" in str(err.value)
    assert "required" in str(err.value)


def test_missing_optional_channel_is_fine(tmp_path, channel_map):
    vendor = logfactory.to_vendor(logfactory.canonical_manoeuvre(n=200)).drop(columns=["WFT_FL_Fy"])
    path = tmp_path / "run.parquet"
    vendor.to_parquet(path)
    assert "fy_fl" not in read_log(path, channel_map).columns


def test_unknown_unit_in_channel_map(tmp_path):
    raw = logfactory.channel_map_dict()
    raw["channels"]["vx"]["unit"] = "furlong/fortnight"
    with pytest.raises(DataError) as err:
        parse_channel_map(raw, "map.yaml")
    assert err.value.channel == "vx" and "unknown unit" in str(err.value)


def test_unit_of_wrong_dimension(tmp_path):
    raw = logfactory.channel_map_dict()
    raw["channels"]["yaw_rate"]["unit"] = "deg"
    with pytest.raises(DataError, match="not a rate unit"):
        parse_channel_map(raw, "map.yaml")


def test_channel_map_missing_required_column():
    raw = logfactory.channel_map_dict()
    del raw["channels"]["delta"]
    with pytest.raises(DataError, match="delta"):
        parse_channel_map(raw, "map.yaml")


def test_mdf4_unit_disagrees_with_channel_map(tmp_path):
    vendor = logfactory.to_vendor(logfactory.canonical_manoeuvre(n=200))
    path = logfactory.write_mdf4(vendor, tmp_path / "run.mf4")
    raw = logfactory.channel_map_dict()
    raw["channels"]["vx"]["unit"] = "m/s"
    with pytest.raises(DataError) as err:
        read_log(path, parse_channel_map(raw, "map.yaml"))
    assert err.value.channel == "VehSpd" and "km/h" in str(err.value)


@pytest.mark.parametrize(
    "problem,expected", [("duplicate", "duplicated timestamp"), ("backwards", "not monotonic")]
)
def test_bad_timestamps(tmp_path, channel_map, problem, expected):
    vendor = logfactory.to_vendor(logfactory.canonical_manoeuvre(n=200))
    t = vendor["Time"].to_numpy().copy()
    if problem == "duplicate":
        t[50] = t[49]
    else:
        t[50], t[51] = t[51], t[50]
    vendor["Time"] = t
    path = tmp_path / "run.csv"
    vendor.to_csv(path, index=False)
    with pytest.raises(DataError, match=expected) as err:
        read_log(path, channel_map)
    assert "run.csv" in str(err.value)


def test_nan_burst_is_kept_as_nan_for_cleaning(tmp_path, channel_map):
    vendor = logfactory.to_vendor(logfactory.canonical_manoeuvre(n=300))
    vendor.loc[100:119, "IMU_AccY"] = np.nan
    path = tmp_path / "run.parquet"
    vendor.to_parquet(path)
    frame = read_log(path, channel_map)
    # not interpolated away at ingest: the clean stage decides and counts
    assert frame["ay"].isna().sum() >= 20


@pytest.mark.parametrize(
    "suffix,fmt", [(".parquet", "parquet"), (".mf4", "mf4"), (".mat", "mat5"), (".csv", "csv")]
)
def test_truncated_file(tmp_path, channel_map, suffix, fmt):
    path = logfactory.write_log(
        logfactory.canonical_manoeuvre(n=400), tmp_path / f"run{suffix}", fmt
    )
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 3] if fmt != "csv" else b"Time,VehSpd\n0.0,")
    with pytest.raises(DataError) as err:
        read_log(path, channel_map)
    assert "run" + suffix in str(err.value)


def test_empty_file(tmp_path, channel_map):
    path = tmp_path / "run.mf4"
    path.write_bytes(b"")
    with pytest.raises(DataError, match="empty"):
        read_log(path, channel_map)


def test_empty_folder(tmp_path):
    with pytest.raises(DataError, match="no logs"):
        list_logs(tmp_path)


def test_catalogue_lists_absent_log(tmp_path):
    logfactory.write_log(logfactory.canonical_manoeuvre(n=200), tmp_path / "a.parquet", "parquet")
    cat = logfactory.write_catalogue(
        tmp_path, [("a.parquet", "a", "slalom", "on"), ("b.parquet", "b", "slalom", "off")]
    )
    with pytest.raises(DataError, match="b.parquet"):
        match_catalogue(list_logs(tmp_path), read_catalogue(cat), str(cat), IngestReport())


def test_unlisted_log_is_ingested_with_a_warning(tmp_path):
    for name in ("a", "b"):
        logfactory.write_log(
            logfactory.canonical_manoeuvre(n=200), tmp_path / f"{name}.parquet", "parquet"
        )
    cat = logfactory.write_catalogue(tmp_path, [("a.parquet", "a", "slalom", "true")])
    report = IngestReport()
    rows = match_catalogue(list_logs(tmp_path), read_catalogue(cat), str(cat), report)
    assert list(rows["type"]) == ["slalom", "unknown"]
    assert len(report.warnings) == 1 and "b.parquet" in report.warnings[0]


def test_bad_esc_value(tmp_path):
    cat = logfactory.write_catalogue(tmp_path, [("a.parquet", "a", "slalom", "maybe")])
    with pytest.raises(DataError, match="maybe"):
        read_catalogue(cat)


def _stage_env():
    return {**os.environ, "PYTHONPATH": str(REPO), "MLFLOW_TRACKING_URI": "sqlite:///mlflow.db"}


def _write_params(workdir: Path, log_dir: Path, map_path: Path, on_error: str = "fail") -> None:
    params = yaml.safe_load((REPO / "params.yaml").read_text())
    params["data"].update(simulate=[], log_dir=str(log_dir), channel_map=str(map_path))
    params["ingest"].update(on_error=on_error, workers=1)
    (workdir / "params.yaml").write_text(yaml.safe_dump(params))


@pytest.mark.parametrize("on_error", ["fail", "skip"])
def test_stage_reports_a_corrupt_log_clearly(tmp_path, on_error):
    logs = tmp_path / "logs"
    logs.mkdir()
    good = logfactory.canonical_manoeuvre(n=300)
    logfactory.write_log(good, logs / "good.mf4", "mf4")
    (logs / "bad.mf4").write_bytes(b"MDF     4.10    garbage")
    logfactory.write_catalogue(
        logs, [("good.mf4", "good", "slalom", "on"), ("bad.mf4", "bad", "slalom", "off")]
    )
    map_path = logfactory.write_channel_map(tmp_path / "map.yaml")
    _write_params(tmp_path, logs, map_path, on_error)
    proc = subprocess.run(
        [sys.executable, "-m", "stages.ingest"],
        cwd=tmp_path,
        env=_stage_env(),
        capture_output=True,
        text=True,
        timeout=240,
    )
    if on_error == "fail":
        assert proc.returncode == 2, proc.stderr[-2000:]
        assert "bad.mf4" in proc.stderr and "Traceback" not in proc.stderr
    else:
        assert proc.returncode == 0, proc.stderr[-2000:]
        report = yaml.safe_load((tmp_path / "reports/ingest.json").read_text())
        assert report["n_ingested"] == 1 and report["n_skipped"] == 1
        assert any("bad.mf4" in w for w in report["warnings"])
