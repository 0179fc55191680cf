"""pipeline.startup: the error in the first evaluate.startup_s of each test series against the
rest (issue 24), and its section of reports/kpi_tables.md, from in-memory series.

Pooling: per part, the RMSE is over all the samples of that part of every series together
(sqrt of the summed squared errors over the summed sample count), the ME the largest absolute
error among them.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from pipeline import kpi, scoring
from pipeline.evaluate.result import EvaluationResult
from pipeline.evaluate.run import EstimatorSet, summarise_set
from pipeline.evaluate.settings import EvaluateSettings
from pipeline.reporting import tables
from pipeline.schema import DT, Manoeuvre
from pipeline.scoring_pool import score_jobs
from pipeline.settings import from_params
from pipeline.startup import series_errors, startup_errors
from tests.repo_params import repo_section


def series(error_deg: np.ndarray, t0: float = 0.0, beta_deg: float = 1.0) -> pd.DataFrame:
    """One series at 100 Hz from t0 whose estimate is off the reference by `error_deg`."""
    n = len(error_deg)
    beta = np.radians(np.full(n, beta_deg))
    return pd.DataFrame(
        {"t": t0 + np.arange(n) * DT, "beta": beta, "beta_hat": beta + np.radians(error_deg)}
    )


def stepped(first: float, after: float, seconds: float, t0: float = 0.0) -> pd.DataFrame:
    """`first` deg for the first 2 s, `after` deg from then on, `seconds` long."""
    n = int(round(seconds / DT))
    return series(np.where(np.arange(n) < 200, first, after), t0)


def test_three_degrees_for_two_seconds_then_half_a_degree():
    """A log's time stamps off a round start (12.34 + k 0.01) must not move the sample at
    exactly 2 s into the window."""
    e = series_errors([stepped(3.0, 0.5, 10.0, t0=12.34)], 2.0)
    assert e.startup.rmse == pytest.approx(3.0) and e.rest.rmse == pytest.approx(0.5)
    assert e.ratio == pytest.approx(6.0) and e.me_ratio == pytest.approx(6.0)
    assert e.startup.me == pytest.approx(3.0) and e.rest.me == pytest.approx(0.5)
    assert (e.startup.n_samples, e.rest.n_samples) == (200, 800)
    assert e.startup.seconds == pytest.approx(2.0) and e.rest.seconds == pytest.approx(8.0)
    assert (e.startup.n_series, e.rest.n_series) == (1, 1)


def test_a_series_shorter_than_the_window_counts_wholly_as_start_up():
    e = series_errors([series(np.full(150, -1.0))], 2.0)
    assert e.startup.rmse == pytest.approx(1.0) and e.startup.me == pytest.approx(1.0)
    assert (e.startup.n_series, e.startup.n_samples) == (1, 150)
    assert e.rest.n_series == 0 and e.rest.n_samples == 0 and e.rest.seconds == 0.0
    assert math.isnan(e.rest.rmse) and math.isnan(e.rest.me) and math.isnan(e.ratio)


def test_several_series_pool_their_samples_and_leave_unscored_ones_out():
    long = stepped(3.0, 0.5, 10.0)  # 200 start-up samples at 3 deg, 800 rest at 0.5
    other = stepped(1.0, 2.0, 4.0, t0=50.0)  # 200 at 1 deg, 200 rest at 2
    short = series(np.full(100, 4.0))  # 1 s: start-up only, 100 samples at 4 deg
    gap = stepped(1.0, 1.0, 3.0)
    gap.loc[:49, "beta_hat"] = np.nan  # the first 0.5 s without an estimate: not scored
    e = series_errors({"a": long, "b": other, "c": short, "d~1": gap}, 2.0)
    startup_sse = 200 * 9.0 + 200 * 1.0 + 100 * 16.0 + 150 * 1.0
    assert e.startup.n_samples == 650 and e.startup.n_series == 4
    assert e.startup.rmse == pytest.approx(math.sqrt(startup_sse / 650))
    assert e.startup.me == pytest.approx(4.0)
    rest_sse = 800 * 0.25 + 200 * 4.0 + 100 * 1.0
    assert e.rest.n_samples == 1100 and e.rest.n_series == 3
    assert e.rest.rmse == pytest.approx(math.sqrt(rest_sse / 1100))
    assert e.rest.me == pytest.approx(2.0)
    assert e.startup.seconds == pytest.approx(6.5) and e.rest.seconds == pytest.approx(11.0)
    assert e.ratio == pytest.approx(math.sqrt(startup_sse / 650) / math.sqrt(rest_sse / 1100))


def test_the_window_is_a_setting_of_its_own():
    e = series_errors([stepped(3.0, 0.5, 10.0)], 1.0)  # 100 samples at 3, then 100 at 3
    assert e.startup.rmse == pytest.approx(3.0) and e.rest.n_samples == 900
    assert e.rest.rmse == pytest.approx(math.sqrt((100 * 9.0 + 800 * 0.25) / 900))
    with pytest.raises(ValueError, match="startup_s"):
        series_errors([stepped(3.0, 0.5, 10.0)], 0.0)


def test_startup_errors_keeps_the_estimators_and_their_order():
    predictions = {
        "ukf": {"a": stepped(1.0, 0.5, 5.0)},
        "ekf": {"a": stepped(3.0, 0.5, 5.0), "b": stepped(3.0, 0.5, 5.0)},
    }
    out = startup_errors(predictions, 2.0)
    assert list(out) == ["ukf", "ekf"]
    assert out["ukf"].ratio == pytest.approx(2.0) and out["ekf"].startup.n_series == 2


def _row(text: str, title: str) -> list[str]:
    line = next(x for x in text.splitlines() if x.startswith(f"| {title} |"))
    return [c.strip() for c in line.strip("|").split("|")][1:]


def test_the_section_renders_each_estimator_and_its_causal_row():
    predictions = {
        "ekf": {"a": stepped(3.0, 0.5, 10.0), "b": series(np.full(150, 1.0))},
        "ffnn": {"a": stepped(0.4, 0.4, 10.0), "b": series(np.full(150, 0.4))},
    }
    causal = startup_errors({"ffnn": {"a": stepped(1.2, 0.6, 10.0)}}, 2.0)
    text = tables.startup_markdown(startup_errors(predictions, 2.0), 2.0, causal)
    assert text.startswith("## Start-up: the first 2 s of each series\n")
    ekf_startup = math.sqrt((200 * 9.0 + 150 * 1.0) / 350)  # 2.360
    assert _row(text, "EKF") == [
        f"{ekf_startup:.3f}",
        "0.500",
        f"{ekf_startup / 0.5:.2f}",
        "3.000",
        "0.500",
        "2 (1)",
        "3.5 / 8.0",
    ]
    assert _row(text, "FFNN") == ["0.400", "0.400", "1.00", "0.400", "0.400", "2 (1)", "3.5 / 8.0"]
    assert _row(text, "FFNN, causal") == [
        "1.200",
        "0.600",
        "2.00",
        "1.200",
        "0.600",
        "1 (1)",
        "2.0 / 8.0",
    ]
    assert "EKF, causal" not in text and "Rows marked causal" in text
    # a short series alone: nothing past the window
    alone = tables.startup_markdown(
        startup_errors({"ekf": {"b": predictions["ekf"]["b"]}}, 2.0), 2.0
    )
    assert _row(alone, "EKF") == ["1.000", "n/a", "n/a", "1.000", "n/a", "1 (0)", "1.5 / 0.0"]
    assert "Rows marked causal" not in alone


class SteppedEstimator:
    """Test double: 3 deg off the reference for the first 2 s of a series, 0.5 after."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.needs_tyre_forces = False

    def predict(self, frame: pd.DataFrame) -> pd.DataFrame:
        n = len(frame)
        error = np.where(np.arange(n) < 200, 3.0, 0.5)
        beta_hat = frame["beta"].to_numpy() + np.radians(error)
        return pd.DataFrame({"beta_hat": beta_hat, "beta_std": np.full(n, np.nan)})


def _manoeuvre(manoeuvre_id: str, n: int) -> Manoeuvre:
    shape = np.sin(np.pi * np.arange(n) / (n - 1))
    data = {
        "t": 7.0 + np.arange(n) * DT,
        "vx": np.full(n, 20.0),
        "ax": np.zeros(n),
        "ay": 6.0 * shape,
        "yaw_rate": 0.3 * shape,
        "delta": 0.05 * shape,
        "beta": np.radians(2.0) * shape,
    }
    return Manoeuvre(manoeuvre_id, "j_turn", True, pd.DataFrame(data))


def _settings(**changes: object) -> EvaluateSettings:
    small = {"estimators": ["ekf", "ffnn"], "bootstrap_resamples": 20, "min_test_manoeuvres": 1}
    section = repo_section("evaluate", **{**small, "workers": 1, **changes})
    return from_params(EvaluateSettings, section, "evaluate")


def test_evaluate_writes_the_section_into_kpi_tables_and_details(tmp_path):
    """summarise_set scores the window from its predictions; the zero-phase kpi_tables.md and
    kpi_details.json carry it, the causal run's own tables do not."""
    manoeuvres = [_manoeuvre("a", 600), _manoeuvre("b~1", 400)]
    estimators = {n: SteppedEstimator(n) for n in ("ekf", "ffnn")}
    chosen = EstimatorSet(estimators, {}, {}, tmp_path)
    everything = score_jobs(estimators, manoeuvres, 4.0, 0.95, 1, progress=False)
    result = summarise_set(chosen, everything, manoeuvres, None, _settings(), 0, draw_plots=False)
    text = result.kpi_tables_markdown()
    section = text[text.index("## Start-up: the first 2 s of each series") :]
    expected = ["3.000", "0.500", "6.00", "3.000", "0.500", "2 (2)", "4.0 / 6.0"]
    assert _row(section, "EKF") == expected and _row(section, "FFNN") == expected
    assert text.index("## Start-up") < text.index("## Robust")
    assert "## Start-up" not in result.kpi_tables_markdown(causal_run=True)
    details = result.startup_details()
    assert details is not None and details["startup_s"] == 2.0 and details["causal"] is None
    assert details["estimators"]["ekf"]["ratio"] == pytest.approx(6.0)


def test_without_predictions_there_is_no_section():
    """A result built without the window (as the older tests build one) renders as before."""
    manoeuvres = [_manoeuvre("a", 300)]
    scored = scoring.run_estimators({"ekf": SteppedEstimator("ekf")}, manoeuvres, 4.0, False)
    summary = kpi.summarise(scored.per_manoeuvre, n_resamples=20, seed=0)
    result = EvaluationResult(_settings(), 0, {}, scored, summary, {}, 1, None)  # type: ignore[arg-type]
    assert "## Start-up" not in result.kpi_tables_markdown()
    assert result.startup_details() is None
