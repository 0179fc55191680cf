"""The deployable protocol: a champion configuration retrained on causally low-passed inputs
runs sample by sample exactly as in batch, and the causal stage rebuilds networks and hybrids
from the zero-phase stages' outputs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pipeline.estimators import networks as nets
from pipeline.estimators import toy_data
from pipeline.estimators.registry import NOT_APPLICABLE_FILE
from pipeline.io.canonical import write_dataset
from pipeline.settings import from_params
from pipeline.signal import LowPass
from pipeline.tuning import causal, search
from tests.test_search import _dataset, small_search


@pytest.fixture(scope="module", autouse=True)
def _torch() -> None:
    nets.configure_torch(1)


def test_a_causal_retrain_runs_sample_by_sample_as_in_batch() -> None:
    from pipeline.estimators.steppers import predict_causal

    frames = toy_data.toy_manoeuvres(6, 300, seed=3)
    settings = from_params(search.SearchSettings, small_search(), "search")
    lowpass = causal.causal_lowpass(LowPass(cutoff_hz=5.0, numtaps=31))
    assert lowpass.mode == "causal" and lowpass.group_delay_s > 0
    train, val = (
        causal.causal_frames(frames[:4], lowpass),
        causal.causal_frames(frames[4:], lowpass),
    )
    # beta is the reference: never low-passed, causally or not
    np.testing.assert_array_equal(train[0]["beta"], frames[0]["beta"])
    assert not np.allclose(train[0]["ay"], frames[0]["ay"])
    params = search.paper_params("ffnn")
    retrained = causal.retrain_causal("ffnn", params, train, val, lowpass, settings, 0, 2, 4.0)
    network = retrained.network
    assert network.spec.lowpass["mode"] == "causal" and len(retrained.seeds) == 2
    assert retrained.report()["champion_params"] == params
    assert network.spec.uncertainty["fitted_on"] == "validation"
    batch = network.predict(frames[5])
    stepped = predict_causal(network, frames[5])
    np.testing.assert_allclose(stepped["beta_hat"], batch["beta_hat"], atol=1e-6)
    with pytest.raises(ValueError, match="causal low-pass"):
        causal.retrain_causal("ffnn", params, train, val, LowPass(), settings, 0, 1, 4.0)


def _with_clean(root: Path) -> None:
    """The search fixture's frames as the cleaned dataset too (they are unfiltered)."""
    from pipeline.io.canonical import read_dataset, read_manifest

    manifest = read_manifest(root / "data" / "filtered")
    frames = {m.manoeuvre_id: m.data for m in read_dataset(root / "data" / "filtered")}
    write_dataset(root / "data" / "clean", manifest, frames)


def test_the_causal_stage_rebuilds_the_searched_network(tmp_path, monkeypatch) -> None:
    from stages import causal as stage
    from stages import search as search_stage

    _dataset(tmp_path, tyre_forces=False)
    _with_clean(tmp_path)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path / 'mlflow.db'}")
    assert search_stage.main(["rnn"]) == 0 and search_stage.main(["rnn_tyre"]) == 0
    assert stage.main(["rnn"]) == 0
    searched = json.loads((tmp_path / "reports/search/rnn.json").read_text())
    report = json.loads((tmp_path / "reports/causal/rnn.json").read_text())
    assert report["champion_params"] == searched["best"]["params"]
    assert report["protocol"] == "causal" and report["group_delay_s"] > 0
    network = nets.load_network(tmp_path / "models/causal/networks/rnn")
    zero_phase = nets.load_network(tmp_path / "models/networks/rnn")
    assert (
        network.spec.lowpass["mode"] == "causal" and zero_phase.spec.lowpass["mode"] == "zero_phase"
    )
    assert network.spec.inputs == zero_phase.spec.inputs
    frame = pd.read_parquet(tmp_path / "data/clean/m07.parquet")
    assert np.isfinite(network.predict(frame)["beta_hat"]).all()
    # every seed kept, as the search stage keeps its own: evaluate resamples them
    seeds = tmp_path / "models/causal/networks/rnn" / "seeds"
    assert sorted(p.name for p in seeds.iterdir()) == [str(s["index"]) for s in report["seeds"]]
    # without wheel forces the tyre variant is not applicable here either, and says why
    assert stage.main(["rnn_tyre"]) == 0
    marker = json.loads(
        (tmp_path / "models/causal/networks/rnn_tyre" / NOT_APPLICABLE_FILE).read_text()
    )
    assert "wheel-force" in marker["not_applicable"]
    report = json.loads((tmp_path / "reports/causal/rnn_tyre.json").read_text())
    assert report == {"estimator": "rnn_tyre", "not_applicable": marker["not_applicable"]}
    import mlflow  # its run says so too, as every stage's not-applicable run does

    mlflow.set_tracking_uri(f"sqlite:///{tmp_path / 'mlflow.db'}")
    runs = mlflow.search_runs(
        experiment_names=["sideslip-pipeline"], filter_string="tags.stage = 'causal'"
    )
    assert list(runs["tags.not_applicable"].dropna()) == [marker["not_applicable"]]


def _table(names: list[str], scale: dict[str, float], n: int = 12) -> pd.DataFrame:
    """A per-manoeuvre table (evaluate's schema, the KPI columns) with known values."""
    from pipeline.metrics import KPIS

    rng = np.random.default_rng(0)
    base = rng.uniform(0.1, 0.5, size=(n, len(KPIS)))
    rows = []
    for name in names:
        for i in range(n):
            row = {"estimator": name, "manoeuvre_id": f"m{i:02d}", "n": 100, "n_nl": 10}
            row |= {k: base[i, j] * scale.get(name, 1.0) for j, k in enumerate(KPIS)}
            row |= {"n_invalid": 0, "bias": 0.0}
            row |= {"sse": row["rmse"] ** 2 * 100, "sse_nl": row["rmse_nl"] ** 2 * 10}
            rows.append(row)
    return pd.DataFrame(rows)


def test_the_protocol_table_states_a_known_cost_and_a_known_equivalence() -> None:
    from pipeline.reporting import protocol

    zero_phase = _table(["ffnn", "rnn"], {})
    # the causal FFNN 20 % worse on every manoeuvre, the causal RNN the same as its zero-phase
    causal_table = _table(["ffnn", "rnn"], {"ffnn": 1.2})
    # the 8 changes are Holm-adjusted together: the smallest p, 2 / (B + 1), below 0.05 / 8
    summary = protocol.protocol_summary(
        zero_phase, causal_table, ["ffnn", "rnn"], 2000, 0.95, 0, 0.8
    )
    rows = {
        (r["estimator"], r["kpi"]): r for r in protocol.protocol_rows(summary, ["ffnn", "rnn"], 5.0)
    }
    ffnn, rnn = rows[("ffnn", "rmse")], rows[("rnn", "rmse")]
    assert ffnn["change_pct"] == pytest.approx(20.0)
    assert ffnn["change_pct_lo"] == pytest.approx(20.0) and ffnn["verdict"] == "holds"
    assert ffnn["causal_deg"] == pytest.approx(1.2 * ffnn["zero_phase_deg"])
    assert rnn["change_pct"] == pytest.approx(0.0) and rnn["verdict"] == "equivalent"
    payload = protocol.protocol_payload(
        list(rows.values()), 0.25, 12, ["ekf"], kpis=protocol.causal_kpis(summary, ["ffnn"])
    )
    numbers = protocol.CausalNumbers.from_payload(payload)
    # the causal KPI's own interval, from the same resamples as the zero-phase one
    causal_rmse = summary.aggregates["ffnn@causal"]["mean"]["rmse"]
    assert numbers.interval("ffnn", "mean", "rmse") == causal_rmse.as_dict()
    assert numbers.interval("rnn", "mean", "rmse") is None  # only what it was given
    text = protocol.change_markdown(numbers)
    assert "| FFNN | +20.0 [+20.0, +20.0] holds |" in text and "250 ms" in text
    assert "| RNN | +0.0 [" in text and "equivalent" in text
    # below evaluate.min_test_manoeuvres no change is decided, as no claim of the paper is
    few = protocol.protocol_rows(summary, ["ffnn", "rnn"], 5.0, min_manoeuvres=13)
    assert {r["verdict"] for r in few} == {"too few test manoeuvres"}
    # with too few resamples for Holm's first step the costs stay undecided, the unadjusted
    # verdict beside them
    coarse = protocol.protocol_summary(zero_phase, causal_table, ["ffnn", "rnn"], 200, 0.95, 0, 0.8)
    row = protocol.protocol_rows(coarse, ["ffnn", "rnn"], 5.0)[0]
    assert row["unadjusted"] == "holds" and row["p_holm"] > 0.05
    assert row["verdict"] == "not decided (leans causal worse)"
    coarse_table = protocol.change_markdown(
        protocol.CausalNumbers.from_payload(protocol.protocol_payload([row], 0.25, 12, []))
    )
    assert "not decided (leans causal worse) (unadjusted: holds)" in coarse_table
    findings = protocol.protocol_findings(payload)
    assert "decided: ffnn." in findings and "(+20.0 % [+20.0, +20.0]: holds)" in findings
    assert "**rnn**" in findings and "equivalent" in findings
