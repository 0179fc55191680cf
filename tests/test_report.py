import numpy as np
import pandas as pd
import pytest

from pipeline import consistency, kpi, scoring
from pipeline.evaluate.result import EvaluationResult
from pipeline.evaluate.settings import EvaluateSettings
from pipeline.reporting import claims, figures, findings, tables
from pipeline.reporting.write import write_figures
from pipeline.schema import DT, WHEEL_FORCES, Manoeuvre
from tests.repo_params import repo_section

# per-estimator error scale: the paper's ordering within each table (ukf_tyre, ffnn_tyre best)
SCALE = {
    "ekf": 1.0,
    "ekf_tyre": 0.9,
    "ukf": 0.92,
    "ukf_tyre": 0.8,
    "ffnn": 0.85,
    "ffnn_tyre": 0.4,
    "rnn": 0.88,
    "rnn_tyre": 0.45,
}


# enough resamples for a Holm-adjusted verdict over the report's decisions (params.yaml's)
HOLM_RESAMPLES = 10000


class ScaledErrorEstimator:
    """Test double: error = scale * a fixed per-manoeuvre error pattern (deg)."""

    def __init__(self, name: str, scale: float) -> None:
        self.name = name
        self.scale = scale
        self.needs_tyre_forces = name.endswith("_tyre")

    def predict(self, frame: pd.DataFrame) -> pd.DataFrame:
        n = len(frame)
        pattern = 0.5 * np.sin(np.arange(n) / 7.0) + 0.3 * frame["ay"].to_numpy() / 6.0
        out = pd.DataFrame(
            {
                "beta_hat": frame["beta"].to_numpy() + np.radians(self.scale * pattern),
                "beta_std": np.full(n, np.nan),
            }
        )
        if self.name.startswith(("ekf", "ukf")):
            fy_front = frame["fy_fl"].to_numpy() + frame["fy_fr"].to_numpy()
            out["fy_front_hat"] = fy_front * (1 - 0.1 * self.scale)
            out["adapt_front"] = (np.abs(frame["ay"].to_numpy()) > 5.0).astype(float)
        return out


def manoeuvre(manoeuvre_id: str, type_: str, beta_peak: float, n: int = 250) -> Manoeuvre:
    shape = np.sin(np.pi * np.arange(n) / (n - 1))
    data = {
        "t": np.arange(n) * DT,
        "vx": np.full(n, 20.0),
        "ax": np.zeros(n),
        "ay": 7.0 * shape,
        "yaw_rate": 0.3 * shape,
        "delta": 0.05 * shape,
        **{c: 1500.0 * shape for c in WHEEL_FORCES},
        "beta": np.radians(beta_peak) * shape,
    }
    return Manoeuvre(manoeuvre_id, type_, True, pd.DataFrame(data))


@pytest.fixture(scope="module")
def evaluated():
    manoeuvres = [
        manoeuvre("jt_small", "j_turn", 2.0),
        manoeuvre("jt_limit", "j_turn", 6.0),
        manoeuvre("sl", "slalom", 3.0, n=300),
        manoeuvre("sk", "skidpad", 1.0),
        manoeuvre("lap", "track_lap", 4.0, n=400),
    ]
    estimators = {n: ScaledErrorEstimator(n, s) for n, s in SCALE.items()}
    result = scoring.run_estimators(estimators, manoeuvres, 4.0, progress=False)
    # findings.md's headline verdicts are Holm-adjusted over ~50 decisions: the smallest
    # bootstrap p, 2 / (B + 1), must be below 0.05 / 50
    summary = kpi.summarise(result.per_manoeuvre, n_resamples=HOLM_RESAMPLES, seed=0)
    return manoeuvres, result, summary


def test_tables_bold_the_best_of_each_row_and_show_intervals(evaluated):
    _, _, summary = evaluated
    text = tables.kpi_tables_markdown(summary, 4.0, skipped={})
    table1 = text.split("## Table 1")[1].split("## Table 2")[0]
    rmse_row = next(line for line in table1.splitlines() if line.startswith("| RMSE |"))
    cells = [c.strip() for c in rmse_row.strip("|").split("|")][1:]
    assert len(cells) == 4
    # ukf_tyre (4th column) has the smallest errors of the model-based estimators
    assert cells[3].startswith("**") and not any(c.startswith("**") for c in cells[:3])
    value = summary.aggregates["ukf_tyre"]["mean"]["rmse"]
    assert f"**{value.value:.3f}** [{value.lo:.3f}, {value.hi:.3f}]" == cells[3]
    table2 = text.split("## Table 2")[1].split("## Pooled")[0]
    rmse_row = next(line for line in table2.splitlines() if line.startswith("| RMSE |"))
    assert rmse_row.split("|")[3].strip().startswith("**")  # FFNN Tyre


def test_a_skipped_estimator_shows_as_not_available(evaluated):
    _, result, _ = evaluated
    table = result.per_manoeuvre[~result.per_manoeuvre["estimator"].str.endswith("_tyre")]
    summary = kpi.summarise(table, n_resamples=50, seed=0)
    skipped = {n: "the test data has no tyre forces" for n in SCALE if n.endswith("_tyre")}
    text = tables.kpi_tables_markdown(summary, 4.0, skipped=skipped)
    assert "n/a*" in text and "EKF Tyre: the test data has no tyre forces" in text
    text = findings.findings_markdown(summary, skipped)
    assert "Tyre forces improve the EKF: **not evaluated**" in text


def test_findings_verdicts_follow_the_sign_and_the_interval(evaluated):
    _, _, summary = evaluated
    results = {(r["claim"], r["source"]): r for r in claims.check_claims(summary)}
    ukf = results[("UKF outperforms EKF on all four KPIs", "ukf vs ekf")]
    # ukf's error is exactly 0.92 x ekf's on every sample: an 8 % gain in every resample
    assert ukf["overall"] == "holds"
    for row in ukf["kpis"]:
        assert row["pct"]["value"] == pytest.approx(8.0)
    rnn = results[
        ("IMU only: the RNN is better than the FFNN in the non-linear range", "rnn vs ffnn")
    ]
    # rnn's errors are 0.88 / 0.85 of ffnn's: 3.5 % larger, inside the 5 % margin ...
    assert rnn["overall"] == "equivalent"
    # ... and outside a 1 % one
    strict = claims.check_claims(summary, margin_pct=1.0)
    rnn = next(r for r in strict if r["source"] == "rnn vs ffnn" and "non-linear" in r["claim"])
    assert all(r["verdict"] == "reversed" for r in rnn["kpis"])
    # the paper's own figures, recomputed from its Tables: UKF vs EKF RMSE_nl is 12.1 %
    nl = next(r for r in ukf["kpis"] if r["kpi"] == "rmse_nl")
    assert nl["paper_pct"] == pytest.approx(100 * (0.563 - 0.490) / 0.563)
    text = findings.findings_markdown(summary)
    assert "## 1. UKF outperforms EKF on all four KPIs: **holds**" in text


def test_verdicts_need_an_interval_that_decides():
    close = claims.Claim("c", "x", ("rmse",), "close")
    assert claims.verdict(close, {"value": 1.0, "lo": -2.0, "hi": 3.0}) == "holds"
    assert claims.verdict(close, {"value": 1.0, "lo": -9.0, "hi": 9.0}) == (
        "not decided (point estimate within +-5 %)"
    )
    assert claims.verdict(close, {"value": 9.0, "lo": 6.0, "hi": 12.0}) == "reversed"
    better = claims.Claim("b", "x", ("rmse",), "better")
    # the point estimate alone decides nothing
    assert claims.verdict(better, {"value": 2.0, "lo": -9.0, "hi": 14.0}) == (
        "not decided (leans the paper's direction)"
    )
    assert claims.verdict(better, {"value": -6.0, "lo": -12.0, "hi": 1.0}) == (
        "not decided (leans against the paper)"
    )
    assert claims.verdict(better, {"value": 8.0, "lo": 6.0, "hi": 10.0}) == "holds"
    assert claims.verdict(better, {"value": -8.0, "lo": -10.0, "hi": -6.0}) == "reversed"
    # within the margin: equivalent, even when the interval excludes zero (UKF vs EKF, +0.0 %)
    assert claims.verdict(better, {"value": 0.01, "lo": 0.001, "hi": 0.02}) == "equivalent"
    assert claims.verdict(better, {"value": 2.0, "lo": -1.0, "hi": 4.0}) == "equivalent"
    assert claims.verdict(better, {"value": 2.0, "lo": -1.0, "hi": 4.0}, margin_pct=1.0) == (
        "not decided (leans the paper's direction)"
    )
    worse = claims.Claim("w", "x", ("rmse",), "worse")
    assert claims.verdict(worse, {"value": -8.0, "lo": -10.0, "hi": -6.0}) == "holds"
    nan = {"value": float("nan"), "lo": float("nan"), "hi": float("nan")}
    assert claims.verdict(better, nan).startswith("not decided")


def test_overall_verdict_names_the_kpis_of_each_word():
    assert claims._overall(["holds", "holds"], ("rmse", "me")) == "holds"
    mixed = claims._overall(
        ["holds", "not decided (leans against the paper)", "equivalent", "holds"],
        ("rmse", "rmse_nl", "me", "me_nl"),
    )
    assert mixed == "holds on rmse, me_nl; equivalent on me; not decided on rmse_nl"


def test_minimum_detectable_difference_scales_with_the_spread(evaluated):
    _, _, summary = evaluated
    power = kpi.power_table(summary, 0.8)
    ukf = power["contrasts"]["ukf vs ekf"]
    assert ukf["n"] == len(summary.manoeuvres)
    # ukf is 0.92 x ekf on every sample: every resample gives 8 %, nothing to detect
    assert ukf["mde_pct"]["rmse"] == pytest.approx(0.0, abs=1e-9)
    # the oracle: (z_0.975 + z_0.8) x the bootstrap standard error
    reps = np.array([1.0, 3.0, 5.0, 7.0])
    assert kpi.minimum_detectable(reps, 1.959964 + 0.841621) == pytest.approx(
        2.801585 * np.std(reps, ddof=1), rel=1e-6
    )


def test_error_histogram_has_quarter_degree_bins_with_an_edge_at_zero():
    p = pd.DataFrame({"beta": np.zeros(5), "beta_hat": np.radians([-0.3, -0.1, 0.1, 0.2, 0.6])})
    hist = figures.error_histogram({"ekf": {"m": p}}, bin_width=0.25)
    assert np.allclose(hist["bin_hi"] - hist["bin_lo"], 0.25)
    assert hist["bin_lo"].iloc[0] == pytest.approx(-0.5)
    assert 0.0 in set(np.round(hist["bin_lo"], 12))
    counts = dict(zip(np.round(hist["bin_lo"], 3), hist["ekf"], strict=True))
    assert counts == {-0.5: 1, -0.25: 1, 0.0: 2, 0.25: 0, 0.5: 1}


def test_write_plots_picks_the_limit_j_turn_and_writes_every_figure(evaluated, tmp_path):
    manoeuvres, result, _ = evaluated
    plots = figures.plot_set(result.predictions, manoeuvres)
    write_figures(plots.outputs, tmp_path)
    assert plots.manoeuvres == {
        "jturn": "jt_limit",
        "slalom": "sl",
        "track_lap": "lap",
        "skidpad": "sk",
    }
    for name in ("fig4", "fig5", "fig6", "fig7", "fig8", "fig9", "fig10"):
        assert (tmp_path / f"{name}.png").stat().st_size > 1000
    jturn = pd.read_csv(tmp_path / "jturn_limit.csv")
    assert list(jturn.columns) == ["t", "beta", *SCALE]
    assert jturn["beta"].max() == pytest.approx(6.0, rel=1e-3)
    hist = pd.read_csv(tmp_path / "error_hist.csv")
    assert hist["ekf"].sum() == sum(len(m.data) for m in manoeuvres)
    force = pd.read_csv(tmp_path / "skidpad_front_force.csv")
    assert {"fy_front", "fy_front_ekf", "adapt_front_ekf_tyre", "ay"} <= set(force.columns)
    # the estimate is (1 - 0.1 scale) x measured: its RMS mismatch is 0.1 scale x RMS force
    rms = np.sqrt(np.mean(force["fy_front"] ** 2))
    assert plots.front_force_rms_n["ekf"] == pytest.approx(0.1 * rms)


def test_write_plots_without_such_manoeuvres_reports_what_is_missing(evaluated, tmp_path):
    manoeuvres, result, _ = evaluated
    only = [m for m in manoeuvres if m.type == "slalom"]
    predictions = {n: {"sl": by_id["sl"]} for n, by_id in result.predictions.items()}
    plots = figures.plot_set(predictions, only)
    write_figures(plots.outputs, tmp_path)
    assert set(plots.missing) == {"jturn", "track_lap", "skidpad"}
    assert not (tmp_path / "fig5.png").exists()
    assert (tmp_path / "fig10.png").exists()


class WithStd(ScaledErrorEstimator):
    """A test double that states a standard deviation `std_scale` times its error pattern's."""

    def __init__(self, name: str, scale: float, std_deg: float) -> None:
        super().__init__(name, scale)
        self.std_deg = std_deg

    def predict(self, frame: pd.DataFrame) -> pd.DataFrame:
        out = super().predict(frame)
        out["beta_std"] = np.radians(self.std_deg)
        return out


def test_table3_sets_each_hybrid_against_the_best_others_and_the_interval_table():
    manoeuvres = [manoeuvre(f"m{i}", "j_turn", 2.0 + i, n=200 + 10 * i) for i in range(6)]
    estimators = {n: ScaledErrorEstimator(n, s) for n, s in SCALE.items()}
    # hybrid: clearly the best IMU-only estimator; hybrid_tyre: worse than FFNN Tyre
    estimators["hybrid"] = WithStd("hybrid", 0.3, std_deg=1.0)
    estimators["hybrid_tyre"] = WithStd("hybrid_tyre", 0.6, std_deg=0.01)
    result = scoring.run_estimators(estimators, manoeuvres, 4.0, progress=False)
    summary = kpi.summarise(result.per_manoeuvre, n_resamples=HOLM_RESAMPLES, seed=0)
    uncertainty = consistency.summarise_uncertainty(result.per_manoeuvre, n_resamples=200, seed=0)
    text = tables.kpi_tables_markdown(summary, 4.0, {}, None, uncertainty)
    table3 = text.split("## Table 3")[1].split("## Uncertainty")[0]
    rmse_row = next(line for line in table3.splitlines() if line.startswith("| RMSE |"))
    cells = [c.strip() for c in rmse_row.strip("|").split("|")][1:]
    assert len(cells) == 6  # hybrid, best MB, best DD, hybrid tyre, best MB tyre, best DD tyre
    assert "(UKF)" in cells[1] and "(FFNN)" in cells[2]
    assert "(UKF Tyre)" in cells[4] and "(FFNN Tyre)" in cells[5]
    diff_rows = [line for line in table3.splitlines() if "- best other" in line]
    assert len(diff_rows) == 2
    # the hybrid's difference is negative everywhere and excludes zero (bold); the tyre
    # hybrid's is positive (FFNN Tyre, scale 0.4, beats it)
    assert diff_rows[0].count("**") == 8 and "vs FFNN Tyre" in diff_rows[0]
    assert "**" not in diff_rows[1] and "| +" in diff_rows[1]
    table_u = text.split("## Uncertainty")[1].split("## Pooled")[0]
    assert "| EKF | none |" in table_u
    hybrid_row = next(line for line in table_u.splitlines() if line.startswith("| Hybrid |"))
    tyre_row = next(line for line in table_u.splitlines() if line.startswith("| Hybrid Tyre |"))
    assert hybrid_row.endswith("underconfident |") and tyre_row.endswith("overconfident |")
    text = findings.findings_markdown(summary, {}, (), uncertainty)
    assert "Hybrid beats every other estimator on all four KPIs: **holds**" in text
    assert "Hybrid Tyre beats every other estimator on all four KPIs: **reversed**" in text
    assert (
        "# Uncertainty" in text
        and "Hybrid Tyre (network or fused covariance, calibrated on val)" in text
    )


def test_the_texts_say_the_threshold_and_confidence_they_were_given(evaluated):
    """kpi_tables.md names evaluate.ay_nl, findings.md evaluate.interval_confidence."""
    _, _, summary = evaluated
    text = tables.kpi_tables_markdown(summary, 3.5, {}, 4, None, 0.95)
    assert "4 of them with samples at |ay| >= 3.5 m/s^2" in text
    assert "|ay| >= 4 m/s^2" in tables.kpi_tables_markdown(summary, 4.0, {}, 4)
    interval = {"value": 0.9, "lo": 0.8, "hi": 1.0}
    entry = dict.fromkeys(("coverage", "mean_width", "anees"), interval)
    entry |= {"available": True, "anees_bounds": [0.5, 1.5], "consistency": "consistent"}
    entry |= {"anees_dof": 200.0}
    uncertainty = {"ekf": entry}
    text = findings.findings_markdown(summary, {}, (), uncertainty, interval_confidence=0.9)
    assert "EKF (covariance, calibrated on val): its 90 % interval covers 90.0 %" in text


# --- the deployable (causal) protocol's numbers in the same tables -------------------------

FILTERS = ("ekf", "ekf_tyre", "ukf", "ukf_tyre")
# the causal protocol's error scale against the zero-phase one: the FFNN 10 % worse, the RNN
# 10 % better (so that the causal RNN is the best IMU-only network), the hybrid 20 % worse
CAUSAL_FACTOR = {"ffnn": 1.1, "ffnn_tyre": 1.1, "rnn": 0.9, "rnn_tyre": 1.1}
CAUSAL_FACTOR |= {"hybrid": 1.2, "hybrid_tyre": 1.1}


def _cells(text: str, title: str) -> list[str]:
    """The cells after the first column of the row `| title |` (exactly one such row)."""
    rows = [line for line in text.splitlines() if line.startswith(f"| {title} |")]
    assert len(rows) == 1, (title, rows)
    return [c.strip() for c in rows[0].strip("|").split("|")][1:]


def _iv(summary: kpi.KpiSummary, name: str, kpi_name: str, agg: str = "mean") -> str:
    iv = summary.aggregates[name][agg][kpi_name]
    return f"{iv.value:.3f} [{iv.lo:.3f}, {iv.hi:.3f}]"


def _bold(cell: str) -> str:
    """A cell as the best of its row shows it: its value in bold."""
    value, _, interval = cell.partition(" ")
    return f"**{value}** {interval}"


def _section(text: str, start: str, end: str) -> str:
    return text.split(start)[1].split(end)[0]


@pytest.fixture(scope="module")
def two_protocols():
    """The zero-phase summary, the causal run's summary and the causal protocol.json
    payload (through JSON, as evaluate reads it), from two scorings of the same manoeuvres."""
    import json

    from pipeline.reporting import protocol
    from pipeline.reporting.write import json_safe

    manoeuvres = [manoeuvre(f"m{i}", "j_turn", 2.0 + i, n=200 + 10 * i) for i in range(6)]
    scale = {**SCALE, "hybrid": 0.3, "hybrid_tyre": 0.6}
    causal_scale = {n: s * CAUSAL_FACTOR.get(n, 1.0) for n, s in scale.items()}
    zero_phase, causal = (
        scoring.run_estimators(
            {n: ScaledErrorEstimator(n, s) for n, s in scales.items()},
            manoeuvres,
            4.0,
            progress=False,
        ).per_manoeuvre
        for scales in (scale, causal_scale)
    )
    summary = kpi.summarise(zero_phase, n_resamples=200, seed=0)
    causal_summary = kpi.summarise(causal, n_resamples=200, seed=0)
    rebuilt = [n for n in scale if n not in FILTERS]
    paired = protocol.protocol_summary(zero_phase, causal, rebuilt, 200, 0.95, 0, 0.8)
    payload = protocol.protocol_payload(
        protocol.protocol_rows(paired, rebuilt, 5.0),
        0.25,
        len(manoeuvres),
        FILTERS,
        kpis=protocol.causal_kpis(paired, rebuilt),
        contrasts=protocol.hybrid_contrasts(causal_summary),
    )
    payload = json.loads(json.dumps(json_safe(payload)))
    return summary, causal_summary, payload, zero_phase


def test_tables_2_and_3_carry_each_network_and_hybrid_under_both_protocols(two_protocols):
    from pipeline.reporting.protocol import CausalNumbers

    summary, causal, payload, _ = two_protocols
    text = tables.kpi_tables_markdown(summary, 4.0, {}, causal=CausalNumbers.from_payload(payload))
    # Table 1: one row per KPI, the filters' numbers, stated to hold under both protocols
    table1 = _section(text, "## Table 1", "## Table 2")
    assert "hold under both protocols" in table1 and "causal |" not in table1
    assert _cells(table1, "RMSE")[0] == _iv(summary, "ekf", "rmse")
    # Table 2: a zero-phase row (evaluate's) and a causal row (protocol.json's) per KPI; the
    # causal intervals are the causal run's own (the same resamples)
    table2 = _section(text, "## Table 2", "## Table 3")
    assert "the zero-phase row is the paper's" in table2
    for k, title in (("rmse", "RMSE"), ("me_nl", "ME_nl")):
        zp, ca = _cells(table2, f"{title}, zero-phase"), _cells(table2, f"{title}, causal")
        assert zp[0] == _iv(summary, "ffnn", k) and ca[0] == _iv(causal, "ffnn", k)
        assert zp[2] == _iv(summary, "rnn", k) and ca[2] == _iv(causal, "rnn", k)
        # FFNN Tyre the best of both rows, each row bold on its own value
        assert zp[1] == _bold(_iv(summary, "ffnn_tyre", k))
        assert ca[1] == _bold(_iv(causal, "ffnn_tyre", k))
    # Table 3: the hybrids' causal numbers, the filters the same in both rows, the best
    # data-driven chosen among the causal networks (the causal RNN beats the causal FFNN)
    table3 = _section(text, "## Table 3", "## The deployable protocol's cost")
    zp, ca = _cells(table3, "RMSE, zero-phase"), _cells(table3, "RMSE, causal")
    assert zp[0] == _iv(summary, "hybrid", "rmse") and ca[0] == _iv(causal, "hybrid", "rmse")
    assert zp[1] == ca[1] == f"{_iv(summary, 'ukf', 'rmse')} (UKF)"
    assert zp[2] == f"{_iv(summary, 'ffnn', 'rmse')} (FFNN)"
    assert ca[2] == f"{_iv(causal, 'rnn', 'rmse')} (RNN)"
    assert ca[3] == _iv(causal, "hybrid_tyre", "rmse")
    # the difference from the best other under each protocol
    diff = causal.contrasts["hybrid vs all others"]["mean"]["rmse"]["diff"]
    cell = _cells(table3, "Hybrid - best other, causal")[0]
    assert cell == f"**{diff['value']:+.3f}** [{diff['lo']:+.3f}, {diff['hi']:+.3f}] vs FFNN Tyre"
    assert _cells(table3, "Hybrid Tyre - best other, zero-phase")[0].endswith("vs FFNN Tyre")
    # the paired change right after Table 3, one row per rebuilt estimator; no closing section
    change = _section(text, "## The deployable protocol's cost", "## Pooled")
    # the verdicts Holm-adjusted over the rows, the interval's own beside them where it differs
    # (the planted table's few resamples cannot reach Holm's first step)
    assert _cells(change, "FFNN")[0].startswith("+10.0 [+10.0, +10.0] ")
    assert _cells(change, "FFNN")[0].endswith("(unadjusted: holds)")
    assert _cells(change, "RNN")[1].startswith("-10.0 [-10.0, -10.0] ")
    assert _cells(change, "RNN")[1].endswith("(unadjusted: reversed)")
    assert _cells(change, "Hybrid")[3].endswith("(unadjusted: holds)")
    assert "input filtering" not in text and text.count("## The deployable protocol") == 1
    # the pooled networks' table too
    pooled = text.split("## Pooled")[1]
    assert _cells(pooled, "ME, causal")[1] == _bold(_iv(causal, "ffnn_tyre", "me", "pooled"))
    assert _cells(pooled, "ME, zero-phase")[1] == _bold(_iv(summary, "ffnn_tyre", "me", "pooled"))
    assert _cells(pooled, "RMSE")[3] == _bold(_iv(summary, "ukf_tyre", "rmse", "pooled"))


def test_without_a_protocol_the_tables_render_as_before(two_protocols):
    from pipeline.reporting.protocol import CausalNumbers

    summary, _, payload, _ = two_protocols
    text = tables.kpi_tables_markdown(summary, 4.0, {})
    assert "zero-phase" not in text and "causal" not in text.replace("the causal first", "")
    table2 = _section(text, "## Table 2", "## Table 3")
    assert _cells(table2, "RMSE")[0] == _iv(summary, "ffnn", "rmse")
    table3 = _section(text, "## Table 3", "## Pooled")
    assert _cells(table3, "Hybrid - best other")[0].endswith("vs FFNN Tyre")
    # a protocol.json that rebuilt nothing changes nothing
    empty = CausalNumbers.from_payload({**payload, "changes": [], "causal_kpis": {}})
    assert tables.kpi_tables_markdown(summary, 4.0, {}, causal=empty) == text


def test_an_older_protocol_json_gives_the_causal_means_without_intervals(two_protocols):
    from pipeline.reporting.protocol import CausalNumbers

    summary, causal, payload, _ = two_protocols
    old = {k: v for k, v in payload.items() if k not in ("causal_kpis", "causal_contrasts")}
    text = tables.kpi_tables_markdown(summary, 4.0, {}, causal=CausalNumbers.from_payload(old))
    table2 = _section(text, "## Table 2", "## Table 3")
    assert (
        _cells(table2, "RMSE, causal")[0]
        == f"{causal.aggregates['ffnn']['mean']['rmse'].value:.3f}"
    )
    table3 = _section(text, "## Table 3", "## The deployable protocol's cost")
    assert "best other, causal" not in table3 and "and each difference too" not in table3
    # no pooled causal numbers in it: the pooled tables as before
    assert "causal |" not in text.split("## Pooled")[1]


def test_the_causal_runs_own_tables_say_their_protocol(two_protocols):
    from pipeline.reporting.protocol import CausalNumbers

    _, causal, payload, _ = two_protocols
    numbers = CausalNumbers.from_payload(payload)
    text = tables.kpi_tables_markdown(causal, 4.0, {}, causal=numbers, causal_run=True)
    assert text.startswith("# Sideslip estimation KPIs on the test set under the deployable")
    table2 = _section(text, "## Table 2", "## Table 3")
    assert "Under the deployable (causal) protocol" in table2 and "zero-phase |" not in table2
    assert _cells(table2, "RMSE")[0] == _iv(causal, "ffnn", "rmse")
    assert "hold under both protocols" in _section(text, "## Table 1", "## Table 2")
    change = _section(text, "## The deployable protocol's cost", "## Pooled")
    assert "the zero-phase ones in reports/kpi_tables.md" in change
    assert _cells(change, "FFNN")[0].startswith("+10.0 [+10.0, +10.0] ")


def test_evaluate_puts_protocol_json_into_its_tables(two_protocols):
    """EvaluationResult.kpi_tables_markdown reads the payload it was given (stages/evaluate.py
    sets it from protocol.json) into Tables 2 and 3, not into a section at the end."""
    from dataclasses import replace
    from types import SimpleNamespace

    from pipeline.settings import from_params

    summary, causal, payload, per_manoeuvre = two_protocols
    settings = repo_section(
        "evaluate",
        estimators=list(SCALE),
        bootstrap_resamples=200,
        min_test_manoeuvres=1,
        workers=1,
    )
    result = EvaluationResult(
        settings=from_params(EvaluateSettings, settings, "evaluate"),
        seed=0,
        skipped={},
        scored=SimpleNamespace(per_manoeuvre=per_manoeuvre),  # type: ignore[arg-type]
        summary=summary,
        uncertainty={},
        n_manoeuvres_nl=6,
        plots=None,  # type: ignore[arg-type]
    )
    before = result.kpi_tables_markdown()
    assert "RMSE, causal" not in before and "## The deployable protocol" not in before
    result.protocol = payload
    text = result.kpi_tables_markdown()
    assert _cells(_section(text, "## Table 2", "## Table 3"), "RMSE, causal")[0] == _iv(
        causal, "ffnn", "rmse"
    )
    assert text.index("## The deployable protocol's cost") < text.index("## Pooled")
    assert text.rstrip().endswith(before.rstrip().splitlines()[-1])  # the robust tables close it
    # the causal protocol's own kpi_tables.md: its causal result with the payload it writes
    own = replace(result, summary=causal, protocol=payload).kpi_tables_markdown(causal_run=True)
    assert "under the deployable (causal) protocol\n" in own.splitlines()[0] + "\n"
    assert _cells(_section(own, "## Table 2", "## Table 3"), "RMSE")[0] == _iv(
        causal, "ffnn", "rmse"
    )
    assert "causal |" not in own and "## The deployable protocol's cost" in own
