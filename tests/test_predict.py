import numpy as np
import pandas as pd
import pytest
import yaml

from pipeline import cli, predict
from pipeline.clean import CleanConfig, clean_manoeuvre
from pipeline.estimators.filter_config import FilterConfig
from pipeline.estimators.filters import load_filter, save_filter
from pipeline.estimators.registry import model_path
from pipeline.schema import WHEEL_FORCES, DataError

VENDOR = {  # canonical column -> (vendor channel, unit)
    "vx": ("Speed", "km/h"),
    "ax": ("AccX", "m/s^2"),
    "ay": ("AccY", "m/s^2"),
    "yaw_rate": ("YawRate", "deg/s"),
    "delta": ("RoadWheelAngle", "rad"),
    "beta": ("Sideslip", "deg"),
    **{
        f"f{a}_{w}": (f"F{a}_{w.upper()}", "N")
        for w in ("fl", "fr", "rl", "rr")
        for a in ("x", "y", "z")
    },
}


def _write_log(path, n: int = 600, start_s: float = 5.0, with_forces: bool = True):
    """A vendor CSV: 1 s standing still, then a steady left turn at 15 m/s."""
    t = start_s + np.arange(n) / 100.0
    moving = np.arange(n) >= 100
    vx = np.where(moving, 15.0, 0.0)
    ay = np.where(moving, 3.0, 0.0)
    columns = {
        "time": t,
        "Speed": vx * 3.6,
        "AccX": np.zeros(n),
        "AccY": ay,
        "YawRate": np.degrees(np.where(moving, ay / 15.0, 0.0)),
        "RoadWheelAngle": np.where(moving, 0.03, 0.0),
        "Sideslip": np.where(moving, -0.2, 0.0),
    }
    if with_forces:
        for w in ("FL", "FR", "RL", "RR"):
            columns[f"Fx_{w}"] = np.zeros(n)
            columns[f"Fy_{w}"] = np.where(moving, 1400.0, 0.0)
            columns[f"Fz_{w}"] = np.full(n, 4800.0)
    pd.DataFrame(columns).to_csv(path, index=False)
    return path


def _write_map(path, columns=VENDOR):
    raw = {
        "time": {"channel": "time", "unit": "s"},
        "channels": {c: {"channel": ch, "unit": u} for c, (ch, u) in columns.items()},
    }
    path.write_text(yaml.safe_dump(raw))
    return path


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    root = tmp_path_factory.mktemp("models")
    for name in ("ekf", "ekf_tyre"):
        save_filter(FilterConfig(name=name), model_path(name, root))
    return root


def test_predict_matches_the_filter_on_the_cleaned_log_and_keeps_log_time(tmp_path, models):
    log = _write_log(tmp_path / "run.csv")
    result = predict.predict_log("ekf", log, _write_map(tmp_path / "map.yaml"), models)
    out = result.frame
    assert list(out.columns) == ["t", "beta_hat", "beta_std", "beta"]
    # the first second is standing still (vx <= 2.5 m/s) and is cut, as in training
    assert len(out) == 500 and result.clean.n_in == 600
    assert out["t"].iloc[0] == pytest.approx(1.0)
    # oracle: the filter itself on the same cleaned canonical frame
    from pipeline.io.channel_map import load_channel_map
    from pipeline.io.logs import read_log

    [frame], _ = clean_manoeuvre(
        read_log(log, load_channel_map(tmp_path / "map.yaml")), CleanConfig()
    )
    direct = load_filter(model_path("ekf", models)).predict(frame)
    np.testing.assert_array_equal(out["beta_hat"].to_numpy(), direct["beta_hat"].to_numpy())
    assert np.isfinite(out["beta_std"]).all() and (out["beta_std"] > 0).all()
    assert out["beta"].iloc[-1] == pytest.approx(np.radians(-0.2))


def test_a_logger_dropout_splits_the_log_and_both_sides_are_estimated(tmp_path, models):
    log = _write_log(tmp_path / "run.csv", n=1000)
    rows = pd.read_csv(log)
    rows.drop(index=range(500, 530)).to_csv(log, index=False)  # 0.3 s without a sample
    result = predict.predict_log("ekf", log, _write_map(tmp_path / "map.yaml"), models)
    out = result.frame
    # the 1 s at rest is cut; the rest is estimated on both sides of the hole, nothing lost
    # (the segments in the canonical time, from the log's first sample)
    assert len(out) == 900 - 30
    assert result.clean.segments == [[1.0, 4.99], [pytest.approx(5.3), 9.99]]
    assert out["t"].is_monotonic_increasing and np.isfinite(out["beta_hat"]).all()
    # the segment after the hole starts the filter afresh: it equals the filter on it alone
    after = pd.read_csv(log).iloc[500:]
    after.to_csv(tmp_path / "after.csv", index=False)
    alone = predict.predict_log("ekf", tmp_path / "after.csv", tmp_path / "map.yaml", models).frame
    np.testing.assert_array_equal(out["beta_hat"].to_numpy()[-len(alone) :], alone["beta_hat"])


def test_predict_can_run_the_estimator_step_by_step(tmp_path, models):
    """causal=True runs the library's stepper; for a filter it is the batch, bit for bit."""
    log, cmap = _write_log(tmp_path / "run.csv"), _write_map(tmp_path / "map.yaml")
    batch = predict.predict_log("ekf_tyre", log, cmap, models).frame
    steps = predict.predict_log("ekf_tyre", log, cmap, models, causal=True).frame
    pd.testing.assert_frame_equal(steps, batch)


def test_a_tyre_estimator_names_the_channel_the_log_lacks(tmp_path, models):
    log = _write_log(tmp_path / "run.csv", with_forces=False)
    with pytest.raises(DataError) as info:
        predict.predict_log("ekf_tyre", log, _write_map(tmp_path / "map.yaml"), models)
    assert info.value.channel == "Fx_FL" and str(log) in str(info.value)
    unmapped = {k: v for k, v in VENDOR.items() if not k.startswith("f")}
    with pytest.raises(DataError, match="does not map it") as info:
        predict.predict_log("ekf_tyre", log, _write_map(tmp_path / "m2.yaml", unmapped), models)
    assert info.value.channel == "fx_fl"


def test_cli_writes_csv_and_parquet_and_reports_errors(tmp_path, models, capsys):
    log = _write_log(tmp_path / "run.csv")
    cmap = _write_map(tmp_path / "map.yaml")
    common = ["predict", "--log", str(log), "--channel-map", str(cmap), "--models", str(models)]
    assert cli.main([*common, "--estimator", "ekf_tyre", "--out", str(tmp_path / "b.csv")]) == 0
    assert cli.main([*common, "--estimator", "ekf_tyre", "--out", str(tmp_path / "b.parquet")]) == 0
    csv, parquet = pd.read_csv(tmp_path / "b.csv"), pd.read_parquet(tmp_path / "b.parquet")
    np.testing.assert_allclose(csv["beta_hat"], parquet["beta_hat"], rtol=1e-8)
    assert cli.main([*common, "--estimator", "ekf", "--out", str(tmp_path / "b.txt")]) == 2
    assert "output must end in one of" in capsys.readouterr().err
    assert cli.main([*common, "--estimator", "ukf", "--out", str(tmp_path / "u.csv")]) == 2
    assert "no trained 'ukf'" in capsys.readouterr().err


def test_required_inputs_of_a_network_come_from_its_spec():
    class Net:
        name, needs_tyre_forces = "ffnn_tyre", True

        class spec:  # noqa: N801 - mimics TrainedNetwork.spec
            inputs = ("vx", "fz_fl")

    class Filter:
        name, needs_tyre_forces = "ukf_tyre", True

    assert predict.required_inputs(Net()) == ("vx", "fz_fl")
    needed = predict.required_inputs(Filter())
    assert set(needed) == {"vx", "ax", "ay", "yaw_rate", "delta", *WHEEL_FORCES}


def test_predict_compensates_the_log_as_params_yaml_says(tmp_path, models, capsys):
    """`--params`' compensate: is applied to the cleaned log before the estimator: the
    estimate is the filter's on the compensated frame; a typo there is one clear error."""
    from pipeline.compensation import CompensationConfig, compensate
    from pipeline.io.channel_map import load_channel_map
    from pipeline.io.logs import read_log

    log, cmap = _write_log(tmp_path / "run.csv"), _write_map(tmp_path / "map.yaml")
    section = {
        "can_latency": False,
        "max_latency_s": 0.2,
        "lever_arm": True,
        "imu_position": [-0.45, -0.15],
        "yaw_acceleration_hz": 5.0,
        "roll": True,
        "roll_gradient_deg_per_g": 3.5,
    }
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump({"compensate": section}))
    out = tmp_path / "beta.csv"
    common = ["predict", "--estimator", "ekf", "--log", str(log), "--channel-map", str(cmap)]
    assert (
        cli.main([*common, "--models", str(models), "--out", str(out), "--params", str(params)])
        == 0
    )
    [frame], _ = clean_manoeuvre(read_log(log, load_channel_map(cmap)), CleanConfig())
    compensated = compensate(frame, CompensationConfig(**section), 100.0, None)
    direct = load_filter(model_path("ekf", models)).predict(compensated)
    np.testing.assert_allclose(pd.read_csv(out)["beta_hat"], direct["beta_hat"], rtol=1e-8)
    plain = load_filter(model_path("ekf", models)).predict(frame)
    assert np.abs(direct["beta_hat"] - plain["beta_hat"]).max() > 1e-4  # it did something
    params.write_text(yaml.safe_dump({"compensate": {**section, "rol": True}}))
    assert (
        cli.main([*common, "--models", str(models), "--out", str(out), "--params", str(params)])
        == 2
    )
    assert "compensate.rol" in capsys.readouterr().err
