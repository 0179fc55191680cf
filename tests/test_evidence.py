"""The evidence beyond the reference's KPIs (pipeline/evidence.py): KPIs against the
simulator's noise-free truth, carried as an optional channel nothing but evaluate reads, and
the hybrids' smoothing control."""

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pipeline import evidence, kpi, scoring
from pipeline.clean import CleanConfig, clean_manoeuvre
from pipeline.evaluate.run import evaluate_estimators
from pipeline.io.canonical import content_hash, read_dataset, read_frames, write_dataset
from pipeline.schema import DT, TRUTH, TRUTH_COLUMNS, Manoeuvre
from tests.test_evaluate import evaluate_settings, manoeuvre

NOISE_DEG = 0.1


def truth_manoeuvre(mid: str, n: int, seed: int, ay_peak: float = 6.0) -> Manoeuvre:
    """A manoeuvre whose reference is its truth plus known white noise (NOISE_DEG rms)."""
    m = manoeuvre(mid, "j_turn", n, ay_peak)
    data = m.data.assign(**{TRUTH: m.data["beta"]})
    noise = np.radians(NOISE_DEG) * np.random.default_rng(seed).standard_normal(n)
    data["beta"] = data[TRUTH] + noise
    return Manoeuvre(mid, m.type, m.esc, data)


class Oracle:
    """An estimate equal to the truth, looked up by the frame's length (each manoeuvre has its
    own): the estimator protocol gives it the frame, which must not hold the truth."""

    name = "ekf"
    needs_tyre_forces = False

    def __init__(self, truths: dict[int, np.ndarray]) -> None:
        self.truths = truths
        self.seen: list[set[str]] = []

    def predict(self, frame: pd.DataFrame) -> pd.DataFrame:
        self.seen.append(set(frame.columns))
        beta = self.truths[len(frame)]
        return pd.DataFrame({"beta_hat": beta, "beta_std": np.full(len(frame), 0.01)})


def test_an_exact_estimate_has_zero_truth_rmse_and_the_reference_rmse_is_the_noise():
    manoeuvres = [truth_manoeuvre(f"m{i}", 300 + 10 * i, seed=i) for i in range(4)]
    oracle = Oracle({len(m.data): m.data[TRUTH].to_numpy() for m in manoeuvres})
    stripped, truth = evidence.split_truth(manoeuvres)
    assert truth is not None and all(TRUTH not in m.data.columns for m in stripped)
    scored = scoring.run_estimators({"ekf": oracle}, stripped, 4.0, progress=False)
    assert all(TRUTH not in columns for columns in oracle.seen)
    summary = kpi.summarise(scored.per_manoeuvre, [], [], n_resamples=50, seed=0)
    result = evidence.truth_kpis(scored.predictions, truth, summary.metrics(), 4.0, 50, 0.95, 0)
    assert result is not None
    against_truth = result.summary.metrics()
    assert against_truth["ekf"]["rmse"] == pytest.approx(0.0, abs=1e-12)
    assert against_truth["ekf"]["me"] == pytest.approx(0.0, abs=1e-12)
    # against the reference the exact estimate's error is the reference's noise, exactly
    noise_rms = [
        float(np.sqrt(np.mean(np.degrees(m.data["beta"] - m.data[TRUTH]) ** 2))) for m in manoeuvres
    ]
    assert summary.metrics()["ekf"]["rmse"] == pytest.approx(np.mean(noise_rms), rel=1e-9)
    assert np.mean(noise_rms) == pytest.approx(NOISE_DEG, rel=0.1)
    # the reference itself, scored against the truth, has the same error
    row = against_truth[evidence.REFERENCE_ROW]
    assert row["rmse"] == pytest.approx(np.mean(noise_rms), rel=1e-9)
    # so all of the exact estimate's KPI is the reference's noise
    assert result.noise_share()["ekf"]["rmse"] == pytest.approx(100.0)
    blob = json.loads(json.dumps(result.as_dict()))
    assert blob["available"] and blob["estimators"]["ekf"]["rmse"]["value"] == pytest.approx(0)


def test_evaluate_reports_the_truth_section_and_its_absence(tmp_path):
    from pipeline.estimators.filter_config import FilterConfig
    from pipeline.estimators.filters import save_filter
    from pipeline.estimators.registry import model_path

    for name in ("ekf", "ukf"):
        save_filter(FilterConfig(name=name), model_path(name, tmp_path / "models"))
    settings = evaluate_settings(estimators=["ekf", "ukf"])
    with_truth = [truth_manoeuvre(f"m{i}", 300 + 10 * i, seed=i) for i in range(3)]
    result = evaluate_estimators(with_truth, tmp_path / "models", settings, 7, False)
    # the estimators ran on frames without the truth: their scores are the same without it
    plain = [
        Manoeuvre(m.manoeuvre_id, m.type, m.esc, m.data.drop(columns=[TRUTH])) for m in with_truth
    ]
    without = evaluate_estimators(plain, tmp_path / "models", settings, 7, False)
    assert result.metrics() == without.metrics()
    assert result.truth is not None and without.truth is None
    assert set(result.truth.summary.estimators) == {evidence.REFERENCE_ROW, "ekf", "ukf"}
    tables = result.kpi_tables_markdown()
    assert "## Against the simulator's noise-free beta" in tables
    assert "| optical reference |" in tables
    findings = result.findings_markdown()
    assert "reference's noise" in findings
    details = json.loads(json.dumps(result.details([])))
    assert details["truth"]["available"] is True
    assert set(details["truth"]["reference_noise_pct"]) == {"ekf", "ukf"}
    # a user's own logs: no truth, said so, nothing breaks
    assert without.details([])["truth"]["available"] is False
    assert "Not available: the data carries no noise-free beta" in without.kpi_tables_markdown()
    assert "Not available" in without.findings_markdown()
    # the powered test campaign gets its own truth section
    result.powered = evaluate_estimators(
        with_truth[:2], tmp_path / "models", settings, 7, False, draw_plots=False
    )
    assert result.details([])["truth"]["powered_test"]["available"] is True
    assert "Powered test campaign (2 manoeuvres):" in result.kpi_tables_markdown()
    # metrics.json's schema is unchanged: the truth is not in it
    assert set(result.metrics()) == {"ekf", "ukf"}


def test_only_clean_and_evaluate_read_the_truth(tmp_path):
    m = truth_manoeuvre("a", 200, seed=0)
    frames = {"a": m.data}
    manifest = pd.DataFrame(
        {"manoeuvre_id": ["a"], "type": ["j_turn"], "esc": [None], "source_file": ["a.csv"]}
    )
    write_dataset(tmp_path, manifest, frames)
    assert TRUTH not in read_frames(tmp_path)["a"].columns
    assert TRUTH not in read_dataset(tmp_path)[0].data.columns
    assert TRUTH in read_frames(tmp_path, truth=True)["a"].columns
    assert TRUTH in read_dataset(tmp_path, truth=True)[0].data.columns
    # a manoeuvre hashes the same with or without its truth
    assert content_hash(m.data) == content_hash(m.data.drop(columns=[TRUTH]))


def test_no_estimator_input_is_the_truth():
    from pipeline.estimators import hybrids, networks

    for input_set in networks.INPUT_SETS.values():
        assert not set(input_set) & set(TRUTH_COLUMNS)
    for variant in hybrids.COMBINATIONS.values():
        assert not set(variant.features) & set(TRUTH_COLUMNS)


def test_clean_carries_the_truth_without_cleaning_it():
    m = truth_manoeuvre("a", 400, seed=1)
    frame = m.data.copy()
    frame.loc[:49, "vx"] = 1.0  # below vx_min: cut
    frame.loc[300, "ay"] += 50.0  # a spike: interpolated
    with_truth = frame.copy()
    with_truth.loc[200:260, TRUTH] = np.nan  # a hole in the truth must decide nothing
    cfg = CleanConfig()
    [out], report = clean_manoeuvre(with_truth, cfg)
    [ref], ref_report = clean_manoeuvre(frame.drop(columns=[TRUTH]), cfg)
    pd.testing.assert_frame_equal(out.drop(columns=[TRUTH]), ref)
    assert report.to_dict() == ref_report.to_dict()
    # the rows kept are the truth's rows, untouched (the hole stays a hole)
    expected = with_truth[TRUTH].to_numpy()[50:]
    np.testing.assert_array_equal(out[TRUTH].to_numpy(), expected)


def test_ingest_puts_the_simulators_truth_on_the_logs_grid(tmp_path):
    """A log whose channels start 0.37 s into the simulation: the canonical time starts at
    zero, the truth (on the log's time) must land on the same instants."""
    from pipeline.ingest import DataSettings, IngestSettings, ingest_campaign
    from tests.logfactory import canonical_manoeuvre, write_catalogue, write_channel_map, write_log

    log_dir = tmp_path / "logs"
    (log_dir / "truth").mkdir(parents=True)
    frame = canonical_manoeuvre(n=600, tyre=False)

    def true_beta(t: np.ndarray) -> np.ndarray:
        return 0.03 * np.sin(2 * np.pi * 0.7 * t)

    t_model = np.arange(1000) * DT  # the simulation, from its start
    start = 37  # the logger's first common instant
    log = frame.copy()
    log["t"] = t_model[start : start + len(frame)]
    noise = np.radians(NOISE_DEG) * np.random.default_rng(0).standard_normal(len(frame))
    log["beta"] = true_beta(log["t"].to_numpy()) + noise
    write_log(log, log_dir / "a.mf4", "mf4")
    write_log(frame, log_dir / "b.mf4", "mf4")  # no truth file: a log of the user's own
    pd.DataFrame({"t": t_model, "beta": true_beta(t_model), "vx": 20.0}).to_parquet(
        log_dir / "truth" / "a.parquet"
    )
    write_catalogue(log_dir, [("a.mf4", "a", "j_turn", ""), ("b.mf4", "b", "j_turn", "")])
    cmap = write_channel_map(tmp_path / "map.yaml", tyre=False)
    data = DataSettings([], str(log_dir), str(cmap), "catalogue.csv")
    result = ingest_campaign(data, IngestSettings(100.0, False, "fail", 1), CleanConfig())
    a = result.frames["a"]
    assert a["t"].iloc[0] == 0.0
    expected = true_beta(a["t"].to_numpy() + log["t"].iloc[0])
    np.testing.assert_allclose(a[TRUTH].to_numpy(), expected, atol=1e-9)
    residual = np.degrees(a["beta"] - a[TRUTH])
    assert float(np.sqrt(np.mean(residual**2))) == pytest.approx(NOISE_DEG, rel=0.15)
    assert TRUTH not in result.frames["b"].columns
    assert result.report()["n_with_truth"] == 1
    assert result.report()["files"]["a.mf4"]["truth"] == "a.parquet"


def test_fusion_lowpass_is_the_steady_state_random_walk_filter():
    q, r = 1e-4, 1e-2
    n = 400
    z = np.ones(n)
    z[0] = 0.0
    y, gain = evidence.fusion_lowpass(z, np.full(n, q), np.full(n, r))
    p = (q + math.sqrt(q * q + 4 * q * r)) / 2
    k = p / (p + r)
    assert gain[-1] == pytest.approx(k, rel=1e-9)
    # a first-order low-pass: the step's error shrinks by (1 - K) per sample once settled
    err = 1.0 - y
    assert err[61] / err[60] == pytest.approx(1 - k, rel=1e-6)
    assert evidence.cutoff_hz(k) == pytest.approx(-math.log(1 - k) / (2 * math.pi * DT))
    assert math.isnan(evidence.cutoff_hz(0.0))
    # a missing measurement holds the estimate, the filter goes on after it
    z2 = np.array([np.nan, 1.0, np.nan, 3.0])
    y2, _ = evidence.fusion_lowpass(z2, np.full(4, q), np.full(4, r))
    assert math.isnan(y2[0]) and y2[1] == 1.0 and y2[2] == 1.0 and 1.0 < y2[3] < 3.0


class FakeUKF:
    """The fused candidate's UKF as far as the control needs it: its tuned noises, and a
    'fusion' that returns the pseudo-measurement shifted by a known offset."""

    def __init__(self, offset_deg: float) -> None:
        from pipeline.estimators.filter_config import FilterConfig

        self.config = FilterConfig(name="ukf_tyre", sigma_vy=1e-3, pseudo_beta_scale=0.02)
        self.offset = np.radians(offset_deg)

    def predict(self, frame, beta_pseudo, beta_pseudo_std):
        return pd.DataFrame({"beta_hat": np.asarray(beta_pseudo) + self.offset})


class FakeCandidate:
    def __init__(self, network: str, offset_deg: float) -> None:
        self.network = type("Net", (), {"name": network})()
        self.ukf = FakeUKF(offset_deg)


class NoisyNetwork:
    """A network estimate: the truth plus white noise, which the low-pass partly removes."""

    needs_tyre_forces = True

    def __init__(self, name: str, truths: dict[int, np.ndarray], sigma_deg: float) -> None:
        self.name = name
        self.truths = truths
        self.sigma = np.radians(sigma_deg)

    def predict(self, frame: pd.DataFrame) -> pd.DataFrame:
        n = len(frame)
        noise = self.sigma * np.random.default_rng(n).standard_normal(n)
        return pd.DataFrame({"beta_hat": self.truths[n] + noise, "beta_std": np.full(n, 0.01)})


def test_the_smoothing_control_sits_beside_the_hybrid_with_a_verdict():
    manoeuvres = [truth_manoeuvre(f"m{i}", 300 + 10 * i, seed=i) for i in range(12)]
    stripped, _ = evidence.split_truth(manoeuvres)
    refs = {len(m.data): m.data["beta"].to_numpy() for m in stripped}
    network = NoisyNetwork("ffnn_tyre", refs, 0.3)
    # the shipped hybrid: the network itself, no better than its smoothed self
    hybrid = NoisyNetwork("hybrid_tyre", refs, 0.3)
    scored = scoring.run_estimators(
        {"ffnn_tyre": network, "hybrid_tyre": hybrid}, stripped, 4.0, progress=False
    )
    result = evidence.hybrid_controls(
        {"hybrid_tyre": FakeCandidate("ffnn_tyre", 1.0), "hybrid": None},
        scored.per_manoeuvre,
        scored.predictions,
        stripped,
        ay_threshold=4.0,
        # findings.md adjusts the controls' 8 decisions (Holm): the smallest p, 2 / (B + 1),
        # must lie below 0.05 / 8
        n_resamples=2000,
        confidence=0.95,
        seed=0,
        min_manoeuvres=10,
        margin_pct=5.0,
        shipped={"hybrid_tyre": "ukf_informed_network"},
    )
    assert "no network-informed UKF" in result.skipped["hybrid"]
    setting = result.settings["hybrid_tyre"]
    assert setting["control"] == "FFNN Tyre + low-pass"
    assert 0 < setting["median_gain"] < 1 and setting["median_cutoff_hz"] > 0
    # the control smooths at the fused filter's measured bandwidth where there is one
    if np.isfinite(setting["measured"]["cutoff_hz"]):
        assert setting["median_cutoff_hz"] == pytest.approx(setting["measured"]["cutoff_hz"])
        assert "measured step response" in setting["bandwidth_from"]
    else:
        assert setting["median_gain"] == setting["scalar_random_walk"]["median_gain"]
    means = result.summary.metrics()
    control = means["FFNN Tyre + low-pass"]["rmse"]
    # smoothing white noise lowers its RMSE: the unsmoothed hybrid loses to the control
    assert control < means["hybrid_tyre"]["rmse"]
    # the fake fusion adds a 1 deg offset: clearly worse than the control
    assert means["Hybrid Tyre network-informed UKF"]["rmse"] > 0.9
    verdicts = {v["source"]: v["overall"] for v in result.verdicts}
    assert verdicts[evidence.control_contrast("hybrid_tyre")] == "reversed"
    assert verdicts[evidence.fused_contrast("hybrid_tyre")] == "reversed"
    json.dumps(result.as_dict())

    # Table 3 shows the control, findings.md the verdict
    from pipeline.reporting import findings, hybrid_tables

    summary = kpi.summarise(scored.per_manoeuvre, n_resamples=50, seed=0)
    table = hybrid_tables.hybrid_table(summary, result)
    assert "FFNN Tyre + low-pass" in table.splitlines()[0]
    diff = hybrid_tables.hybrid_difference_table(summary, result)
    assert "| Hybrid Tyre - FFNN Tyre + low-pass |" in diff
    text = findings.control_findings(result, None, 13)
    assert any("Hybrid Tyre adds more than smoothing its network: **reversed**" in t for t in text)


def test_too_few_manoeuvres_leave_the_control_undecided():
    manoeuvres = [truth_manoeuvre(f"m{i}", 300 + 10 * i, seed=i) for i in range(3)]
    stripped, _ = evidence.split_truth(manoeuvres)
    refs = {len(m.data): m.data["beta"].to_numpy() for m in stripped}
    scored = scoring.run_estimators(
        {
            "ffnn_tyre": NoisyNetwork("ffnn_tyre", refs, 0.3),
            "hybrid_tyre": NoisyNetwork("hybrid_tyre", refs, 0.1),
        },
        stripped,
        4.0,
        progress=False,
    )
    result = evidence.hybrid_controls(
        {"hybrid_tyre": FakeCandidate("ffnn_tyre", 0.0)},
        scored.per_manoeuvre,
        scored.predictions,
        stripped,
        ay_threshold=4.0,
        n_resamples=50,
        confidence=0.95,
        seed=0,
        min_manoeuvres=10,
        margin_pct=5.0,
    )
    assert {v["overall"] for v in result.verdicts} == {"too few test manoeuvres"}


def test_fused_candidates_are_read_from_the_hybrid_folder(tmp_path: Path):
    folder = tmp_path / "hybrids" / "hybrid"
    folder.mkdir(parents=True)
    (folder / "hybrid.json").write_text(
        json.dumps({"estimator": "hybrid", "choice": "x", "candidates": ["ukf_informed_network"]})
    )
    assert evidence.fused_candidates(["hybrid", "hybrid_tyre"], tmp_path) == {
        "hybrid": None,
        "hybrid_tyre": None,
    }


def test_the_truth_is_nan_where_the_simulation_does_not_reach():
    from pipeline.ingest import truth_on_grid
    from pipeline.schema import DataError

    table = pd.DataFrame({"t": [0.0, 0.01, 0.02], "beta": [0.0, 1.0, 2.0]})
    out = truth_on_grid(table, np.array([-0.01, 0.0, 0.015, 0.02, 0.03]))
    assert np.isnan(out[0]) and np.isnan(out[-1])
    np.testing.assert_allclose(out[1:4], [0.0, 1.5, 2.0])
    with pytest.raises(DataError, match="needs columns"):
        truth_on_grid(table.rename(columns={"beta": "b"}), np.zeros(1))


def test_step_response_recovers_a_first_order_low_pass():
    k, n, start, step = 0.05, 2000, 500, 1e-3
    u = np.where(np.arange(n) >= start, step, 0.0)
    y = np.zeros(n)
    for i in range(1, n):
        y[i] = y[i - 1] + k * (0.8 * u[i] - y[i - 1])  # DC gain 0.8
    gain, f = evidence.step_response(np.zeros(n), y, start, step)
    assert gain == pytest.approx(0.8, rel=1e-6)
    assert f == pytest.approx(evidence.cutoff_hz(k), rel=0.05)
    assert math.isnan(evidence.step_response(np.zeros(n), np.zeros(n), start, step)[1])


def test_the_first_order_control_has_the_cutoff_it_was_given():
    for cutoff in (0.5, 2.27, 10.0):
        gain = evidence.gain_for_cutoff(cutoff)
        assert evidence.cutoff_hz(gain) == pytest.approx(cutoff)
        z = np.r_[np.zeros(100), np.ones(2000)]
        y = evidence.first_order(z, gain)
        dc, measured = evidence.step_response(np.zeros_like(z), y, 100, 1.0)
        assert dc == pytest.approx(1.0, abs=1e-6)
        # the step response's 63.2 % time is quantised up to the next sample
        tau = 1.0 / (2 * np.pi * cutoff * 0.01)  # samples
        assert 1.0 / (2 * np.pi * (tau + 1) * 0.01) - 1e-9 <= measured <= cutoff + 1e-9
    z = np.array([np.nan, 1.0, np.nan, 3.0])
    np.testing.assert_allclose(evidence.first_order(z, 0.5), [np.nan, 1.0, 1.0, 2.0])
    np.testing.assert_array_equal(evidence.first_order(z, float("nan")), z)
