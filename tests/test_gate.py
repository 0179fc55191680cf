"""The regression gate passes equal or better metrics and fails worse or missing ones."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline.gate import Tolerance, compare, markdown_table

REPO = Path(__file__).resolve().parents[1]
BASE = {"ekf": {"rmse": 0.40, "me": 1.30}, "ukf": {"rmse": 0.38, "me": 1.10}}


def test_within_tolerance_passes():
    current = {"ekf": {"rmse": 0.42, "me": 1.29}, "ukf": {"rmse": 0.30, "me": 1.0}}
    rows = compare(current, BASE, Tolerance(relative=0.05, absolute=0.0))
    assert not any(r.regressed for r in rows)


def test_worse_beyond_tolerance_fails_and_table_says_which():
    current = {"ekf": {"rmse": 0.43, "me": 1.30}, "ukf": {"rmse": 0.38, "me": 1.10}}
    rows = compare(current, BASE, Tolerance(relative=0.05, absolute=0.0))
    assert [(r.estimator, r.kpi) for r in rows if r.regressed] == [("ekf", "rmse")]
    table = markdown_table(rows)
    assert "| ekf | rmse | 0.4000 | 0.4300 | +0.0300 | 0.4200 | REGRESSED |" in table


def test_missing_estimator_or_nan_is_a_regression():
    rows = compare(
        {"ekf": {"rmse": float("nan"), "me": 1.3}}, BASE, Tolerance(relative=0.05, absolute=0.01)
    )
    regressed = {(r.estimator, r.kpi) for r in rows if r.regressed}
    assert regressed == {("ekf", "rmse"), ("ukf", "rmse"), ("ukf", "me")}


def test_new_estimator_is_not_a_regression():
    rows = compare({**BASE, "rnn": {"rmse": 0.3}}, BASE, Tolerance(relative=0.05, absolute=0.01))
    assert not any(r.regressed for r in rows)
    assert any(r.estimator == "rnn" and r.baseline is None for r in rows)


def test_tolerance_is_read_strictly():
    from pipeline.settings import SettingsError, from_params

    assert from_params(Tolerance, {"relative": 0.05, "absolute": 0.01}, "gate").absolute == 0.01
    with pytest.raises(SettingsError, match="gate.absolute"):
        from_params(Tolerance, {"relative": 0.05}, "gate")
    with pytest.raises(SettingsError, match="gate.relative"):
        Tolerance(relative=-1.0, absolute=0.0)


@pytest.mark.parametrize("worse,code", [(False, 0), (True, 1)])
def test_gate_command_exit_code(tmp_path, worse, code):
    (tmp_path / "reports").mkdir()
    current = {
        k: {m: v * (1.5 if worse else 1.0) for m, v in kpis.items()} for k, kpis in BASE.items()
    }
    (tmp_path / "reports/metrics.json").write_text(json.dumps(current))
    (tmp_path / "baseline.json").write_text(json.dumps(BASE))
    (tmp_path / "params.yaml").write_text((REPO / "params.yaml").read_text())
    proc = subprocess.run(
        [sys.executable, "-m", "stages.gate", "--baseline", "baseline.json"],
        cwd=tmp_path,
        env={**os.environ, "PYTHONPATH": str(REPO)},
        capture_output=True,
        text=True,
    )
    assert proc.returncode == code, proc.stderr
    assert "| estimator | KPI |" in proc.stdout
    assert ("REGRESSED" in proc.stdout) == worse
