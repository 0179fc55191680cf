"""Every format yields the same canonical data as the manoeuvre it was written from."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.io.channel_map import load_channel_map
from pipeline.io.logs import read_log
from pipeline.schema import ALL_COLUMNS
from tests import logfactory


@pytest.mark.parametrize(
    "fmt,suffix",
    [
        ("parquet", ".parquet"),
        ("csv", ".csv"),
        ("mat5", ".mat"),
        ("mat73", ".mat"),
        ("mf4", ".mf4"),
    ],
)
def test_format_round_trip(tmp_path, fmt, suffix):
    truth = logfactory.canonical_manoeuvre()
    path = logfactory.write_log(truth, tmp_path / f"run{suffix}", fmt)
    channel_map = load_channel_map(logfactory.write_channel_map(tmp_path / "map.yaml"))
    frame = read_log(path, channel_map)
    assert list(frame.columns) == [c for c in ALL_COLUMNS if c in frame.columns]
    assert set(frame.columns) == set(truth.columns)
    assert len(frame) == len(truth)
    for column in truth.columns:
        np.testing.assert_allclose(
            frame[column], truth[column], rtol=1e-9, atol=1e-12, err_msg=column
        )


def test_sign_and_scale_are_applied(tmp_path):
    truth = logfactory.canonical_manoeuvre(n=300)
    path = logfactory.write_log(truth, tmp_path / "run.parquet", "parquet")
    vendor = logfactory.to_vendor(truth)
    # the vendor's yaw rate is clockwise-positive and the steering is at the wheel: the map undoes both
    assert np.sign(vendor["IMU_YawRate"].iloc[10]) == -np.sign(truth["yaw_rate"].iloc[10])
    frame = read_log(path, load_channel_map(logfactory.write_channel_map(tmp_path / "map.yaml")))
    np.testing.assert_allclose(frame["yaw_rate"], truth["yaw_rate"], rtol=1e-12)
    np.testing.assert_allclose(frame["delta"], truth["delta"], rtol=1e-12)


def test_mdf4_mixed_rates_and_jitter_resample_to_100hz(tmp_path):
    truth = logfactory.canonical_manoeuvre(n=1000)
    vendor = logfactory.to_vendor(truth)
    path = logfactory.write_mdf4(
        vendor, tmp_path / "run.mf4", wft_rate_hz=200.0, jitter_s=0.002, seed=3
    )
    frame = read_log(path, load_channel_map(logfactory.write_channel_map(tmp_path / "map.yaml")))
    np.testing.assert_allclose(np.diff(frame["t"]), 0.01, atol=1e-12)
    inner = slice(20, len(frame) - 20)  # the resampler's edges are allowed to settle
    for column, scale in (("ay", 6.0), ("yaw_rate", 0.3), ("fy_fl", 1500.0), ("fz_rr", 4500.0)):
        expected = np.interp(frame["t"], truth["t"], truth[column])[inner]
        error = np.max(np.abs(frame[column].to_numpy()[inner] - expected))
        assert error < 0.01 * scale, (column, error)
