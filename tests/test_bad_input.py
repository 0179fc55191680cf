"""Users' own logs: bad input ends a stage with one line naming the file, the channel (the log's
and the canonical name) and the problem, exit code 2, no traceback; a repairable defect in
skip mode, a hole in time and an empty result are reported, never passed over in silence."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from pipeline import cli
from pipeline.clean import CleanConfig, clean_manoeuvre, exclusion_summary
from pipeline.ingest import (
    IngestReport,
    file_warnings,
    ingest_file,
    list_logs,
    match_catalogue,
    read_catalogue,
)
from pipeline.io.canonical import write_dataset
from pipeline.io.channel_map import load_channel_map
from pipeline.io.logs import read_log
from pipeline.io.resample import time_gaps
from pipeline.schema import DataError
from pipeline.split import split_manoeuvres
from tests import logfactory
from tests.test_split_signal import PAPER_SPLIT

REPO = Path(__file__).resolve().parents[1]
HEADER = "file,manoeuvre_id,type,esc\n"


@pytest.fixture
def channel_map(tmp_path):
    return load_channel_map(logfactory.write_channel_map(tmp_path / "map.yaml"))


def _vendor(n: int = 600) -> pd.DataFrame:
    return logfactory.to_vendor(logfactory.canonical_manoeuvre(n=n))


def _csv(vendor: pd.DataFrame, path: Path) -> Path:
    vendor.to_csv(path, index=False, float_format="%.17g")
    return path


# ------------------------------------------------------------------ stage runs


def _write_params(workdir: Path, log_dir: Path | None = None, on_error: str = "fail") -> None:
    """The real params.yaml with the campaign pointed at `log_dir` (wherever this version keeps
    log_dir: the data section, or ingest)."""
    params = yaml.safe_load((REPO / "params.yaml").read_text())
    if log_dir is not None:
        map_path = logfactory.write_channel_map(workdir / "map.yaml")
        where = params["data"] if "data" in params else params["ingest"]
        where.update(log_dir=str(log_dir), channel_map=str(map_path))
        if "data" in params:
            params["data"]["simulate"] = []
    params["ingest"].update(on_error=on_error, workers=1)
    (workdir / "params.yaml").write_text(yaml.safe_dump(params))


def _run(stage: str, workdir: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(REPO), "MLFLOW_TRACKING_URI": "sqlite:///mlflow.db"}
    return subprocess.run(
        [sys.executable, "-m", f"stages.{stage}"],
        cwd=workdir,
        env=env,
        capture_output=True,
        text=True,
        timeout=240,
    )


def _assert_one_line_error(proc: subprocess.CompletedProcess, *needles: str) -> str:
    """Exit code 2, no traceback, exactly one error line holding every needle; that line."""
    assert proc.returncode == 2, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    errors = [line for line in proc.stderr.splitlines() if "bad input:" in line]
    assert len(errors) == 1, proc.stderr[-3000:]
    for needle in needles:
        assert needle in errors[0], (needle, errors[0])
    return errors[0]


def _one_log_campaign(tmp_path: Path, name: str) -> Path:
    logs = tmp_path / "logs"
    logs.mkdir()
    (logs / "catalogue.csv").write_text(HEADER + f"{name},run,slalom,on\n")
    return logs


def _cut_short(path: Path, keep: float = 0.6) -> Path:
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])
    return path


def _bad_log(logs: Path, problem: str) -> str:
    """Write one log with `problem` into `logs`; its file name."""
    vendor = _vendor(300)
    if problem == "missing_channel":
        _csv(vendor.drop(columns=["IMU_AccY"]), logs / "run.csv")
    elif problem == "reversed_time":
        t = vendor["Time"].to_numpy().copy()
        t[50], t[51] = t[51], t[50]
        _csv(vendor.assign(Time=t), logs / "run.csv")
    elif problem == "header_only":
        _csv(vendor.iloc[:0], logs / "run.csv")
    elif problem == "text_cell":
        vendor = vendor.astype(object)
        vendor.loc[57, "IMU_AccY"] = "n/a"
        _csv(vendor, logs / "run.csv")
    elif problem == "csv_cut_short":
        _cut_short(_csv(vendor, logs / "run.csv"), 0.999)
    elif problem == "mdf4_cut_short":
        _cut_short(logfactory.write_mdf4(vendor, logs / "run.mf4"))
        return "run.mf4"
    return "run.csv"


@pytest.mark.parametrize(
    "problem,needles",
    [
        ("missing_channel", ["run.csv", "channel 'IMU_AccY' (ay)", "required channel missing"]),
        ("reversed_time", ["run.csv", "channel 'Time' (t)", "data row 52", "not monotonic"]),
        ("header_only", ["run.csv", "no data rows"]),
        ("text_cell", ["run.csv", "channel 'IMU_AccY' (ay)", "data row 58", "'n/a'"]),
        ("csv_cut_short", ["run.csv", "truncated: last row incomplete", "299 complete rows"]),
        ("mdf4_cut_short", ["run.mf4", "truncated"]),
    ],
)
def test_ingest_fail_mode_names_file_channel_and_problem(tmp_path, problem, needles):
    logs = tmp_path / "logs"
    logs.mkdir()
    name = _bad_log(logs, problem)
    (logs / "catalogue.csv").write_text(HEADER + f"{name},run,slalom,on\n")
    _write_params(tmp_path, logs, on_error="fail")
    _assert_one_line_error(_run("ingest", tmp_path), *needles)


def test_ingest_catalogue_error_is_one_line(tmp_path):
    logs = _one_log_campaign(tmp_path, "run.csv")
    _csv(_vendor(200), logs / "run.csv")
    (logs / "catalogue.csv").write_text(HEADER + "run.csv,run,slalom,maybe\n")
    _write_params(tmp_path, logs)
    _assert_one_line_error(
        _run("ingest", tmp_path), "catalogue.csv, line 2, column 'esc'", "'maybe'"
    )


def test_ingest_skip_mode_repairs_and_reports_gaps(tmp_path):
    """Skip mode keeps what is good and says what it did: a CSV cut short keeps its complete
    rows, a text cell becomes a missing sample, a 3-s hole in time is left invalid; each is a
    warning and an entry of reports/ingest.json."""
    logs = tmp_path / "logs"
    logs.mkdir()
    vendor = _vendor(600)
    _csv(vendor.drop(index=range(200, 500)), logs / "gap.csv")  # no sample for 3 s
    _cut_short(_csv(vendor, logs / "cut.csv"), 0.999)
    text = vendor.astype(object)
    text.loc[57, "IMU_AccY"] = "n/a"
    _csv(text, logs / "text.csv")
    rows = [f"{f}.csv,{f},slalom,\n" for f in ("gap", "cut", "text")]
    (logs / "catalogue.csv").write_text(HEADER + "".join(rows))
    _write_params(tmp_path, logs, on_error="skip")
    proc = _run("ingest", tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    report = json.loads((tmp_path / "reports/ingest.json").read_text())
    assert report["n_ingested"] == 3 and report["n_skipped"] == 0
    warnings = report["warnings"]
    [gap] = report["files"]["gap.csv"]["time_gaps"]
    assert gap["start_s"] == pytest.approx(1.99) and gap["end_s"] == pytest.approx(5.0)
    assert gap["length_s"] == pytest.approx(3.01) and gap["n_samples"] == 300
    assert any("gap.csv" in w and "time gap" in w and "(log time; 3.010 s)" in w for w in warnings)
    assert report["files"]["cut.csv"]["repairs"] == [
        "truncated: last row incomplete (no newline at its end), kept 599 rows"
    ]
    assert any("cut.csv" in w and "kept 599 rows" in w for w in warnings)
    assert any("text.csv" in w and "'IMU_AccY' (ay)" in w and "'n/a'" in w for w in warnings)
    canonical = pd.read_parquet(tmp_path / "data/canonical/gap.parquet")
    assert canonical["beta"].isna().sum() == 300  # the hole is there, not a straight line
    manifest = pd.read_parquet(tmp_path / "data/canonical/manifest.parquet")
    assert manifest["esc"].isna().all()  # an empty esc is None


def test_ingest_skip_mode_with_every_log_skipped_says_so(tmp_path):
    logs = tmp_path / "logs"
    logs.mkdir()
    (logs / "a.mf4").write_bytes(b"MDF     4.10    garbage")
    _csv(_vendor(100).iloc[:0], logs / "b.csv")
    (logs / "catalogue.csv").write_text(HEADER + "a.mf4,a,slalom,on\nb.csv,b,slalom,off\n")
    _write_params(tmp_path, logs, on_error="skip")
    _assert_one_line_error(_run("ingest", tmp_path), "nothing ingested: all 2 logs skipped")
    report = json.loads((tmp_path / "reports/ingest.json").read_text())
    assert report["n_ingested"] == 0 and report["n_skipped"] == 2


def _canonical_campaign(workdir: Path, frames: dict[str, pd.DataFrame]) -> None:
    manifest = pd.DataFrame(
        {
            "manoeuvre_id": list(frames),
            "type": "slalom",
            "esc": None,
            "source_file": [f"{i}.csv" for i in frames],
            "n_samples": [len(f) for f in frames.values()],
            "duration_s": [len(f) / 100.0 for f in frames.values()],
            "content_hash": "x",
        }
    )
    write_dataset(workdir / "data/canonical", manifest, frames)


def test_clean_with_every_manoeuvre_below_vx_min_says_so(tmp_path):
    frames = {}
    for i in range(3):
        frame = logfactory.canonical_manoeuvre(n=300, seed=i)
        frames[f"m{i}"] = frame.assign(vx=1.5)  # a car parked with the logger on
    _canonical_campaign(tmp_path, frames)
    _write_params(tmp_path)
    _assert_one_line_error(
        _run("clean", tmp_path),
        "no manoeuvre left after cleaning: all 3 excluded",
        "3 no sample left (speed at or below vx_min=2.5 m/s throughout)",
    )
    report = json.loads((tmp_path / "reports/clean.json").read_text())
    assert len(report["excluded"]) == 3


def test_clean_with_every_manoeuvre_excluded_names_the_reasons(tmp_path):
    short = logfactory.canonical_manoeuvre(n=30)  # fewer than min_samples
    nan = logfactory.canonical_manoeuvre(n=300).assign(ay=np.nan)
    _canonical_campaign(tmp_path, {"short": short, "nan": nan})
    _write_params(tmp_path)
    _assert_one_line_error(
        _run("clean", tmp_path),
        "all 2 excluded",
        "1 too short (fewer than min_samples=50 samples left)",
        "1 no sample left (NaN stretches longer than max_gap_s=0.05 s throughout)",
    )


def test_split_of_an_empty_campaign_says_so(tmp_path):
    _canonical_campaign(tmp_path, {})
    (tmp_path / "data/canonical").rename(tmp_path / "data/clean")
    _write_params(tmp_path)
    _assert_one_line_error(_run("split", tmp_path), "no manoeuvres to split")


# ------------------------------------------------------------------ catalogue


def test_catalogue_esc_optional_and_any_type_kept(tmp_path):
    path = tmp_path / "catalogue.csv"
    path.write_text("file,manoeuvre_id,type\na.csv,a,Sine Steer 0.5Hz\nb.csv,b,unknown\n")
    table = read_catalogue(path)
    assert list(table["type"]) == ["Sine Steer 0.5Hz", "unknown"]
    assert list(table["esc"]) == [None, None]
    path.write_text(HEADER + "a.csv,a,slalom,\n\nb.csv,b,slalom, ON \nc.csv,c,slalom\n")
    table = read_catalogue(path)
    assert list(table["esc"]) == [None, True, None]
    assert list(table.index) == [2, 4, 5]  # line numbers, the blank line counted


@pytest.mark.parametrize(
    "text,line,column,problem",
    [
        ("file,manoeuvre_id,esc\na.csv,a,on\n", 1, "type", "catalogue column missing"),
        (HEADER + "a.csv,a,slalom,on\nb.csv,b,slalom,maybe\n", 3, "esc", "'maybe'"),
        (HEADER + "a.csv,a,slalom,on\n\nb.csv,a,j_turn,on\n", 4, "manoeuvre_id", "also line 2"),
        (HEADER + "a.csv,a,slalom,on\nb.csv,b,slalom,on\na.csv,c,,on\n", 4, "type", "empty"),
        (HEADER + "a.csv,a,slalom,on\na.csv,b,slalom,on\n", 3, "file", "listed twice"),
        (HEADER + "a.csv,a,lane change, left,on\n", 2, None, "5 cells, the header has 4"),
        (HEADER + "a.csv,runs/a,slalom,on\n", 2, "manoeuvre_id", "path separator"),
        (HEADER + "a.csv,a,slalom,on\nb.csv,a~2,slalom,on\n", 3, "manoeuvre_id", "'~<number>'"),
    ],
)
def test_catalogue_errors_name_file_line_and_column(tmp_path, text, line, column, problem):
    path = tmp_path / "catalogue.csv"
    path.write_text(text)
    with pytest.raises(DataError) as info:
        read_catalogue(path)
    err = info.value
    assert err.line == line and err.column == column and problem in str(err)
    where = f"{path}, line {line}" + (f", column '{column}'" if column else "")
    assert str(err).startswith(where), str(err)


def test_absent_listed_log_names_its_catalogue_line(tmp_path):
    _csv(_vendor(100), tmp_path / "a.csv")
    (tmp_path / "b.txt").write_text("not a log")
    path = tmp_path / "catalogue.csv"
    path.write_text(HEADER + "a.csv,a,slalom,on\nb.txt,b,slalom,on\n")
    with pytest.raises(DataError, match="line 3, column 'file'.*'b.txt' not a log format"):
        match_catalogue(list_logs(tmp_path), read_catalogue(path), str(path), IngestReport())


def test_unlisted_log_may_not_take_a_listed_id(tmp_path):
    for name in ("a", "b"):
        _csv(_vendor(100), tmp_path / f"{name}.csv")
    path = tmp_path / "catalogue.csv"
    path.write_text(HEADER + "a.csv,b,slalom,on\n")
    with pytest.raises(DataError, match="b.csv.*id 'b'"):
        match_catalogue(list_logs(tmp_path), read_catalogue(path), str(path), IngestReport())


# ------------------------------------------------------------------ split


def _manifest(esc: list, n_types: int = 1) -> pd.DataFrame:
    return pd.DataFrame(
        {
            "manoeuvre_id": [f"m{i:03d}" for i in range(len(esc) * n_types)],
            "type": [f"type{i % n_types}" for i in range(len(esc) * n_types)],
            "esc": esc * n_types,
        }
    )


def _check_partition(split: dict[str, list[str]], manifest: pd.DataFrame) -> None:
    ids = split["train"] + split["val"] + split["test"]
    assert sorted(ids) == sorted(manifest["manoeuvre_id"]) and len(set(ids)) == len(ids)


@pytest.mark.parametrize(
    "esc", [[None] * 20, [np.nan] * 20, [True, None, False, None] * 5], ids=["none", "nan", "mixed"]
)
def test_split_keeps_manoeuvres_without_esc(tmp_path, esc):
    manifest = _manifest(esc)
    manifest.to_parquet(tmp_path / "m.parquet")  # as the split stage reads it
    manifest = pd.read_parquet(tmp_path / "m.parquet")
    split = split_manoeuvres(manifest, PAPER_SPLIT, seed=3)
    _check_partition(split, manifest)
    assert all(split.values())


@pytest.mark.parametrize("n", [10, 11, 15, 20, 30])
def test_small_single_type_campaign_gets_three_non_empty_sets(n):
    manifest = _manifest([i % 2 == 0 for i in range(n)])
    split = split_manoeuvres(manifest, PAPER_SPLIT, seed=0)
    _check_partition(split, manifest)
    assert all(split.values()), {k: len(v) for k, v in split.items()}
    if n == 10:  # 10 % test and 15 % val rounded half up: 1 and 2
        assert [len(split[k]) for k in ("train", "val", "test")] == [7, 2, 1]


def test_many_small_types_still_get_a_test_and_val_manoeuvre():
    # eight types of two: every type's 10 % and 15 % round to zero
    manifest = _manifest([True, False], n_types=8)
    split = split_manoeuvres(manifest, PAPER_SPLIT, seed=0)
    _check_partition(split, manifest)
    assert [len(split[k]) for k in ("train", "val", "test")] == [14, 1, 1]


# ------------------------------------------------------------------ holes in time


def test_time_gap_is_left_invalid_in_every_channel_and_cut_by_clean(tmp_path, channel_map):
    vendor = _vendor(1000)
    path = _csv(vendor.drop(index=range(300, 600)), tmp_path / "run.csv")  # 3 s without a row
    frame = read_log(path, channel_map)
    assert len(frame) == 1000
    hole = slice(300, 600)
    assert frame.iloc[hole].drop(columns="t").isna().all().all()  # beta included
    assert frame.drop(index=range(300, 600)).notna().all().all()
    [gap] = frame.attrs["time_gaps"]
    assert (gap["start_s"], gap["end_s"], gap["n_samples"]) == (pytest.approx(2.99), 6.0, 300)
    segments, report = clean_manoeuvre(frame, CleanConfig())
    # split at the hole: both sides kept, no sample outside the hole lost
    assert [len(s) for s in segments] == [300, 400]
    assert report.removed["beta"]["nan_burst_removed"] == 300


def test_short_drop_is_interpolated_and_not_a_gap(tmp_path, channel_map):
    # 4 rows lost: 0.04 s without a sample, within clean.max_gap_s = 0.05 s
    path = _csv(_vendor(400).drop(index=range(200, 204)), tmp_path / "run.csv")
    frame = read_log(path, channel_map)
    assert frame.notna().all().all() and frame.attrs["time_gaps"] == []
    # 0.06 s without a sample is a gap, 0.05 s (what clean bridges) is not
    assert time_gaps(np.array([0.0, 0.01, 0.02, 0.09, 0.1]), 0.05) == [(0.02, 0.09)]
    assert time_gaps(np.array([0.0, 0.01, 0.02, 0.08, 0.09]), 0.05) == []
    assert time_gaps(np.array([0.0, 0.1, 0.2, 0.3]), 0.05) == []  # a slow channel, no hole


def test_mdf4_gap_in_one_channel_group_blanks_only_those_channels(tmp_path, channel_map):
    path = logfactory.write_mdf4(
        _vendor(1000), tmp_path / "run.mf4", wft_rate_hz=200.0, wft_hole_s=(4.0, 5.0)
    )
    frame, entry = ingest_file(path, channel_map, 100.0)
    hole = (frame["t"] > 4.0) & (frame["t"] < 5.0)
    assert frame.loc[hole, "fy_fl"].isna().all() and frame.loc[~hole, "fy_fl"].notna().all()
    assert frame[["vx", "ay", "beta"]].notna().all().all()
    [gap] = entry["time_gaps"]
    assert len(gap["channels"]) == 12 and gap["channels"][0].startswith("WFT_")
    [message] = [w for w in file_warnings(path, entry) if "time gap" in w]
    assert str(path) in message and "4.000 s to 5.000 s" in message and "WFT_FL_Fx" in message


# ------------------------------------------------------------------ truncated files


def test_csv_cut_short_is_an_error_or_keeps_its_complete_rows(tmp_path, channel_map):
    path = _csv(_vendor(400), tmp_path / "run.csv")
    path.write_bytes(path.read_bytes()[:-40])  # mid-row
    with pytest.raises(DataError, match="truncated: last row incomplete") as info:
        read_log(path, channel_map)
    assert str(path) in str(info.value)
    repairs: list[str] = []
    frame = read_log(path, channel_map, repairs=repairs)
    assert len(frame) == 399 and frame.notna().all().all()
    assert repairs == ["truncated: last row incomplete (no newline at its end), kept 399 rows"]


def test_csv_whose_last_row_lacks_fields_is_truncated(tmp_path, channel_map):
    path = _csv(_vendor(400), tmp_path / "run.csv")
    path.write_text(path.read_text() + "4.0,72.0\n")  # a row the logger did not finish
    repairs: list[str] = []
    assert len(read_log(path, channel_map, repairs=repairs)) == 400
    assert "2 of 19 fields" in repairs[0]


@pytest.mark.parametrize("fmt,suffix", [("mf4", ".mf4"), ("parquet", ".parquet")])
def test_binary_log_cut_short_is_reported_truncated(tmp_path, channel_map, capfd, fmt, suffix):
    path = logfactory.write_log(logfactory.canonical_manoeuvre(n=400), tmp_path / f"r{suffix}", fmt)
    _cut_short(path, 0.9)
    with pytest.raises(DataError, match="truncated: .* ends early .* nothing kept") as info:
        read_log(path, channel_map, repairs=[])  # nothing to keep, even in skip mode
    assert str(path) in str(info.value)
    assert "Traceback" not in capfd.readouterr().err  # asammdf's failed reader stays quiet


# ------------------------------------------------------------------ text in numeric cells


def test_text_in_a_numeric_column_is_an_error_naming_both_channel_names(tmp_path, channel_map):
    vendor = _vendor(300).astype(object)
    vendor.loc[57, "IMU_AccY"] = "n/a"
    vendor.loc[80, "IMU_AccY"] = "1,5"
    path = _csv(vendor, tmp_path / "run.csv")
    with pytest.raises(DataError) as info:
        read_log(path, channel_map)
    err = info.value
    assert (err.channel, err.canonical, err.row) == ("IMU_AccY", "ay", 58)
    assert str(err) == (
        f"{path}, channel 'IMU_AccY' (ay), data row 58: 'n/a' is not a number "
        "(the first of 2 such cells)"
    )
    repairs: list[str] = []
    frame = read_log(path, channel_map, repairs=repairs)
    assert frame["ay"].isna().any() and "read as missing" in repairs[0]


def test_decimal_comma_gets_a_hint(tmp_path, channel_map):
    vendor = _vendor(300).astype(object)
    vendor.loc[10, "VehSpd"] = "72,5"
    with pytest.raises(DataError, match="decimal comma"):
        read_log(_csv(vendor, tmp_path / "run.csv"), channel_map)


def test_text_in_the_time_channel_is_an_error_even_in_skip_mode(tmp_path, channel_map):
    vendor = _vendor(300).astype(object)
    vendor.loc[5, "Time"] = "12:00:01"
    with pytest.raises(DataError) as info:
        read_log(_csv(vendor, tmp_path / "run.csv"), channel_map, repairs=[])
    assert "channel 'Time' (t), data row 6" in str(info.value)


@pytest.mark.parametrize("problem", ["duplicated", "reversed"])
def test_timestamp_errors_blame_the_time_channel(tmp_path, channel_map, problem):
    vendor = _vendor(200)
    t = vendor["Time"].to_numpy().copy()
    if problem == "duplicated":
        t[50] = t[49]  # data row 51 repeats row 50
    else:
        t[50], t[51] = t[51], t[50]  # data row 52 goes back in time
    with pytest.raises(DataError) as info:
        read_log(_csv(vendor.assign(Time=t), tmp_path / "run.csv"), channel_map)
    row = 51 if problem == "duplicated" else 52
    assert (info.value.channel, info.value.canonical, info.value.row) == ("Time", "t", row)


def test_data_error_pickles_whole():
    import pickle

    err = DataError("a.csv", "IMU_YawRate", "bad", canonical="yaw_rate", row=3)
    back = pickle.loads(pickle.dumps(err))
    assert str(back) == str(err) == "a.csv, channel 'IMU_YawRate' (yaw_rate), data row 3: bad"
    assert back.row == 3 and back.canonical == "yaw_rate"
    assert str(DataError("x", "vx", "p")) == "x, channel 'vx': p"  # as before


def test_exclusion_summary_counts_reasons():
    line = exclusion_summary({"a": "r1", "b": "r2", "c": "r1"})
    assert line == "no manoeuvre left after cleaning: all 3 excluded, 2 r1; 1 r2"


# ------------------------------------------------------------------ predict


def _predict(tmp_path: Path, estimator: str, models: Path) -> list[str]:
    log = tmp_path / "run.csv"
    log.write_text("time\n")
    return [
        "predict",
        "--estimator",
        estimator,
        "--log",
        str(log),
        "--channel-map",
        str(tmp_path / "map.yaml"),
        "--out",
        str(tmp_path / "beta.csv"),
        "--models",
        str(models),
    ]


@pytest.mark.parametrize(
    "estimator,marker,key",
    [
        ("ukf_tyre", "filters/ukf_tyre.json", "not_applicable"),
        ("ekf_tyre", "filters/ekf_tyre.json", "not_applicable"),
        ("ffnn_tyre", "networks/ffnn_tyre/not_applicable.json", "not_applicable"),
        ("rnn_tyre", "networks/rnn_tyre/not_applicable.json", "not_applicable"),
        ("hybrid_tyre", "hybrids/hybrid_tyre/not_applicable.json", "not_applicable"),
    ],
)
def test_predict_with_an_estimator_not_built_here_is_one_line(
    tmp_path, capsys, estimator, marker, key
):
    models = tmp_path / "models"
    path = models / marker
    path.parent.mkdir(parents=True)
    reason = "the dataset has no (complete) wheel-force channels"
    path.write_text(json.dumps({"estimator": estimator, key: reason}))
    assert cli.main(_predict(tmp_path, estimator, models)) == 2
    err = capsys.readouterr().err
    expected = f"sideslip predict: error: {estimator} is not available in this project: {reason}"
    assert expected in err.splitlines() and "Traceback" not in err


@pytest.mark.parametrize("damage", ["absent", "not_json"])
def test_predict_without_a_usable_model_is_one_line(tmp_path, capsys, damage):
    models = tmp_path / "models"
    if damage == "not_json":
        (models / "filters").mkdir(parents=True)
        (models / "filters" / "ukf.json").write_text("{ half a model")
    assert cli.main(_predict(tmp_path, "ukf", models)) == 2
    err = capsys.readouterr().err
    [line] = [x for x in err.splitlines() if x.startswith("sideslip predict: error:")]
    assert "ukf is not available in this project" in line and "Traceback" not in err
