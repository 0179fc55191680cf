"""Cleaning removes sensor spikes and slow samples, keeps real limit dynamics, counts everything."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from pipeline.clean import CleanConfig, clean_manoeuvre, find_spikes
from tests import logfactory

NOISE = {"ay": 0.05, "yaw_rate": 0.002, "beta": 0.002, "delta": 0.0005, "ax": 0.05, "vx": 0.02}


def _limit_peak_manoeuvre(n: int = 1200, noisy: bool = False) -> pd.DataFrame:
    """A j-turn-like transient: ay, yaw rate, beta and lateral forces rise together, fast."""
    frame = logfactory.canonical_manoeuvre(n=n)
    if noisy:  # sensor-like white noise on every channel
        rng = np.random.default_rng(1)
        for column in frame.columns.drop("t"):
            frame[column] += rng.normal(0.0, NOISE.get(column, 30.0), n)
    t = frame["t"].to_numpy()
    bump = np.exp(-(((t - 6.0) / 0.12) ** 2))  # a 0.25 s wide peak at the limit
    frame["ay"] += 4.0 * bump
    frame["yaw_rate"] += 0.25 * bump
    frame["beta"] += np.radians(7.0) * bump
    for wheel in ("fl", "fr", "rl", "rr"):
        frame[f"fy_{wheel}"] += 2500.0 * bump
    frame["delta"] += 0.05 * bump
    return frame


@pytest.mark.parametrize("noisy", [False, True])
def test_spike_in_one_channel_is_interpolated_and_counted(noisy):
    frame = _limit_peak_manoeuvre(noisy=noisy)
    clean_ay = frame["ay"].copy()
    frame.loc[300, "ay"] += 25.0  # an IMU spike no other channel sees
    frame.loc[700:701, "fz_fl"] += 20000.0
    [out], report = clean_manoeuvre(frame, CleanConfig())
    assert report.removed["ay"]["spike_interpolated"] == 1
    assert report.removed["fz_fl"]["spike_interpolated"] == 2
    assert abs(out.loc[300, "ay"] - clean_ay[300]) < 0.2


@pytest.mark.parametrize("noisy", [False, True])
def test_limit_peak_that_channels_agree_on_is_kept(noisy):
    frame = _limit_peak_manoeuvre(noisy=noisy)
    spikes = find_spikes(frame, CleanConfig())
    peak = slice(590, 610)
    for channel in ("ay", "yaw_rate", "beta", "fy_fl"):
        assert channel not in spikes or not spikes[channel][peak].any(), channel
    [out], _ = clean_manoeuvre(frame, CleanConfig())
    assert np.degrees(out["beta"].max()) > 6.5


def test_slow_samples_removed_and_counted():
    frame = logfactory.canonical_manoeuvre(n=1000)
    frame.loc[900:, "vx"] = np.linspace(2.4, 0.0, 100)  # the car stops at the end
    [out], report = clean_manoeuvre(frame, CleanConfig())
    assert len(out) == 900
    assert report.removed["vx"]["below_vx_min"] == 100
    assert out["t"].iloc[0] == 0.0


def test_manoeuvre_entirely_below_threshold_is_reported_not_dropped_silently():
    frame = logfactory.canonical_manoeuvre(n=500)
    frame["vx"] = 1.5
    segments, report = clean_manoeuvre(frame, CleanConfig())
    assert segments == []
    assert report.excluded and "no sample left" in report.excluded
    assert report.removed["vx"]["below_vx_min"] == 500


def test_nan_bursts_short_bridged_long_split_into_segments():
    frame = logfactory.canonical_manoeuvre(n=1000)
    frame.loc[200:202, "yaw_rate"] = np.nan  # 3 samples: bridged
    frame.loc[800:849, "ay"] = np.nan  # 0.5 s: the run is split there
    segments, report = clean_manoeuvre(frame, CleanConfig())
    assert report.removed["yaw_rate"]["nan_interpolated"] == 3
    assert report.removed["ay"]["nan_burst_removed"] == 50
    # nothing outside the hole is lost: 800 samples before it, 150 after
    assert [len(s) for s in segments] == [800, 150] and report.n_out == 950
    assert all(s.notna().all().all() and s["t"].iloc[0] == 0.0 for s in segments)
    pd.testing.assert_series_equal(
        segments[1]["ay"], frame["ay"].iloc[850:].reset_index(drop=True), check_names=False
    )
    assert report.segments == [
        [0.0, pytest.approx(7.99)],
        [pytest.approx(8.5), pytest.approx(9.99)],
    ]
    assert "all" not in report.removed


def test_a_stretch_between_holes_shorter_than_min_samples_is_counted_not_kept():
    frame = logfactory.canonical_manoeuvre(n=1000)
    frame.loc[400:449, "vx"] = np.nan
    frame.loc[480:529, "vx"] = np.nan  # 30 samples between two holes
    segments, report = clean_manoeuvre(frame, CleanConfig(min_samples=50))
    assert [len(s) for s in segments] == [400, 470]
    assert report.removed["all"]["segment_shorter_than_min_samples"] == 30
    assert report.n_in - report.n_out == 100 + 30


def test_too_short_after_cleaning_is_excluded():
    frame = logfactory.canonical_manoeuvre(n=1000)
    frame.loc[30:, "vx"] = 1.0
    segments, report = clean_manoeuvre(frame, CleanConfig(min_samples=50))
    assert segments == [] and "fewer than min_samples" in report.excluded


def test_clean_data_passes_unchanged():
    frame = logfactory.canonical_manoeuvre(n=800)
    [out], report = clean_manoeuvre(frame, CleanConfig())
    assert report.removed == {} and report.segments == []
    pd.testing.assert_frame_equal(out, frame)


def test_the_reference_never_confirms_an_input_spike():
    from pipeline.clean import CleanConfig, find_spikes, related_channels
    from pipeline.schema import REFERENCE

    assert REFERENCE not in related_channels("ay")
    assert REFERENCE not in related_channels("yaw_rate")
    assert "ay" in related_channels(REFERENCE)
    # a one-sample ay glitch that coincides with a reference glitch: still a spike of ay
    n = 400
    t = np.arange(n) / 100.0
    frame = pd.DataFrame(
        {
            "t": t,
            "vx": np.full(n, 20.0),
            "ax": np.zeros(n),
            "ay": np.sin(t),
            "yaw_rate": 0.05 * np.sin(t),
            "delta": 0.02 * np.sin(t),
            REFERENCE: 0.01 * np.sin(t),
        }
    )
    frame.loc[200, "ay"] += 8.0
    frame.loc[200, REFERENCE] += 0.2
    spikes = find_spikes(frame, CleanConfig())
    assert spikes["ay"][200] and spikes["ay"].sum() == 1


def test_a_split_manoeuvre_is_one_manifest_row_per_segment_and_an_unsplit_one_unchanged():
    from pipeline.clean import clean_dataset

    holed = logfactory.canonical_manoeuvre(n=1000)
    holed.loc[500:559, ["ay", "yaw_rate"]] = np.nan
    frames = {"a": logfactory.canonical_manoeuvre(n=600), "b": holed}
    manifest = pd.DataFrame(
        {"file": ["a.csv", "b.csv"], "manoeuvre_id": ["a", "b"], "type": ["slalom", "j_turn"]}
    )
    result = clean_dataset(frames, CleanConfig())
    assert list(result.cleaned) == ["a", "b~1", "b~2"]
    kept = result.manifest(manifest)
    assert list(kept["manoeuvre_id"]) == ["a", "b~1", "b~2"]
    assert list(kept["file"]) == ["a.csv", "b.csv", "b.csv"] and list(kept["n_samples"]) == [
        600,
        500,
        440,
    ]
    report = result.report()
    assert (report["n_manoeuvres_out"], report["n_manoeuvres_split"], report["n_segments_out"]) == (
        2,
        1,
        3,
    )
    assert report["n_samples_out"] == 600 + 940
    # without a hole the manifest is the input's rows, as they were
    alone = clean_dataset({"a": frames["a"]}, CleanConfig()).manifest(manifest)
    expected = manifest.iloc[[0]].copy()
    expected["n_samples"] = [600]
    pd.testing.assert_frame_equal(alone[["file", "manoeuvre_id", "type", "n_samples"]], expected)
