"""Two-stage Bayesian optimisation: boxes, warm start, failures, persistence, the tune stage."""

from __future__ import annotations

import contextlib
import json
import math

import numpy as np
import pytest
import yaml

from pipeline.estimators.filter_batch import pack
from pipeline.estimators.filter_config import FilterConfig
from pipeline.schema import WHEEL_FORCES
from pipeline.tuning.objective import FilterObjective, search_space
from pipeline.tuning.storage import make_storage
from pipeline.tuning.tsbo import narrowed_box, random_search, tsbo
from pipeline.tuning.tsbo_skopt import skopt_tsbo
from pipeline.tuning.tsbo_types import TSBOSettings
from pipeline.vehicle import Vehicle, synthetic_frame
from tests.repo_params import repo_section

BOX = repo_section("tune")["box"]  # the search box of params.yaml

AY_NL = 4.0  # m/s^2, the paper's non-linear range (params.yaml evaluate.ay_nl)
SPACE = {"a": (1e-3, 1e3), "b": (1e-4, 1e2)}


def bo(**kw) -> TSBOSettings:
    return TSBOSettings(**{"shrink": 0.25, "sampler": "gp", **kw})


FAST = bo(n_stage1=8, n_stage2=6, n_startup=4, n_startup_stage2=2, seed=5)


def bowl(p: dict[str, float]) -> float:
    x, y = math.log(p["a"]), math.log(p["b"])
    return (x - 1.0) ** 2 + 3 * (y + 2) ** 2


class Crash(RuntimeError):
    pass


def test_narrowed_box_is_centred_shrunk_and_inside() -> None:
    box = narrowed_box(SPACE, {"a": 1.0, "b": 1e2}, 0.25)
    a_lo, a_hi = box["a"]
    assert math.log(a_hi / a_lo) == pytest.approx(0.25 * math.log(1e6))
    assert math.sqrt(a_lo * a_hi) == pytest.approx(1.0)
    # at the edge the box is shifted inside, keeping its width
    b_lo, b_hi = box["b"]
    assert b_hi == pytest.approx(1e2) and math.log(b_hi / b_lo) == pytest.approx(
        0.25 * math.log(1e6)
    )


def test_two_stages_warm_start_and_improve(tmp_path) -> None:
    result = tsbo(bowl, SPACE, FAST, make_storage(None, tmp_path / "s.log"), "bowl")
    assert result.n_evaluations == 14 and len(result.evaluated) == 14
    warm = [t for t in result.trials if t.warm]
    assert warm, "stage 2 should start from the stage-1 evaluations inside its box"
    for t in warm:
        assert all(
            result.box_stage2[k][0] <= v <= result.box_stage2[k][1] for k, v in t.params.items()
        )
    stage2 = [t for t in result.evaluated if t.stage == 2]
    assert len(stage2) == 6
    assert all(
        result.box_stage2[k][0] <= t.params[k] <= result.box_stage2[k][1]
        for t in stage2
        for k in SPACE
    )
    assert result.best.value < min(t.value for t in result.evaluated[:4])  # beats the random start


def test_same_seed_same_result(tmp_path) -> None:
    a = tsbo(bowl, SPACE, FAST, make_storage(None, tmp_path / "a.log"), "s")
    b = tsbo(bowl, SPACE, FAST, make_storage(None, tmp_path / "b.log"), "s")
    assert [t.value for t in a.evaluated] == [t.value for t in b.evaluated]


def test_resume_after_a_kill_does_not_redo_finished_work(tmp_path) -> None:
    reference = tsbo(bowl, SPACE, FAST, make_storage(None, tmp_path / "ref.log"), "s")
    calls: list[dict[str, float]] = []

    def dies_at_the_tenth(p):
        calls.append(p)
        if len(calls) == 10:
            raise Crash  # the process dies mid-evaluation: the trial stays RUNNING
        return bowl(p)

    path = tmp_path / "killed.log"
    with pytest.raises(Crash):
        tsbo(dies_at_the_tenth, SPACE, FAST, make_storage(None, path), "s")
    finished = [dict(p) for p in calls[:9]]
    calls.clear()
    resumed = tsbo(
        lambda p: (calls.append(p), bowl(p))[1], SPACE, FAST, make_storage(None, path), "s"
    )
    assert len(calls) == 14 - 9  # only what was missing, the interrupted one included
    assert not any(c == f for c in calls for f in finished)
    # re-seeding per evaluation makes the resumed history the uninterrupted one
    assert [t.value for t in resumed.evaluated] == pytest.approx(
        [t.value for t in reference.evaluated], rel=1e-9
    )


def test_failed_evaluations_do_not_stop_the_study(tmp_path) -> None:
    def diverges_for_large_a(p):
        return math.nan if p["a"] > 10.0 else bowl(p)

    result = tsbo(diverges_for_large_a, SPACE, FAST, make_storage(None, tmp_path / "f.log"), "f")
    assert len(result.evaluated) == 14
    failed = [t for t in result.evaluated if t.value is None]
    assert failed and all(t.params["a"] > 10.0 for t in failed)
    assert result.best.params["a"] <= 10.0


def test_skopt_backend_two_stages_and_resume(tmp_path) -> None:
    log_path = tmp_path / "sk.jsonl"
    s = bo(n_stage1=6, n_stage2=5, n_startup=3, n_startup_stage2=1, seed=2)
    calls = []

    def f(p):
        calls.append(p)
        return math.nan if p["b"] > 50 else bowl(p)

    result = skopt_tsbo(f, SPACE, s, log_path)
    assert len(calls) == 11 and result.box_stage2 is not None
    assert sum(1 for _ in log_path.open()) == 11
    calls.clear()
    again = skopt_tsbo(f, SPACE, s, log_path)
    assert calls == [] and again.best.value == result.best.value


class Recorder:
    """A TrialTracker that keeps what it saw, and whether an evaluation ran inside its trial."""

    def __init__(self) -> None:
        self.open: tuple | None = None
        self.seen: list[dict] = []

    @contextlib.contextmanager
    def trial(self, number, params, study=""):
        self.open = (number, study)
        yield
        self.open = None

    def epoch(self, epoch, train_loss, val_loss):  # pragma: no cover - networks only
        raise AssertionError("a tuning evaluation has no epochs")

    def end(self, state, value, attrs, step=None):
        assert self.open is not None, "end() outside the trial's context"
        number, study = self.open
        cost = attrs.get("train_cost")
        self.seen.append(dict(number=number, study=study, state=state, value=cost, step=step))


@pytest.mark.parametrize("backend", ["optuna", "skopt"])
def test_each_evaluation_is_reported_while_it_runs(tmp_path, backend) -> None:
    recorder = Recorder()
    inside = []

    def f(p):
        inside.append(recorder.open is not None)
        return math.nan if p["a"] > 100.0 else bowl(p)

    if backend == "optuna":
        storage = make_storage(None, tmp_path / "t.log")
        result = tsbo(f, SPACE, FAST, storage, "t", tracker=recorder)
    else:
        result = skopt_tsbo(f, SPACE, FAST, tmp_path / "t.jsonl", tracker=recorder, study_name="t")
    assert all(inside) and len(inside) == 14 == len(recorder.seen)
    for stage, n in ((1, 8), (2, 6)):
        seen = [r for r in recorder.seen if r["study"] == f"t-stage{stage}"]
        # step is the evaluation's rank in its stage; the value is the one the study recorded
        assert [r["step"] for r in seen] == list(range(1, n + 1))
        recorded = {t.number: t.value for t in result.evaluated if t.stage == stage}
        for r in seen:
            assert (r["state"] == "FAIL") == (recorded[r["number"]] is None)
            if recorded[r["number"]] is not None:
                assert r["value"] == pytest.approx(recorded[r["number"]])


def test_random_search_baseline_is_seeded() -> None:
    a = random_search(bowl, SPACE, 5, seed=3)
    b = random_search(bowl, SPACE, 5, seed=3)
    assert [t.params for t in a.trials] == [t.params for t in b.trials]


# ------------------------------------------------------------------ the filter objective

TRUTH = Vehicle(c_front=1.05e5, c_rear=1.45e5, mu=0.8)
MODEL = Vehicle(c_front=1.15e5, c_rear=1.6e5, mu=0.95)  # a deliberately imperfect tyre


def test_search_space_caps_r_max_below_the_nominal_sigma() -> None:
    c = FilterConfig("ukf_tyre", sigma_fy_front=80.0, sigma_fy_rear=120.0)
    space = search_space(c, BOX)
    assert set(space) == {"sigma_vy", "sigma_r", "tr", "tr_low_ratio", "r_max", "slope"}
    assert space["r_max"][1] == pytest.approx(0.95 * 80.0)
    assert set(search_space(FilterConfig("ekf"), BOX)) == {"sigma_vy", "sigma_r"}


def test_tuning_lowers_the_filter_cost(tmp_path) -> None:
    frames = {
        f"m{i}": synthetic_frame(TRUTH, seed=i, duration_s=12.0, delta_amplitude=0.03 + 0.02 * i)
        for i in range(3)
    }
    base = FilterConfig("ekf", vehicle=MODEL, sigma_ay=0.1, sigma_yaw_rate=0.003)
    objective = FilterObjective(base, pack(frames, AY_NL), w_nl=0.5)
    default_cost = objective({"sigma_vy": base.sigma_vy, "sigma_r": base.sigma_r})
    s = bo(n_stage1=10, n_stage2=6, n_startup=5, n_startup_stage2=3, seed=1)
    result = tsbo(
        objective, search_space(base, BOX), s, make_storage(None, tmp_path / "e.log"), "e"
    )
    assert result.best.value < 0.8 * default_cost


# ------------------------------------------------------------------ the stage

TINY_TUNE = {
    "n_stage1": 5,
    "n_stage2": 4,
    "n_stage1_tyre": 5,
    "n_stage2_tyre": 4,
    "n_startup": 3,
    "n_startup_stage2": 2,
    "sampler": "tpe",
    "log_trials": True,
}


@pytest.fixture()
def workdir(tmp_path, monkeypatch):
    from tests.test_identify import write_canonical

    frames = [
        (
            f"m{i:02d}",
            synthetic_frame(
                TRUTH, seed=40 + i, duration_s=10.0, delta_amplitude=0.02 + 0.015 * (i % 5)
            ),
        )
        for i in range(8)
    ]
    ids = [m for m, _ in frames]
    write_canonical(tmp_path, frames, {"train": ids[:5], "val": ids[5:7], "test": ids[7:]})
    (tmp_path / "models").mkdir()
    (tmp_path / "models" / "vehicle.json").write_text(json.dumps({"vehicle": MODEL.to_dict()}))
    params = {"seed": 3, "tune": repo_section("tune", **TINY_TUNE), "evaluate": {"ay_nl": AY_NL}}
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path / 'mlflow.db'}")
    return tmp_path


def _closed_port() -> int:
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def test_a_tracking_outage_costs_the_runs_not_the_stage(workdir, monkeypatch, capsys) -> None:
    """The tracking server down (nothing listens on its port): the tune stage still writes its
    model, report and study, with one warning that says what was not logged and how the
    evaluation is logged later; with the server back, the next stage logs again."""
    from pipeline import tracking
    from stages import tune

    monkeypatch.setattr(tracking.runs, "_offline", None)  # restored after the test
    down = f"http://127.0.0.1:{_closed_port()}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", down)
    assert tracking.probe() is not None and down in tracking.probe()
    assert tune.main(["ukf"]) == 0
    assert (workdir / "models/filters/ukf.json").is_file()
    assert json.loads((workdir / "reports/tuning/ukf.json").read_text())["n_evaluations"] == 9
    # the stage's log (setup_logging: stderr)
    warning = [line for line in capsys.readouterr().err.splitlines() if "tracking is off" in line]
    assert len(warning) == 1 and down in warning[0] and "stages.log_results" in warning[0]
    assert not (workdir / "mlflow.db").exists()
    # back up (a local store here): the next stage run logs as usual
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{workdir / 'mlflow.db'}")
    assert tune.main(["ekf"]) == 0 and tracking.offline() is None
    assert (workdir / "mlflow.db").exists()


def test_the_probe_calls_any_answer_a_server(tmp_path, monkeypatch) -> None:
    import http.server
    import threading

    from pipeline import tracking

    server = http.server.HTTPServer(("127.0.0.1", 0), http.server.BaseHTTPRequestHandler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        # it answers 501 to everything: a server that answers is not an outage
        monkeypatch.setenv("MLFLOW_TRACKING_URI", f"http://127.0.0.1:{server.server_port}")
        assert tracking.probe() is None
    finally:
        server.shutdown()
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path / 'x.db'}")
    assert tracking.probe() is None


def test_tune_stage_outputs_resume_and_mlflow(workdir, monkeypatch) -> None:
    import mlflow

    # a tiny study's stage run lasts about a second: sample often enough to log within it
    monkeypatch.setenv("MLFLOW_SYSTEM_METRICS_SAMPLING_INTERVAL", "0.1")

    from pipeline.estimators.filters import load_filter
    from stages import tune

    assert tune.main(["ukf_tyre"]) == 0
    report = json.loads((workdir / "reports" / "tuning" / "ukf_tyre.json").read_text())
    assert report["n_evaluations"] == 9 and report["n_new_evaluations"] == 9
    assert len(report["trials"]) == 9 and report["validation"]["rmse"] > 0
    flt = load_filter(workdir / "models" / "filters" / "ukf_tyre.json")
    assert flt.config.with_tuned(report["best"]["params"]) == flt.config
    assert flt.config.sigma_ay == pytest.approx(report["observation_noise"]["sigma_ay"])
    # a rerun finds the finished study and evaluates nothing new
    assert tune.main(["ukf_tyre"]) == 0
    again = json.loads((workdir / "reports" / "tuning" / "ukf_tyre.json").read_text())
    assert again["n_new_evaluations"] == 0 and again["best"] == report["best"]
    mlflow.set_tracking_uri(f"sqlite:///{workdir / 'mlflow.db'}")
    runs = mlflow.search_runs(experiment_names=["sideslip-pipeline"])
    parents = runs[runs["tags.mlflow.parentRunId"].isna()].sort_values("start_time")
    # the rerun evaluated nothing, so it logged no trial: each evaluation is one run, once
    assert len(parents) == 2 and len(runs) == 2 + 9
    assert np.isclose(parents["metrics.val_rmse"].iloc[0], report["validation"]["rmse"])
    # a long stage's run has system metrics and the manoeuvres it fitted and selected on
    assert "metrics.system/cpu_utilization_percentage" in parents.columns
    run = mlflow.get_run(parents["run_id"].iloc[0])
    contexts = {i.tags[0].value: i.dataset.name for i in run.inputs.dataset_inputs}
    assert contexts == {"train": "train", "val": "val"}
    children = runs[runs["tags.mlflow.parentRunId"].notna()].sort_values("start_time")
    assert (children["tags.mlflow.parentRunId"] == parents["run_id"].iloc[0]).all()
    assert (children["tags.stage"] == "tune").all() and (
        children["tags.estimator"] == "ukf_tyre"
    ).all()
    assert set(children["tags.study"]) == {f"{report['study']}-stage1", f"{report['study']}-stage2"}
    # logged while they ran: each trial opens after the previous one closed, inside the parent
    start, end = children["start_time"].to_numpy(), children["end_time"].to_numpy()
    assert (end >= start).all() and (start[1:] >= end[:-1]).all()
    assert start[0] >= parents["start_time"].iloc[0] and end[-1] <= parents["end_time"].iloc[0]
    by_name = {t["number"]: t for t in report["trials"] if t["stage"] == 2}
    client = mlflow.MlflowClient()
    for _, run in children.iterrows():
        if run["tags.study"].endswith("stage2"):
            trial = by_name[int(run["tags.trial"])]
            assert run["metrics.train_cost"] == pytest.approx(trial["train_cost"])
            assert run["metrics.val_cost"] == pytest.approx(trial["val_cost"])
        (cost,) = client.get_metric_history(run["run_id"], "train_cost")
        assert cost.step == int(run["metrics.evaluation"]) >= 1


def test_tune_stage_writes_every_output_not_applicable_with_forces_on_some_manoeuvres(
    workdir,
) -> None:
    import pandas as pd

    from stages import tune

    logs = sorted((workdir / "data" / "clean").glob("m*.parquet"))
    for path in logs[:1]:  # forces on every manoeuvre but one
        pd.read_parquet(path).drop(columns=list(WHEEL_FORCES)).to_parquet(path, index=False)
    assert tune.main(["ekf_tyre"]) == 0
    blob = json.loads((workdir / "models" / "filters" / "ekf_tyre.json").read_text())
    reason = blob["not_applicable"]
    assert reason.startswith("not applicable: the wheel-force channels are on") and "only" in reason
    report = json.loads((workdir / "reports" / "tuning" / "ekf_tyre.json").read_text())
    assert report == blob
    # the declared study output exists (DVC checks it) and holds no trial
    assert (workdir / "studies" / "tune" / "ekf_tyre.log").read_text() == ""


def test_default_box_and_optional_observation_noise() -> None:
    # the measured plateau of sigma_vy (flat below ~1e-5) and the sigma_r minimum (~3e-4)
    # lie inside params.yaml's box, not on its edge
    assert BOX["sigma_vy"][0] <= 1e-6 and BOX["sigma_r"][0] <= 1e-5
    c = FilterConfig("ukf_tyre", sigma_fy_front=80.0, sigma_fy_rear=120.0)
    bounds = {"sigma_ay": [0.03, 3.0], "sigma_fy": [20.0, 2000.0]}
    space = search_space(c, BOX, bounds)
    assert {"sigma_ay", "sigma_fy"} <= set(space) and "sigma_yaw_rate" not in space
    assert space["r_max"][1] == pytest.approx(0.95 * 20.0)
    assert "sigma_fy" not in search_space(FilterConfig("ekf"), BOX, bounds)
    tuned = c.with_tuned({"sigma_fy": 500.0, "sigma_ay": 0.4})
    assert (tuned.sigma_fy_front, tuned.sigma_fy_rear, tuned.sigma_ay) == (500.0, 500.0, 0.4)
    assert tuned.with_tuned({"sigma_fy": 500.0, "sigma_ay": 0.4}) == tuned  # idempotent


# ------------------------------------------------------------------ the library entry point


def _frames(n: int, first_seed: int, tyre: bool = True) -> dict:
    frames = {
        f"m{first_seed + i:02d}": synthetic_frame(
            TRUTH, seed=first_seed + i, duration_s=10.0, delta_amplitude=0.02 + 0.015 * (i % 5)
        )
        for i in range(n)
    }
    return frames if tyre else {k: f.drop(columns=list(WHEEL_FORCES)) for k, f in frames.items()}


def _settings(**kw):
    from pipeline.settings import from_params
    from pipeline.tuning.tune_settings import TuneSettings

    return from_params(TuneSettings, repo_section("tune", **{**TINY_TUNE, **kw}), "tune")


def test_tune_filter_chooses_on_validation_among_the_top_k(tmp_path) -> None:
    from pipeline.tuning.tune import tune_filter

    train, val = _frames(4, 60), _frames(2, 70)
    settings = _settings(top_k_validation=3)
    tuning = tune_filter("ekf", train, val, MODEL, settings, 3, tmp_path / "ekf.log", AY_NL)
    evaluated = tuning.result.evaluated
    assert len(evaluated) == 9 and tuning.study.startswith("ekf-")
    top = sorted((t for t in evaluated if t.value is not None), key=lambda t: t.value)[:3]
    assert tuning.best in top
    assert tuning.val_cost[tuning.chosen] == min(tuning.val_cost[evaluated.index(t)] for t in top)
    cal = tuning.calibration  # params.yaml calibrates beta_std on validation
    std = {"std_scale": cal["scale"], "std_floor": cal["floor_rad"]}
    assert tuning.config == tuning.base.with_tuned({**tuning.best.params, **std})
    # observation noise from the training set only; the report and provenance say it all
    report = tuning.report()
    assert report["observation_noise"] == tuning.noise and "sigma_fy_front" in tuning.noise
    assert tuning.config.sigma_fy_front == FilterConfig("ekf").sigma_fy_front  # Y1: unused
    assert report["best"]["val_cost"] == tuning.val_cost[tuning.chosen]
    assert report["validation"] == pytest.approx(tuning.provenance()["validation"], nan_ok=True)
    assert tuning.metrics()["val_rmse"] == report["validation"]["rmse"]
    assert json.loads(json.dumps(tuning.params(3)))["bo"]["seed"] == 3

    # the same settings and data resume the same study; other data is another study
    again = tune_filter("ekf", train, val, MODEL, settings, 3, tmp_path / "ekf.log", AY_NL)
    assert again.study == tuning.study and again.result.n_evaluations == 0
    assert again.best.params == tuning.best.params
    other = tune_filter("ekf", _frames(4, 61), val, MODEL, settings, 3, tmp_path / "ekf.log", AY_NL)
    assert other.study != tuning.study and other.result.n_evaluations == 9
    # a worker evaluates and chooses nothing
    worker = tune_filter(
        "ekf", train, val, MODEL, _settings(n_stage2=5), 3, tmp_path / "w.log", AY_NL, worker=True
    )
    assert worker is None


def test_the_non_linear_range_of_evaluate_reaches_the_tuning_cost() -> None:
    """params.yaml evaluate.ay_nl is what the tune stage's cost counts as non-linear: another
    threshold gives another cost for the same filter (issue 23: a constant shadowed it)."""
    from pipeline.tuning.tune_problem import tuning_problem

    train, val = _frames(3, 80), _frames(2, 90)
    settings = _settings()
    paper = tuning_problem("ekf", train, val, MODEL, settings, AY_NL)
    lower = tuning_problem("ekf", train, val, MODEL, settings, 1.0)
    ay = np.abs(np.concatenate([f["ay"].to_numpy() for f in train.values()]))
    assert (paper.train.nonlinear == (ay >= AY_NL)).all()
    assert (lower.train.nonlinear == (ay >= 1.0)).all()
    assert paper.train.nonlinear.sum() < lower.train.nonlinear.sum()
    theta = {"sigma_vy": paper.base.sigma_vy, "sigma_r": paper.base.sigma_r}
    assert paper.objective()(theta) != pytest.approx(lower.objective()(theta), rel=1e-6)
    assert paper.val_objective()(theta) != pytest.approx(lower.val_objective()(theta), rel=1e-6)


def test_tune_settings_are_read_strictly() -> None:
    from pipeline.settings import SettingsError

    with pytest.raises(SettingsError, match=r"unknown key 'tune\.n_stage_1'"):
        _settings(n_stage_1=3)
    section = repo_section("tune")
    del section["grace_period_s"]
    from pipeline.settings import from_params
    from pipeline.tuning.tune_settings import TuneSettings

    with pytest.raises(SettingsError, match=r"'tune\.grace_period_s' is missing"):
        from_params(TuneSettings, section, "tune")
    with pytest.raises(SettingsError, match="backend 'hyperopt'"):
        _settings(backend="hyperopt")
    with pytest.raises(SettingsError, match="sampler 'cmaes'"):
        _settings(sampler="cmaes")


def test_the_tune_stage_says_a_typo_in_one_line_and_exits_2(workdir) -> None:
    params = yaml.safe_load((workdir / "params.yaml").read_text())
    params["tune"]["n_stage_1"] = 3
    (workdir / "params.yaml").write_text(yaml.safe_dump(params))
    import subprocess
    import sys

    from tests.repo_params import REPO

    proc = subprocess.run(
        [sys.executable, "-m", "stages.tune", "ekf"],
        cwd=workdir,
        env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"},
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "unknown key 'tune.n_stage_1'" in proc.stderr and "Traceback" not in proc.stderr


def test_the_beta_innovation_cost_and_the_consistency_penalty_by_hand() -> None:
    from pipeline.metrics import nees_bounds
    from pipeline.tuning.objective import CostSpec, consistency_excess, cost_of

    k = {
        "rmse": np.array([0.3, 0.3]),
        "rmse_nl": np.array([0.5, np.nan]),
        "rms_innov_ay": np.array([0.2, 0.4]),
        "rms_innov_yaw_rate": np.array([0.01, 0.01]),
        "anis": np.array([2.0, 200.0]),  # Y1: nz = 2, so 1.0 and 100 normalised
        "anees": np.array([1.0, 1e4]),
    }
    assert cost_of(k, 0.5) == pytest.approx([0.55, 0.3])  # the beta cost, unchanged
    scales = {"beta_deg": 2.0, "ay": 4.0, "yaw_rate": 0.1}
    spec = CostSpec("beta_innovation", scales=scales, nz=2)
    expected = [(0.55 / 2 + 0.2 / 4 + 0.01 / 0.1) / 3, (0.3 / 2 + 0.4 / 4 + 0.01 / 0.1) / 3]
    assert cost_of(k, 0.5, spec) == pytest.approx(expected)
    # inside both chi-square bounds: no penalty; outside: the log-distance to the upper bounds
    _, nis_hi = nees_bounds(20 * 2)
    _, nees_hi = nees_bounds(20)
    excess = consistency_excess(k, 2, 20)
    assert excess[0] == 0.0
    assert excess[1] == pytest.approx(math.log(100 / nis_hi) + math.log(1e4 / nees_hi))
    penalised = cost_of(k, 0.5, CostSpec("beta", consistency_weight=0.1, nz=2), n_manoeuvres=20)
    assert penalised == pytest.approx([0.55, 0.3 + 0.1 * excess[1]])
    with pytest.raises(ValueError, match="signal scales"):
        CostSpec("beta_innovation")


def test_tune_filter_with_the_tsbo_cost_calibrates_beta_std_on_validation(tmp_path) -> None:
    from pipeline.tuning.objective import cost_of
    from pipeline.tuning.tune import tune_filter

    train, val = _frames(4, 60), _frames(2, 70)
    settings = _settings(
        cost="beta_innovation",
        consistency_weight=0.1,
        calibrate_std=True,
        noise_box=3.0,
        mu_box=1.2,
    )
    tuning = tune_filter("ekf", train, val, MODEL, settings, 3, tmp_path / "ekf.log", AY_NL)
    assert {"sigma_ay", "sigma_yaw_rate"} <= set(tuning.space)  # R tuned in the box
    lo, hi = tuning.space["sigma_ay"]
    assert hi / lo == pytest.approx(9.0) and lo * 3 == pytest.approx(tuning.noise["sigma_ay"])
    # the friction is tuned around the identified one, and the chosen filter's tyre carries it
    assert tuning.space["mu"] == pytest.approx((MODEL.mu / 1.2, MODEL.mu * 1.2))
    assert tuning.config.vehicle.mu == tuning.best.params["mu"] != MODEL.mu
    n_val = len(val)
    assert tuning.val_cost == pytest.approx(
        cost_of(tuning.val_kpis, 0.5, tuning.spec, n_val), nan_ok=True
    )
    cal = tuning.calibration
    assert cal["fitted_on"] == "validation" and cal["n_manoeuvres"] == n_val
    assert abs(math.log(cal["after"]["anees"])) < abs(math.log(cal["before"]["anees"]))
    config = tuning.config
    assert (config.std_scale, config.std_floor) == (cal["scale"], cal["floor_rad"])
    assert tuning.report()["beta_std_calibration"] == cal
    with pytest.raises(ValueError, match="tune.cost"):
        _settings(cost="innovation")
