"""The data stages read params.yaml strictly: a typo in a section they read ends the stage
with one line naming the key and exit code 2 (stages.common.run_stage), before any work."""

from __future__ import annotations

import importlib

import pytest
import yaml

from stages.common import run_stage
from tests.repo_params import repo_params

# (stage, its arguments, section, key, the key as mistyped)
TYPOS = [
    ("simulate", ["proving_ground"], "simulate", "n_workers", "n_worker"),
    ("ingest", [], "data", "log_dir", "logdir"),
    ("ingest", [], "ingest", "on_error", "on_eror"),
    ("ingest", [], "clean", "max_gap_s", "max_gap"),  # ingest despikes with clean's thresholds
    ("clean", [], "clean", "vx_min", "vxmin"),
    ("clean", [], "compensate", "lever_arm", "lever_arms"),
    ("filter", [], "filter", "numtaps", "num_taps"),
    ("split", [], "split", "val", "valid"),
]


def _run_with_params(stage, argv, params, tmp_path, monkeypatch, capfd) -> str:
    """Exit code 2 and no traceback; the stage's stderr."""
    monkeypatch.chdir(tmp_path)  # the stage's default paths: nothing there to read or write
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    main = importlib.import_module(f"stages.{stage}").main
    with pytest.raises(SystemExit) as exit_info:
        run_stage(lambda: main([*argv, "--params", str(tmp_path / "params.yaml")]))
    err = capfd.readouterr().err
    assert exit_info.value.code == 2, err
    assert "Traceback" not in err, err
    assert not list(tmp_path.glob("data")) and not list(tmp_path.glob("reports")), "it ran"
    return err


@pytest.mark.parametrize(
    "stage,argv,section,key,typo", TYPOS, ids=[f"{t[0]}-{t[2]}.{t[3]}" for t in TYPOS]
)
def test_a_typo_in_a_section_is_one_line_naming_the_key(
    stage, argv, section, key, typo, tmp_path, monkeypatch, capfd
):
    params = repo_params()
    params[section] = {typo if k == key else k: v for k, v in params[section].items()}
    err = _run_with_params(stage, argv, params, tmp_path, monkeypatch, capfd)
    errors = [line for line in err.splitlines() if "bad input:" in line]
    assert len(errors) == 1 and f"'{section}.{typo}'" in errors[0], err


@pytest.mark.parametrize(
    "stage,section,key,value,needle",
    [
        ("ingest", "ingest", "on_error", "ignore", "ingest.on_error is 'ignore'"),
        ("split", "split", "test", 0.2, "split fractions must be non-negative and sum to 1"),
        ("filter", "filter", "mode", "acausal", "filter mode 'acausal'"),
    ],
)
def test_a_bad_value_is_one_line_too(
    stage, section, key, value, needle, tmp_path, monkeypatch, capfd
):
    params = repo_params()
    params[section][key] = value
    err = _run_with_params(stage, [], params, tmp_path, monkeypatch, capfd)
    assert needle in err, err
