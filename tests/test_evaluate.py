import json
import math

import numpy as np
import pandas as pd
import pytest

from pipeline import evaluate, kpi
from pipeline.schema import DT, WHEEL_FORCES, Manoeuvre


class OffsetEstimator:
    """Test double of the estimator protocol: beta_hat = beta + a known offset (deg)."""

    def __init__(self, name: str, offset_deg: float, needs_tyre_forces: bool = False) -> None:
        self.name = name
        self.offset = np.radians(offset_deg)
        self.needs_tyre_forces = needs_tyre_forces

    def predict(self, frame: pd.DataFrame) -> pd.DataFrame:
        n = len(frame)
        return pd.DataFrame(
            {"beta_hat": frame["beta"].to_numpy() + self.offset, "beta_std": np.full(n, 0.01)}
        )


def manoeuvre(manoeuvre_id: str, type_: str, n: int = 300, ay_peak: float = 6.0) -> Manoeuvre:
    shape = np.sin(np.pi * np.arange(n) / (n - 1))
    data = {
        "t": np.arange(n) * DT,
        "vx": np.full(n, 20.0),
        "ax": np.zeros(n),
        "ay": ay_peak * shape,
        "yaw_rate": 0.3 * shape,
        "delta": 0.05 * shape,
        **{c: 1000.0 * shape for c in WHEEL_FORCES},
        "beta": np.radians(3.0) * shape,
    }
    return Manoeuvre(manoeuvre_id, type_, False, pd.DataFrame(data))


def test_evaluate_scores_every_estimator_on_every_manoeuvre():
    manoeuvres = [manoeuvre("a", "j_turn"), manoeuvre("b", "slalom", ay_peak=2.0)]
    estimators = {"ekf": OffsetEstimator("ekf", 0.5), "ukf": OffsetEstimator("ukf", -0.25)}
    result = evaluate.evaluate(estimators, manoeuvres, progress=False)
    table = result.per_manoeuvre
    assert list(table["estimator"]) == ["ekf", "ekf", "ukf", "ukf"]
    assert list(table["manoeuvre_id"]) == ["a", "b", "a", "b"]
    ekf = table[table["estimator"] == "ekf"].set_index("manoeuvre_id")
    # a constant offset: every KPI equals it where it is defined
    assert ekf.loc["a", ["rmse", "rmse_nl", "me", "me_nl"]].tolist() == pytest.approx([0.5] * 4)
    # slalom b never reaches 4 m/s^2: no non-linear KPIs
    assert math.isnan(ekf.loc["b", "rmse_nl"]) and ekf.loc["b", "n_nl"] == 0
    prediction = result.predictions["ukf"]["a"]
    assert {"t", "beta", "ay", "beta_hat", "beta_std"} <= set(prediction.columns)
    summary = kpi.summarise(table, n_resamples=100, seed=0)
    assert summary.metrics()["ukf"]["rmse_nl"] == pytest.approx(0.25)
    json.dumps(summary.as_dict())  # the details file must serialise


def test_a_wrong_length_prediction_is_refused():
    class Short(OffsetEstimator):
        def predict(self, frame: pd.DataFrame) -> pd.DataFrame:
            return super().predict(frame).iloc[:-1]

    with pytest.raises(ValueError, match="expected 300 rows"):
        evaluate.evaluate({"ekf": Short("ekf", 0.1)}, [manoeuvre("a", "j_turn")], progress=False)


def test_an_estimator_failure_names_the_manoeuvre():
    class Broken(OffsetEstimator):
        def predict(self, frame: pd.DataFrame) -> pd.DataFrame:
            raise RuntimeError("diverged")

    with pytest.raises(RuntimeError, match="diverged") as info:
        evaluate.evaluate({"ukf": Broken("ukf", 0.0)}, [manoeuvre("m7", "j_turn")], progress=False)
    assert any("m7" in note for note in info.value.__notes__)


def test_load_available_skips_missing_models_and_tyre_variants_without_forces(tmp_path):
    loaded, skipped = evaluate.load_available(["ekf", "ffnn_tyre"], tmp_path, tyre_forces=False)
    assert loaded == {}
    assert "no trained model" in skipped["ekf"]
    assert "no tyre forces" in skipped["ffnn_tyre"]


def test_all_have_tyre_forces():
    with_forces = manoeuvre("a", "j_turn")
    without = Manoeuvre("b", "j_turn", None, with_forces.data.drop(columns=list(WHEEL_FORCES)))
    assert evaluate.all_have_tyre_forces([with_forces])
    assert not evaluate.all_have_tyre_forces([with_forces, without])
    assert not evaluate.all_have_tyre_forces([])
