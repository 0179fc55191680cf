"""pipeline.ablation: the tuned filters scored with each sensor compensation taken out."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline import ablation, compensation
from pipeline.estimators.filter_config import FilterConfig
from pipeline.estimators.filters import SideslipFilter
from pipeline.schema import Manoeuvre
from pipeline.sim import model, realism
from pipeline.vehicle import Vehicle, synthetic_frame

RATE = 100.0
IMU_AT = (-1.0, 0.3)  # m from the CG: far enough that the lever arm's terms show in ay
CONFIG = compensation.CompensationConfig(
    can_latency=False,
    max_latency_s=0.2,
    lever_arm=True,
    imu_position=IMU_AT,
    yaw_acceleration_hz=5.0,
    roll=False,
    roll_gradient_deg_per_g=3.5,
)


def _test_set() -> list[Manoeuvre]:
    """Runs of the filter's own model, logged by an IMU at IMU_AT, then compensated."""
    out = []
    for k in range(3):
        frame = synthetic_frame(Vehicle(), seed=k, duration_s=15.0, delta_amplitude=0.06)
        truth = {name: np.zeros(len(frame)) for name in model.OUTPUT_COLUMNS}
        truth.update(t=frame["t"].to_numpy(), yaw_rate=frame["yaw_rate"].to_numpy())
        dax, day = realism.lever_arm(truth, truth["t"], (*IMU_AT, 0.0))
        logged = frame.assign(ax=frame["ax"] + dax, ay=frame["ay"] + day)
        done = compensation.compensate(logged, CONFIG, RATE, None)
        out.append(Manoeuvre(f"m{k}", "random_steer", None, done))
    return out


def test_taking_the_lever_arm_out_costs_the_filter_what_the_offset_costs_it() -> None:
    ekf = SideslipFilter(FilterConfig(name="ekf"))
    manoeuvres = _test_set()
    rows = ablation.compensation_ablation({"ekf": ekf}, manoeuvres, ay_threshold=4.0)
    assert [(r.estimator, r.without) for r in rows] == [
        ("ekf", ablation.ALL_ON),
        ("ekf", "lever_arm"),
    ]
    on, off = rows
    # the oracle: the filter on the runs as logged, scored here directly
    errors = []
    for m in manoeuvres:
        logged = compensation.uncompensated(m.data, "lever_arm")
        beta_hat = ekf.predict(logged)["beta_hat"].to_numpy()
        errors.append(np.sqrt(np.mean(np.degrees(beta_hat - logged["beta"].to_numpy()) ** 2)))
    assert off.rmse == pytest.approx(np.mean(errors), rel=1e-12)
    assert off.rmse > 1.2 * on.rmse and off.me > on.me
    text = ablation.ablation_markdown(rows)
    assert "| EKF | lever_arm |" in text and f"{100 * (off.rmse / on.rmse - 1):+.1f} %" in text


def test_without_compensations_the_section_says_so() -> None:
    frame = synthetic_frame(Vehicle(), seed=0, duration_s=5.0)
    ekf = SideslipFilter(FilterConfig(name="ekf"))
    assert (
        ablation.compensation_ablation({"ekf": ekf}, [Manoeuvre("m", "x", None, frame)], 4.0) == []
    )
    assert "No compensation is applied" in ablation.ablation_markdown([])


@pytest.mark.parametrize("name", compensation.COMPENSATIONS)
def test_applied_reads_the_correction_columns(name: str) -> None:
    frame = synthetic_frame(Vehicle(), seed=1, duration_s=3.0)
    frame[compensation.correction_column(name, "ay")] = 0.0
    assert ablation.applied([Manoeuvre("m", "x", None, frame)]) == (name,)
