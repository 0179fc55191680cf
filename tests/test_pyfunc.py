"""Every estimator as an MLflow pyfunc model: the logged model predicts what `sideslip predict`
does, its signature names the canonical channels (a frame without one is refused), and the
registry's aliases load."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from pipeline import predict, tracking
from pipeline.clean import CleanConfig, clean_manoeuvre
from pipeline.estimators import hybrids
from pipeline.estimators.filter_config import FilterConfig
from pipeline.estimators.filters import SideslipFilter, save_filter
from pipeline.estimators.networks import TrainedNetwork, build_module, paper_spec, save_network
from pipeline.estimators.registry import model_path
from pipeline.estimators.sample_sets import fit_spec
from pipeline.estimators.toy_data import toy_manoeuvres
from pipeline.io.channel_map import load_channel_map
from pipeline.io.logs import read_log
from pipeline.mlflow_model import package
from pipeline.results import (
    ModelEntry,
    model_card,
    registered_model_name,
    registered_model_names,
)
from pipeline.signal import LowPass, lowpass_frame
from tests.test_predict import _write_log, _write_map

NAMES = ("ekf_tyre", "ffnn", "hybrid")


@pytest.fixture(scope="module")
def project(tmp_path_factory):
    """A models/ folder with an (untuned) filter, an untrained network and a hybrid, a vendor
    log and its channel map."""
    import torch

    root = tmp_path_factory.mktemp("pyfunc")
    models = root / "models"
    frames = toy_manoeuvres(2, 300, seed=1)
    save_filter(FilterConfig(name="ekf_tyre"), model_path("ekf_tyre", models))
    torch.manual_seed(0)
    spec = fit_spec(paper_spec("ffnn"), frames)
    save_network(TrainedNetwork(spec, build_module(spec)), model_path("ffnn", models))
    ukf, lp = SideslipFilter(FilterConfig(name="ukf")), LowPass()
    merged = [hybrids.with_ukf_features(lowpass_frame(f, lp), ukf, lp, clean=f) for f in frames]
    hybrid_spec = fit_spec(paper_spec("hybrid", lp), merged)
    hybrid_spec.hidden = [8]
    network = TrainedNetwork(hybrid_spec, build_module(hybrid_spec))
    candidate = {"ukf_informed_network": hybrids.UKFInformedNetwork("hybrid", ukf, network)}
    hybrids.save_hybrid(
        "hybrid", candidate, "ukf_informed_network", model_path("hybrid", models), {}
    )
    log = _write_log(root / "run.csv", n=400)
    return models, log, _write_map(root / "map.yaml")


@pytest.fixture()
def store(tmp_path, monkeypatch):
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path / 'mlflow.db'}")
    return tmp_path


def _cleaned_frame(log, channel_map) -> pd.DataFrame:
    """The log as `sideslip predict` hands it to the estimator: read, cleaned, SI units."""
    [frame], _ = clean_manoeuvre(read_log(log, load_channel_map(channel_map)), CleanConfig())
    return frame


def test_the_pyfunc_model_predicts_what_sideslip_predict_does(project, store):
    import mlflow

    models, log, channel_map = project
    frame = _cleaned_frame(log, channel_map)
    digest = "d" * 32
    entries = {
        name: ModelEntry(
            name,
            "zero_phase",
            registered_model_name(name, "zero_phase"),
            model_path(name, models),
            {"rmse": 0.1 + i / 10},
            0.2 + i / 10,
        )
        for i, name in enumerate(NAMES)
    }
    with mlflow.start_run(experiment_id=tracking.experiment_id()):
        versions = {
            name: tracking.log_estimator_model(
                entry,
                package(name, entry.model_path, store / "work"),
                {"sigma_vy": 0.05},
                {"reports_digest": digest, "challenger": str(name == "hybrid").lower()},
                {"kpi/rmse": entry.test_kpis["rmse"]},
                description=model_card(entry, "c1", "abc1234", ["vx", "ay"]),
            )
            for name, entry in entries.items()
        }
    for name in NAMES[::-1]:  # ekf_tyre last: it reads the wheel forces
        expected = predict.predict_log(name, log, channel_map, models).frame
        uri = f"models:/{entries[name].registered_model}/{versions[name]}"
        loaded = mlflow.pyfunc.load_model(uri)
        names = [c.name for c in loaded.metadata.get_input_schema().inputs]
        assert names == list(predict.required_inputs(predict.load_model(name, models)))
        assert [c.name for c in loaded.metadata.get_output_schema().inputs] == [
            "beta_hat",
            "beta_std",
        ]
        assert loaded.metadata.metadata["units"]["vx"] == "m/s"
        # the whole cleaned frame goes in: the signature picks the channels it names
        out = loaded.predict(frame)
        assert len(out) == len(expected)
        np.testing.assert_allclose(out["beta_hat"], expected["beta_hat"], rtol=0, atol=1e-9)
        np.testing.assert_allclose(
            out["beta_std"], expected["beta_std"], rtol=0, atol=1e-9, equal_nan=True
        )
    with pytest.raises(Exception, match="fy_fl"):  # a channel it needs is missing
        loaded.predict(frame.drop(columns=["fy_fl"]))
    logged = mlflow.search_logged_models(experiment_ids=[tracking.experiment_id()])
    assert set(logged["name"]) == {f"{n}-zero_phase" for n in NAMES}
    ekf = mlflow.get_logged_model(
        logged[logged["name"] == "ekf_tyre-zero_phase"]["model_id"].iloc[0]
    )
    assert ekf.params == {"sigma_vy": "0.05"}
    # the KPIs belong to the model (logged after it), so its registered version shows them
    assert {m.key: m.value for m in ekf.metrics} == {"kpi/rmse": pytest.approx(0.1)}
    client = mlflow.MlflowClient()
    card = client.get_model_version(entries["ffnn"].registered_model, versions["ffnn"]).description
    assert "Protocol: zero-phase" in card and "vx [m/s], ay [m/s^2]" in card

    # the merge's promotion: champion to the challenger (chosen on validation) of the digest
    moved = tracking.promote(digest, registered_model_names())
    assert moved == {"sideslip-imu-zero_phase": versions["hybrid"]}  # none chosen for imu_tyre
    assert tracking.promote("other digest", registered_model_names()) == {}
    champion = mlflow.pyfunc.load_model("models:/sideslip-imu-zero_phase@champion")
    expected = predict.predict_log("hybrid", log, channel_map, models).frame
    np.testing.assert_allclose(
        champion.predict(frame)["beta_hat"], expected["beta_hat"], rtol=0, atol=1e-9
    )
    version = client.get_model_version_by_alias("sideslip-imu-zero_phase", "champion")
    assert version.tags["estimator"] == "hybrid"
