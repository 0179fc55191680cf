"""Cleaning on the proving ground's own logs: the injected glitches go, the limit dynamics stay.

The simulator records where it put each glitch, so this is cleaning measured against the truth.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pipeline.clean import CleanConfig, clean_manoeuvre
from pipeline.io.channel_map import load_channel_map
from pipeline.io.logs import read_log
from pipeline.io.readers import read_raw_channels
from pipeline.sim import build_catalogue, generate_dataset
from pipeline.sim.catalogue import TRUTH_DIR

ROOT = Path(__file__).resolve().parents[1]
CHANNEL_MAP = load_channel_map(ROOT / "config/channel_maps/proving_ground.yaml")
VENDOR_TO_CANONICAL = {spec.channel: column for column, spec in CHANNEL_MAP.channels.items()}


@pytest.fixture(scope="module")
def simulated(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim")
    specs = build_catalogue(3, {"j_turn": 2, "slalom": 1}, 1.0, 1.0, 0.0, 5)
    generate_dataset(specs, out, n_workers=1, progress=False)
    return out, specs


def _grid_offset(path: Path) -> int:
    """Where ingest's grid starts in the truth's samples: at the first 100 Hz instant at which
    every mapped channel has begun."""
    raw = read_raw_channels(path, CHANNEL_MAP)
    start = max(channel.timestamps[0] for channel in raw.values())
    return int(np.ceil(start * 100 - 1e-9))


def _worst_sigmas(measured: pd.Series, reference: np.ndarray, i: int) -> float:
    """The largest error within 3 samples of i, in noise sigmas of the error around it."""
    error = measured.to_numpy()[: len(reference)] - reference
    near = error[max(0, i - 50) : i + 50]
    bias = np.median(near)
    sigma = 1.4826 * np.median(np.abs(near - bias))
    return float(np.max(np.abs(error[max(0, i - 3) : i + 4] - bias)) / sigma)


TRUTH_COLUMN = {"ay": "ay_imu"}  # the IMU reads ay with the gravity component of body roll


def test_every_glitch_is_removed_and_the_rest_kept(simulated):
    out, specs = simulated
    cfg = CleanConfig()
    n_glitches = 0
    for spec in specs:
        glitches = json.loads((out / TRUTH_DIR / f"{spec.manoeuvre_id}.glitches.json").read_text())
        n_glitches += len(glitches)
        raw = read_log(out / spec.file, CHANNEL_MAP)
        frame = read_log(out / spec.file, CHANNEL_MAP, despike=cfg)
        [cleaned], report = clean_manoeuvre(frame, cfg)
        assert len(cleaned) == len(frame)  # nothing trimmed: the grids stay aligned
        truth = pd.read_parquet(out / TRUTH_DIR / f"{spec.manoeuvre_id}.parquet")
        offset = _grid_offset(out / spec.file)
        for glitch in glitches:
            column = VENDOR_TO_CANONICAL[glitch["channel"]]
            reference = truth[TRUTH_COLUMN.get(column, column)].to_numpy()[
                offset : offset + len(cleaned)
            ]
            i = int(round(glitch["t"] * 100)) - offset

            # 25 to 80 noise sigmas in the log; after cleaning nothing near it exceeds 6
            assert _worst_sigmas(raw[column], reference, i) > 10, (spec.manoeuvre_id, glitch)
            assert _worst_sigmas(cleaned[column], reference, i) < 6, (spec.manoeuvre_id, glitch)
        # what was replaced is a sliver of the data: genuine dynamics are not interpolated away
        replaced = sum(r.get("spike_interpolated", 0) for r in report.removed.values())
        replaced += sum(frame.attrs["spikes_before_resampling"].values())
        assert replaced <= 3 * sum(2 * g["samples"] for g in glitches) + 10
        peak_truth = np.degrees(np.max(np.abs(truth["beta"])))
        peak_clean = np.degrees(np.max(np.abs(cleaned["beta"])))
        assert abs(peak_clean - peak_truth) < 0.6  # the optical sensor's noise class
    assert n_glitches >= 2
