"""The hybrid estimators: UKF features, the two candidates, their folder, the selection."""

import math

import numpy as np
import pandas as pd
import pytest

from pipeline.estimators import hybrids
from pipeline.estimators.filter_config import FilterConfig
from pipeline.estimators.filters import SideslipFilter
from pipeline.estimators.networks import UKF_FEATURES_Y1, UKF_FEATURES_Y2, paper_spec
from pipeline.estimators.registry import load_estimator
from pipeline.estimators.sample_sets import build_samples, fit_spec
from pipeline.estimators.toy_data import toy_manoeuvres
from pipeline.estimators.training import TrainConfig, train_network
from pipeline.schema import DataError
from pipeline.signal import LowPass, lowpass_frame


@pytest.fixture(scope="module")
def frames() -> list[pd.DataFrame]:
    return toy_manoeuvres(6, 600, seed=4)


def _ukf(name: str = "ukf") -> SideslipFilter:
    return SideslipFilter(FilterConfig(name=name))


def test_ukf_features_are_the_filters_causal_outputs(frames):
    frame = frames[0]
    ukf = _ukf("ukf_tyre")
    full = hybrids.ukf_features(ukf, frame)
    assert tuple(full.columns) == UKF_FEATURES_Y2
    plain = ukf.predict(frame)
    np.testing.assert_array_equal(full["ukf_beta"], plain["beta_hat"])
    np.testing.assert_array_equal(full["ukf_innov_fy_rear"], plain["innov_fy_rear"])
    # causal: the first 300 samples do not depend on what follows them
    prefix = hybrids.ukf_features(ukf, frame.iloc[:300])
    np.testing.assert_array_equal(prefix.to_numpy(), full.iloc[:300].to_numpy())
    assert tuple(hybrids.ukf_features(_ukf("ukf"), frame).columns) == UKF_FEATURES_Y1


def test_a_diverged_filter_gives_no_features_but_an_error(frames):
    frame = frames[1].copy()
    frame.loc[100:, "ay"] = np.nan
    with pytest.raises(DataError, match="m7.*ukf_beta.*diverged"):
        hybrids.ukf_features(_ukf(), frame, source="m7")


def test_training_features_are_low_passed_as_predict_will_see_them(frames):
    ukf, lp = _ukf(), LowPass()
    clean = frames[2]
    filtered = lowpass_frame(clean, lp)
    merged = hybrids.with_ukf_features(filtered, ukf, lp, clean=clean)
    # what TrainedNetwork.predict does with the raw features of the clean log
    raw = hybrids.with_ukf_features(clean, ukf)
    again = lowpass_frame(raw, lp, columns=UKF_FEATURES_Y1)
    for column in UKF_FEATURES_Y1:
        np.testing.assert_allclose(merged[column], again[column], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(merged["ay"], filtered["ay"])


class FakeNetwork:
    """Duck-typed network: the true beta plus a fixed offset, with a stated std."""

    def __init__(self, std: float, offset: float = 0.0) -> None:
        self.name = "fake"
        self.needs_tyre_forces = False
        self.std = std
        self.offset = offset

    def predict(self, frame: pd.DataFrame, source: str = "frame") -> pd.DataFrame:
        n = len(frame)
        return pd.DataFrame(
            {"beta_hat": frame["beta"].to_numpy() + self.offset, "beta_std": np.full(n, self.std)},
            index=frame.index,
        )


def _rms(a, b) -> float:
    return float(np.sqrt(np.mean((np.asarray(a) - np.asarray(b)) ** 2)))


def test_the_fused_filter_weighs_the_network_by_its_stated_std(frames):
    frame = frames[3]
    ukf = _ukf()
    plain = ukf.predict(frame)["beta_hat"].to_numpy()
    confident = hybrids.NetworkInformedFilter("hybrid", ukf, FakeNetwork(1e-4)).predict(frame)
    vague = hybrids.NetworkInformedFilter("hybrid", ukf, FakeNetwork(10.0)).predict(frame)
    beta = frame["beta"].to_numpy()
    # a confident, correct network pulls the filter onto the truth; a vague one changes nothing
    assert _rms(confident["beta_hat"], beta) < 0.1 * _rms(plain, beta)
    np.testing.assert_allclose(vague["beta_hat"], plain, rtol=0, atol=1e-6)
    # its std is the posterior's: smaller than the prior filter's once the network is fused
    assert np.median(confident["beta_std"]) < np.median(ukf.predict(frame)["beta_std"])
    assert {"network_beta", "network_beta_std"} <= set(confident.columns)


def test_the_fused_filters_std_is_recalibrated_to_its_errors(tmp_path, frames, trained):
    # a confident network with a bias: the fused covariance claims far too little
    fused = hybrids.NetworkInformedFilter("hybrid", _ukf(), FakeNetwork(1e-4, offset=0.003))
    raw = pd.concat([fused.predict(f) for f in frames[:3]])
    error = np.concatenate([fused.predict(f)["beta_hat"] - f["beta"] for f in frames[:3]])
    assert np.mean(np.abs(error) <= 1.96 * raw["beta_std"]) < 0.2
    calibrated = fused.with_std_calibration(error, raw["filter_beta_std"].to_numpy())
    out = pd.concat([calibrated.predict(f) for f in frames[3:]])
    held_out = np.concatenate([calibrated.predict(f)["beta_hat"] - f["beta"] for f in frames[3:]])
    np.testing.assert_array_equal(
        out["filter_beta_std"], pd.concat([fused.predict(f) for f in frames[3:]])["beta_std"]
    )
    assert 0.9 <= np.mean(np.abs(held_out) <= 1.96 * out["beta_std"]) <= 1.0
    # the calibration travels with the saved candidate
    hybrids.save_candidate(
        hybrids.NetworkInformedFilter("hybrid", _ukf(), trained[2], calibrated.std_calibration),
        tmp_path,
    )
    loaded = hybrids.load_candidate("hybrid", "network_informed_ukf", tmp_path)
    assert loaded.std_calibration == calibrated.std_calibration


def test_a_network_without_uncertainty_cannot_inform_the_filter(frames):
    with pytest.raises(ValueError, match="no uncertainty"):
        hybrids.NetworkInformedFilter("hybrid", _ukf(), FakeNetwork(np.nan)).predict(frames[0])


@pytest.fixture(scope="module")
def trained(frames):
    """A tiny UKF-informed network trained on merged toy frames, its MC dropout calibrated."""
    from pipeline.estimators.uncertainty import calibrate_uncertainty

    ukf, lp = _ukf(), LowPass()
    merged = [hybrids.with_ukf_features(lowpass_frame(f, lp), ukf, lp, clean=f) for f in frames]

    def train(name: str, data: list[pd.DataFrame]):
        spec = fit_spec(paper_spec(name, lp), data[:4])
        spec.hidden, spec.dropout = [16], 0.2
        config = TrainConfig(max_epochs=3, patience=3, batch_size=256, seed=0)
        samples = build_samples(data[:4], spec), build_samples(data[4:], spec)
        network = train_network(spec, *samples, config, progress=False).network
        return calibrate_uncertainty(
            network, data[4:], prefiltered=True, passes=8, seed=0, stride=10
        )

    plain = train("ffnn", [lowpass_frame(f, lp) for f in frames])
    return ukf, train("hybrid", merged), plain


def test_the_ukf_informed_network_reads_the_features_itself(frames, trained):
    ukf, network, _ = trained
    hybrid = hybrids.UKFInformedNetwork("hybrid", ukf, network)
    assert not hybrid.needs_tyre_forces
    out = hybrid.predict(frames[5])
    assert len(out) == len(frames[5])
    assert np.isfinite(out["beta_hat"]).all() and (out["beta_std"] > 0).all()
    np.testing.assert_array_equal(out["ukf_beta"], ukf.predict(frames[5])["beta_hat"])
    # the same numbers as the network on a log that carries the features already
    direct = network.predict(hybrids.with_ukf_features(frames[5], ukf))
    np.testing.assert_array_equal(out["beta_hat"], direct["beta_hat"])


def test_hybrid_folder_round_trip_and_the_chosen_candidate(tmp_path, frames, trained):
    ukf, network, plain = trained
    fused_ukf = SideslipFilter(FilterConfig(name="ukf", pseudo_beta_scale=2.0))
    candidates = {
        "ukf_informed_network": hybrids.UKFInformedNetwork("hybrid", ukf, network),
        "network_informed_ukf": hybrids.NetworkInformedFilter("hybrid", fused_ukf, plain),
    }
    path = tmp_path / "hybrids" / "hybrid"
    hybrids.save_hybrid("hybrid", candidates, "network_informed_ukf", path, {"val_scores": {}})
    loaded = load_estimator("hybrid", tmp_path)
    assert isinstance(loaded, hybrids.NetworkInformedFilter)
    assert loaded.ukf.config.pseudo_beta_scale == 2.0
    frame = frames[5]
    for name, before in candidates.items():
        after = hybrids.load_hybrid(path, name)
        pd.testing.assert_frame_equal(after.predict(frame), before.predict(frame))
    with pytest.raises(ValueError, match="no candidate"):
        hybrids.load_hybrid(path, "both")
    with pytest.raises(ValueError, match="not among"):
        hybrids.save_hybrid("hybrid", candidates, "both", tmp_path / "x", {})


def test_a_hybrid_not_applicable_here_says_why(tmp_path):
    from pipeline.estimators.registry import NOT_APPLICABLE_FILE, NotApplicableError

    path = tmp_path / "hybrid_tyre"
    path.mkdir()
    blob = '{"estimator": "hybrid_tyre", "not_applicable": "no forces"}'
    (path / NOT_APPLICABLE_FILE).write_text(blob)
    with pytest.raises(NotApplicableError, match="not built: no forces"):
        hybrids.load_hybrid(path)


def test_selection_score_is_the_geometric_mean_of_the_finite_kpis():
    names = ("rmse", "rmse_nl", "me", "me_nl")
    score = hybrids.selection_score({"rmse": 1.0, "rmse_nl": 4.0, "me": 2.0, "me_nl": 8.0}, names)
    assert score == pytest.approx(64**0.25)
    partial = {"rmse": 1.0, "rmse_nl": math.nan, "me": 4.0, "me_nl": math.nan}
    assert hybrids.selection_score(partial, names) == pytest.approx(2.0)
    assert math.isnan(hybrids.selection_score({}, names))


# ---------------------------------------------------------------- building a hybrid


def _with_kpis(network, **kpis):
    """A copy of a network whose spec records validation KPIs, as the search writes them."""
    import copy

    from pipeline.tuning.search import VALIDATION_KPIS

    out = copy.deepcopy(network)
    out.spec.training = {**out.spec.training, VALIDATION_KPIS: kpis}
    return out


GOOD = {"rmse": 0.2, "rmse_nl": 0.5, "me": 0.6, "me_nl": 0.7}
BAD = {"rmse": 0.4, "rmse_nl": 0.9, "me": 1.2, "me_nl": 1.5}


def test_the_pseudo_network_is_chosen_by_the_kpis_its_search_recorded(trained):
    from pipeline.tuning.hybrid import choose_network

    plain = trained[2]
    nets = {"ffnn": _with_kpis(plain, **BAD), "rnn": _with_kpis(plain, **GOOD)}
    name, scores = choose_network(nets)
    assert name == "rnn" and scores["ffnn"] > scores["rnn"]
    assert scores["rnn"] == pytest.approx(hybrids.selection_score(GOOD, tuple(GOOD)))
    with pytest.raises(DataError, match="network 'ffnn'.*no validation KPIs"):
        choose_network({"ffnn": plain})
    with pytest.raises(DataError, match="no searched network"):
        choose_network({})


def _small_settings():
    from pipeline.settings import from_params
    from pipeline.tuning.hybrid import HybridSettings
    from pipeline.tuning.search import SearchSettings
    from tests.repo_params import repo_section

    hybrid = repo_section("hybrid")
    hybrid["fusion"].update(n_stage1=4, n_stage2=3, n_startup=3, n_startup_stage2=2)
    search = repo_section("search", budget="tiny")
    return (
        from_params(HybridSettings, hybrid, "hybrid"),
        from_params(SearchSettings, search, "search"),
    )


def _manoeuvres(frames, lp):
    from pipeline.schema import Manoeuvre

    clean = [Manoeuvre(f"m{i}", "slalom", True, f) for i, f in enumerate(frames)]
    filtered = [Manoeuvre(m.manoeuvre_id, m.type, m.esc, lowpass_frame(m.data, lp)) for m in clean]
    return clean, filtered


def test_build_hybrid_builds_both_candidates_and_chooses_on_validation(tmp_path, frames, trained):
    from pipeline.tuning.hybrid import build_hybrid

    ukf, _, plain = trained
    lp = LowPass()
    clean, filtered = _manoeuvres(frames, lp)
    nets = {"ffnn": _with_kpis(plain, **GOOD), "rnn": _with_kpis(plain, **BAD)}
    settings, search = _small_settings()
    args = (clean[:4], clean[4:], filtered[:4], filtered[4:], ukf, nets, lp, settings, search, 1)
    build = build_hybrid("hybrid", *args, tmp_path / "study", 4.0)
    assert build.pseudo_network == "ffnn" and build.choice in hybrids.CANDIDATES
    assert build.ranking[build.choice] == min(build.ranking.values())
    assert set(build.scores) == set(hybrids.CANDIDATES)
    assert len(build.fusion.evaluated) == 7 and build.network_search.network.spec.uncertainty
    report = build.report()
    assert report["choice"] == build.choice and report["pseudo_network"] == "ffnn"
    assert report["network_informed_ukf"]["tuned"] == build.fusion.best.params
    assert build.metrics()["best_val_loss"] == build.network_search.study.best_value
    folder = build.save(tmp_path / "hybrids" / "hybrid")
    loaded = hybrids.load_hybrid(folder, "network_informed_ukf")
    assert loaded.std_calibration == build.fused.std_calibration
    pd.testing.assert_frame_equal(
        loaded.predict(frames[5]), build.candidates["network_informed_ukf"].predict(frames[5])
    )
    # the studies resume: the same inputs evaluate nothing new
    again = build_hybrid("hybrid", *args, tmp_path / "study", 4.0)
    assert again.fusion.n_evaluations == 0 and again.fusion.best.params == build.fusion.best.params
    assert again.network_search.study.trials == build.network_search.study.trials
    # an explicit network overrides the recorded KPIs; a worker only searches
    other = build_hybrid("hybrid", *args, tmp_path / "study", 4.0, pseudo_network="rnn")
    assert other.pseudo_network == "rnn" and other.fusion.n_evaluations == 7
    assert build_hybrid("hybrid", *args, tmp_path / "study", 4.0, worker=True) is None


def _stage_dir(root, frames, trained, tyre_forces=True):
    import json

    import yaml

    from pipeline.estimators.filters import save_filter
    from pipeline.estimators.networks import save_network
    from pipeline.io.canonical import content_hash, write_dataset
    from pipeline.schema import WHEEL_FORCES
    from tests.repo_params import repo_params

    lp = LowPass()
    clean = {f"m{i}": f for i, f in enumerate(frames)}
    if not tyre_forces:
        clean = {k: f.drop(columns=list(WHEEL_FORCES)) for k, f in clean.items()}
    ids = list(clean)
    manifest = pd.DataFrame(
        {
            "manoeuvre_id": ids,
            "type": "slalom",
            "esc": True,
            "source_file": ids,
            "n_samples": [len(f) for f in clean.values()],
            "duration_s": [len(f) / 100 for f in clean.values()],
            "content_hash": [content_hash(f) for f in clean.values()],
        }
    )
    write_dataset(root / "data/clean", manifest, clean)
    filtered = {k: lowpass_frame(f, lp) for k, f in clean.items()}
    write_dataset(root / "data/filtered", manifest, filtered)
    (root / "data/split.json").write_text(
        json.dumps({"train": ids[:4], "val": ids[4:], "test": []})
    )
    ukf, _, plain = trained
    save_filter(ukf.config, root / "models/filters/ukf.json")
    save_network(_with_kpis(plain, **GOOD), root / "models/networks/ffnn")
    save_network(_with_kpis(plain, **BAD), root / "models/networks/rnn")
    params = repo_params()
    settings, search = _small_settings()
    from pipeline.settings import to_params

    params.update(seed=1, hybrid=to_params(settings), search=to_params(search))
    (root / "params.yaml").write_text(yaml.safe_dump(params))


def test_the_hybrid_stage_writes_the_model_report_and_mlflow_run(
    tmp_path, monkeypatch, frames, trained
):
    import json

    import mlflow

    from stages import hybrid as stage

    _stage_dir(tmp_path, frames, trained)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path / 'mlflow.db'}")
    assert stage.main(["hybrid"]) == 0
    report = json.loads((tmp_path / "reports/hybrid/hybrid.json").read_text())
    assert report["pseudo_network"] == "ffnn"
    assert isinstance(
        load_estimator("hybrid", tmp_path / "models"),
        hybrids.UKFInformedNetwork | hybrids.NetworkInformedFilter,
    )
    mlflow.set_tracking_uri(f"sqlite:///{tmp_path / 'mlflow.db'}")
    runs = mlflow.search_runs(experiment_names=["sideslip-pipeline"])
    parent = runs[runs["tags.mlflow.parentRunId"].isna()].iloc[0]
    assert parent["tags.hybrid_choice"] == report["choice"]
    assert parent["params.budget.name"] == "tiny" and parent["params.fusion.n_stage1"] == "4"
    # one nested run per network-search trial (tiny: 2) and per fusion-tuning evaluation
    children = runs[runs["tags.mlflow.parentRunId"].notna()]
    fusion = children[children["tags.study"].str.contains("-fusion-")]
    n_fusion = int(parent["params.fusion.n_stage1"]) + int(parent["params.fusion.n_stage2"])
    assert len(children) == 2 + n_fusion and len(fusion) == n_fusion
    assert fusion["metrics.train_cost"].notna().all() and (fusion["tags.stage"] == "hybrid").all()


def test_the_hybrid_stage_writes_every_output_not_applicable_without_forces(
    tmp_path, monkeypatch, frames, trained
):
    import json

    from pipeline.estimators.registry import NOT_APPLICABLE_FILE
    from pipeline.schema import NO_TYRE_FORCES
    from stages import hybrid as stage

    _stage_dir(tmp_path, frames, trained, tyre_forces=False)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path / 'mlflow.db'}")
    assert stage.main(["hybrid_tyre"]) == 0
    report = json.loads((tmp_path / "reports/hybrid/hybrid_tyre.json").read_text())
    assert report == {"estimator": "hybrid_tyre", "not_applicable": NO_TYRE_FORCES}
    for folder in ("models/hybrids/hybrid_tyre", "studies/hybrid/hybrid_tyre"):
        assert json.loads((tmp_path / folder / NOT_APPLICABLE_FILE).read_text()) == report


def test_evaluate_sets_the_fused_candidate_beside_its_smoothing_control(tmp_path, frames, trained):
    """evaluate reruns a hybrid's network-informed UKF on the predictions it already made for
    that network: the same estimate as the candidate's own predict, and the control beside it."""
    from pipeline import evidence, metrics
    from pipeline.estimators.networks import save_network
    from pipeline.evaluate.run import evaluate_estimators
    from pipeline.schema import Manoeuvre
    from tests.test_evaluate import evaluate_settings

    ukf, network, plain = trained
    fused_ukf = SideslipFilter(FilterConfig(name="ukf", pseudo_beta_scale=0.5))
    candidates = {
        "ukf_informed_network": hybrids.UKFInformedNetwork("hybrid", ukf, network),
        "network_informed_ukf": hybrids.NetworkInformedFilter("hybrid", fused_ukf, plain),
    }
    models = tmp_path / "models"
    hybrids.save_hybrid(
        "hybrid", candidates, "ukf_informed_network", models / "hybrids" / "hybrid", {}
    )
    save_network(plain, models / "networks" / plain.name)
    manoeuvres = [Manoeuvre(f"m{i}", "j_turn", None, f) for i, f in enumerate(frames)]
    settings = evaluate_settings(estimators=[plain.name, "hybrid"], min_test_manoeuvres=2)
    result = evaluate_estimators(manoeuvres, models, settings, 0, False, draw_plots=False)
    controls = result.controls
    assert controls is not None and controls.summary is not None
    setting = controls.settings["hybrid"]
    assert setting["shipped_candidate"] == "ukf_informed_network"
    assert setting["pseudo_beta_scale"] == 0.5
    direct = [
        candidates["network_informed_ukf"].predict(m.data)["beta_hat"].to_numpy()
        for m in manoeuvres
    ]
    rmse = [
        metrics.manoeuvre_kpis(m.data["beta"].to_numpy(), d, m.data["ay"].to_numpy(), 4.0)["rmse"]
        for m, d in zip(manoeuvres, direct, strict=True)
    ]
    fused = controls.summary.metrics()[evidence.fused_name("hybrid")]["rmse"]
    assert fused == pytest.approx(float(np.mean(rmse)), rel=1e-9)
    assert "FFNN + low-pass" in result.kpi_tables_markdown()
    assert "adds more than smoothing" in result.findings_markdown()
