"""Split by manoeuvre with the paper's test composition; FIR low-pass in both modes."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import yaml

from pipeline.signal import LowPass, lowpass, lowpass_frame
from pipeline.split import SplitConfig, split_manoeuvres
from tests import logfactory
from tests.test_ingest_errors import REPO

PAPER_SPLIT = SplitConfig(train=0.75, val=0.15, test=0.10)  # the paper's shares

PAPER_TEST = {
    "braking_in_turn": 2,
    "skidpad": 2,
    "j_turn": 5,
    "slalom": 4,
    "lane_change": 4,
    "random_steer": 2,
    "track_lap": 1,
    "spiral": 3,
}


def _manifest() -> pd.DataFrame:
    mix = yaml.safe_load((REPO / "params.yaml").read_text())["simulate"]["type_mix"]
    rows = [
        {"manoeuvre_id": f"{t}_{i:03d}", "type": t, "esc": i % 2 == 0}
        for t, n in mix.items()
        for i in range(n)
    ]
    return pd.DataFrame(rows)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_default_mix_gives_paper_test_composition(seed):
    manifest = _manifest()
    split = split_manoeuvres(manifest, PAPER_SPLIT, seed)
    types = manifest.set_index("manoeuvre_id")["type"]
    assert types.loc[split["test"]].value_counts().to_dict() == PAPER_TEST
    ids = split["train"] + split["val"] + split["test"]
    assert sorted(ids) == sorted(manifest["manoeuvre_id"]) and len(set(ids)) == len(ids)
    assert abs(len(split["val"]) / len(manifest) - 0.15) < 0.02


def test_split_is_seeded_and_balances_esc():
    manifest = _manifest()
    a = split_manoeuvres(manifest, PAPER_SPLIT, 7)
    assert a == split_manoeuvres(manifest, PAPER_SPLIT, 7)
    assert a != split_manoeuvres(manifest, PAPER_SPLIT, 8)
    esc = manifest.set_index("manoeuvre_id")["esc"]
    assert 0.35 < esc.loc[a["test"]].mean() < 0.65


def test_split_fractions_validated():
    with pytest.raises(ValueError):
        SplitConfig(train=0.8, val=0.15, test=0.1)


def _gain(spec: LowPass, freq: float) -> float:
    t = np.arange(4000) / 100.0
    x = np.sin(2 * np.pi * freq * t)
    y = lowpass(x, spec)
    return float(np.std(y[1000:-1000]) / np.std(x[1000:-1000]))


def test_zero_phase_passes_low_and_stops_high_without_delay():
    spec = LowPass()
    assert _gain(spec, 1.0) > 0.98
    assert _gain(spec, 15.0) < 0.01
    t = np.arange(2000) / 100.0
    x = np.sin(2 * np.pi * 1.0 * t)
    lag = np.argmax(np.correlate(lowpass(x, spec)[500:1500], x[500:1500], "full")) - 999
    assert lag == 0


def test_causal_mode_delays_by_group_delay():
    spec = LowPass(mode="causal")
    assert spec.group_delay_s == pytest.approx((spec.numtaps - 1) / 2 / 100.0)
    x = np.zeros(400)
    x[100:] = 1.0
    y = lowpass(x, spec)
    assert np.all(np.abs(y[:100]) < 1e-12)  # nothing before the step: causal
    crossing = np.argmax(y >= 0.5)
    assert crossing - 100 == pytest.approx(spec.group_delay_s * 100, abs=1)


def test_beta_is_never_filtered():
    frame = logfactory.canonical_manoeuvre(n=500)
    frame["beta"] += np.random.default_rng(0).normal(0, 0.01, len(frame))
    out = lowpass_frame(frame, LowPass())
    pd.testing.assert_series_equal(out["beta"], frame["beta"])
    assert not np.allclose(out["ay"], frame["ay"] + 1e-3)
    with pytest.raises(ValueError, match="never filtered"):
        lowpass_frame(frame, LowPass(), columns=("beta",))


def test_the_segments_of_a_manoeuvre_land_in_one_subset_and_the_rest_split_as_before():
    from pipeline.clean import segment_id

    manifest = _manifest()
    plain = split_manoeuvres(manifest, PAPER_SPLIT, seed=3)
    # holes cut three manoeuvres into segments: their rows repeat with the segments' ids
    cut = {"j_turn_004": 3, "slalom_010": 2, "spiral_001": 2}
    rows = []
    for row in manifest.to_dict("records"):
        n = cut.get(row["manoeuvre_id"], 1)
        ids = (
            [segment_id(row["manoeuvre_id"], k) for k in range(1, n + 1)]
            if n > 1
            else [row["manoeuvre_id"]]
        )
        rows += [{**row, "manoeuvre_id": i} for i in ids]
    split = split_manoeuvres(pd.DataFrame(rows), PAPER_SPLIT, seed=3)
    for origin, n in cut.items():
        [subset] = [k for k, ids in plain.items() if origin in ids]
        segments = [segment_id(origin, k) for k in range(1, n + 1)]
        assert set(segments) <= set(split[subset]), (origin, subset)
        assert not any(set(segments) & set(split[k]) for k in split if k != subset)
    # every other manoeuvre where it was without the holes
    for subset, ids in plain.items():
        assert [i for i in split[subset] if "~" not in i] == [i for i in ids if i not in cut]
