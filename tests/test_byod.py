"""A user's own campaign through the whole DAG, with the README's commands as written.

The campaign is generated at test time (pipeline.sim.campaign): another car (a 1250 kg
hatchback), one manoeuvre type, no wheel forces, an empty esc column, CSV logs at 100 Hz and
MAT logs at 50 Hz. The README's campaign file and its command block are extracted from
README.md, so the test and the README cannot drift apart, and run verbatim from a plain shell
(no venv on PATH, no PYTHONPATH) in a fresh git + DVC copy of the project on the tiny profile.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import textwrap
from pathlib import Path

import pandas as pd
import pytest
import yaml

from pipeline.clean import segment_origin
from pipeline.schema import NO_TYRE_FORCES
from pipeline.sim.campaign import write_campaign
from tests.scratch import scratch_project

# a whole DAG beside the smoke run's: make test-scenarios, not make test
pytestmark = pytest.mark.scenario
REPO = Path(__file__).resolve().parents[1]
TYRE_VARIANTS = ("ekf_tyre", "ukf_tyre", "ffnn_tyre", "rnn_tyre", "hybrid_tyre")


def readme_block(marker: str, language: str) -> str:
    """The fenced block that follows `<!-- marker` in README.md, dedented."""
    text = (REPO / "README.md").read_text()
    start = text.index(f"<!-- {marker}")
    match = re.compile(rf"```{language}\n(.*?)\n\s*```", re.S).search(text, start)
    assert match, f"README.md: no ```{language} block after '{marker}'"
    return textwrap.dedent(match.group(1))


def plain_shell_env() -> dict[str, str]:
    """The environment of a shell in which nobody activated the venv."""
    venv_bin = str(REPO / ".venv/bin")
    path = [p for p in os.environ["PATH"].split(os.pathsep) if p and p != venv_bin]
    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "PYTHONPATH")}
    env.pop("MLFLOW_TRACKING_URI", None)
    return {**env, "PATH": os.pathsep.join(path)}


# a hang's limit, not a speed test: the campaign's whole repro took 525 s on an idle 2-core
# machine (the causal protocol and its registered models included), more beside the suite's
# other worker, and past 1500 s beside two other DAG runs (measured)
def shell(line: str, cwd: Path, timeout: int = 3000) -> subprocess.CompletedProcess:
    return subprocess.run(
        ["bash", "-c", line],
        cwd=cwd,
        env=plain_shell_env(),
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def merge_campaigns(target: Path, parts: list[Path]) -> None:
    """Logs of several generated campaigns in one folder, with one catalogue."""
    target.mkdir(parents=True, exist_ok=True)
    rows = []
    for k, part in enumerate(parts):
        catalogue = pd.read_csv(part / "catalogue.csv", dtype=str, keep_default_na=False)
        for row in catalogue.to_dict("records"):
            name = f"part{k}_{row['file']}"
            shutil.move(part / row["file"], target / name)
            rows.append({**row, "file": name, "manoeuvre_id": f"part{k}_{row['manoeuvre_id']}"})
        shutil.copy(part / "channel_map.yaml", target / "channel_map.yaml")
    pd.DataFrame(rows).to_csv(target / "catalogue.csv", index=False)


@pytest.fixture(scope="module")
def project(tmp_path_factory) -> tuple[Path, dict[str, subprocess.CompletedProcess]]:
    base = tmp_path_factory.mktemp("byod")
    root = scratch_project(base / "project", ignore="/data/raw\n", link_venv=True)
    campaign = yaml.safe_load(readme_block("byod-campaign", "yaml"))
    parts = []
    # as loggers write them: dropouts of 10-100 ms in every log, the MAT parts a test bench's
    # nested structs in MATLAB v5 and v7.3 (HDF5), a test car's sensors (vibration, the IMU
    # on the tunnel, which the README's campaign compensates: compensate.lever_arm)
    layouts = (
        ("csv", 100.0, "flat", 6),
        ("mat", 50.0, "nested", 3),
        ("mat", 50.0, "nested_v73", 3),
    )
    for k, (fmt, rate, layout, n) in enumerate(layouts):
        files = write_campaign(
            base / f"part{k}",
            types={"lane_change": n},
            seed=11 + k,
            fmt=fmt,
            rate_hz=rate,
            forces=False,
            esc_column="empty",
            max_duration_s=10.0,
            dropouts=2,
            mat_layout=layout,
            sensors="test_track",
        )
        parts.append(files.out_dir)
    merge_campaigns(root / campaign["data"]["log_dir"], parts)
    (root / "my_campaign.yaml").write_text(readme_block("byod-campaign", "yaml"))
    results = {}
    for line in readme_block("byod-commands", "bash").splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            results[line] = shell(line, root)
    return root, results


@pytest.mark.slow
def test_every_readme_command_succeeds_from_a_plain_shell(project):
    root, results = project
    assert any("dvc repro" in line for line in results)
    for line, proc in results.items():
        out = proc.stdout + proc.stderr
        assert proc.returncode == 0, f"{line}:\n{out[-4000:]}"
        assert "Traceback" not in out, f"{line}:\n{out[-4000:]}"


@pytest.mark.slow
def test_the_simulator_is_not_part_of_the_dag(project):
    root, _ = project
    stages = shell(".venv/bin/dvc stage list", root).stdout
    assert "simulate" not in stages and "ingest" in stages
    assert not (root / "data/raw/proving_ground").exists()
    manifest = pd.read_parquet(root / "data/clean/manifest.parquet")
    assert set(manifest["type"]) == {"lane_change"} and manifest["esc"].isna().all()
    # the 12 logs, some of them in segments cut at their dropouts
    assert manifest["manoeuvre_id"].map(segment_origin).nunique() == 12


@pytest.mark.slow
def test_no_sample_outside_a_dropout_is_lost_and_segments_stay_in_one_subset(project):
    root, _ = project
    report = json.loads((root / "reports/clean.json").read_text())
    assert report["n_manoeuvres_split"] >= 1 and report["n_segments_out"] > 12
    for manoeuvre_id, entry in report["manoeuvres"].items():
        removed = entry["removed"]
        # a dropout blanks every channel: its samples are the largest NaN count of any channel
        hole = max((r.get("nan_burst_removed", 0) for r in removed.values()), default=0)
        slow = removed.get("vx", {}).get("below_vx_min", 0)
        short = removed.get("all", {}).get("segment_shorter_than_min_samples", 0)
        assert entry["n_in"] - entry["n_out"] == hole + slow + short, (manoeuvre_id, entry)
    split = json.loads((root / "data/split.json").read_text())
    subset_of = {i: k for k, ids in split.items() for i in ids}
    by_origin: dict[str, set[str]] = {}
    for i, subset in subset_of.items():
        by_origin.setdefault(segment_origin(i), set()).add(subset)
    assert all(len(subsets) == 1 for subsets in by_origin.values()), by_origin


@pytest.mark.slow
def test_the_car_is_the_users(project):
    root, _ = project
    vehicle = json.loads((root / "models/vehicle.json").read_text())
    assert json.dumps(vehicle).count("1250") >= 1, vehicle
    # and so is its IMU: clean moved its accelerations to the CG, by what the lever arm makes
    done = json.loads((root / "reports/clean.json").read_text())["compensation"]
    assert done["applied"] == ["lever_arm"] and done["imu_position_m"] == [-0.45, -0.15]
    assert 0.05 < done["rms_correction"]["correction_lever_arm_ay"] < 1.0, done


@pytest.mark.slow
def test_tyre_variants_are_not_applicable_everywhere(project):
    root, _ = project
    metrics = json.loads((root / "reports/metrics.json").read_text())
    assert set(metrics) == {"ekf", "ukf", "ffnn", "rnn", "hybrid"}
    for name in TYRE_VARIANTS:
        kind = {"e": "filters", "u": "filters", "f": "networks", "r": "networks"}.get(name[0])
        if kind == "filters":
            blob = json.loads((root / f"models/filters/{name}.json").read_text())
        else:
            folder = "hybrids" if name.startswith("hybrid") else "networks"
            blob = json.loads((root / f"models/{folder}/{name}/not_applicable.json").read_text())
        assert blob["not_applicable"] == NO_TYRE_FORCES, name
    details = json.loads((root / "reports/kpi_details.json").read_text())
    assert all(details["skipped"][n] == NO_TYRE_FORCES for n in TYRE_VARIANTS)
    tables = (root / "reports/kpi_tables.md").read_text()
    findings = (root / "reports/findings.md").read_text()
    assert NO_TYRE_FORCES in tables and NO_TYRE_FORCES in findings
    assert "**not applicable**" in findings  # the tyre-force claims
    # 12 manoeuvres of one type: a test set of 1-2, below evaluate.min_test_manoeuvres
    assert "too few test manoeuvres" in findings


@pytest.mark.slow
def test_a_second_repro_is_a_no_op(project):
    root, _ = project
    proc = shell(".venv/bin/dvc repro", root)
    assert proc.returncode == 0, proc.stderr[-3000:]
    # only the MLflow logging runs (always_changed in dvc.yaml), and it logs nothing new
    assert re.findall(r"Running stage '([^']+)'", proc.stdout) == ["log_results"], proc.stdout
    assert "already in the store" in proc.stdout + proc.stderr
    status = shell(".venv/bin/dvc status", root).stdout
    assert "changed" not in status.replace("log_results:\n\talways changed", ""), status


@pytest.mark.slow
def test_predict_with_an_untuned_tyre_variant_is_one_line(project):
    root, _ = project
    log = next((root / "data/raw/my_campaign").glob("*.csv"))
    proc = shell(
        f".venv/bin/sideslip predict --estimator ukf_tyre --log {log} --channel-map "
        f"data/raw/my_campaign/channel_map.yaml --out beta.csv",
        root,
    )
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr and "not applicable" in proc.stderr
    proc = shell(
        f".venv/bin/sideslip predict --estimator ukf --log {log} --channel-map "
        f"data/raw/my_campaign/channel_map.yaml --out beta.csv",
        root,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert len(pd.read_csv(root / "beta.csv")) > 100
