"""bench/: the repeats helper, bench.json's provenance and merge, and the repro comparison."""

from __future__ import annotations

import json
import subprocess
import sys
import types
from pathlib import Path

import pytest

import bench.__main__ as bench_main
from bench import measure
from bench.bench_repro import KeyMismatch, compare, kpi_diff, read_kpis
from bench.measure import Figure, ratio, repeat, timed


def _clock(*ticks: float):
    it = iter(ticks)
    return lambda: next(it)


def test_timed_is_the_median_of_repeats_with_min_and_max() -> None:
    calls = []
    # start/stop pairs: durations 5, 1, 3
    figure = timed(lambda: calls.append(1), 3, clock=_clock(0, 5, 10, 11, 20, 23), load=lambda: 0.5)
    assert len(calls) == 3
    assert (figure.value, figure.min, figure.max, figure.repeats) == (3, 1, 5, 3)
    assert figure.samples == (5, 1, 3)
    assert figure.load_1min == 0.5


def test_ratio_is_per_repeat_then_median() -> None:
    samples = iter([{"one": 2, "two": 1}, {"one": 4, "two": 1}, {"one": 6, "two": 4}])
    loads = iter([0.2, 1.7, 0.4])
    out = repeat(lambda: next(samples), 3, load=lambda: next(loads))
    speedup = ratio(out["one"], out["two"])
    # per repeat 2, 4, 1.5: median 2, where median(one) / median(two) would say 4
    assert (speedup.value, speedup.min, speedup.max) == (2, 1.5, 4)
    assert speedup.load_1min == 1.7  # the busiest moment of the measurement
    with pytest.raises(ValueError):
        ratio(out["one"], Figure.of([1.0]))


def test_map_keeps_min_and_max_under_a_decreasing_function() -> None:
    rate = Figure.of([1.0, 2.0, 4.0]).map(lambda s: 8 / s)
    assert (rate.value, rate.min, rate.max) == (4, 2, 8)


def test_repeat_rejects_no_repeats() -> None:
    with pytest.raises(ValueError):
        repeat(lambda: {"s": 1.0}, 0)


def test_entry_of_a_timing_and_of_a_figure_recorded_once() -> None:
    when = "2025-01-02T03:04:05+00:00"
    timing = measure.entry(Figure.of([3.0, 1.0, 2.0]), when, "abc1234", False, 0.9)
    assert timing == {
        "value": 2.0,
        "min": 1.0,
        "max": 3.0,
        "repeats": 3,
        "measured_at": when,
        "commit": "abc1234",
        "dirty": False,
        "load_1min": 0.9,
    }
    once = measure.entry(216.0, when, "abc1234", True, 0.9)
    assert once == {
        "value": 216.0,
        "measured_at": when,
        "commit": "abc1234",
        "dirty": True,
        "load_1min": 0.9,
    }


def test_merge_keeps_older_figures_with_their_own_provenance() -> None:
    old_entry = measure.entry(
        Figure.of([1.0, 2.0, 3.0]), "2024-05-01T00:00:00+00:00", "0ld", False, 3.2
    )
    old = {
        "ekf_step_us": old_entry,
        "search_total_s": 202.1,  # written before bench.json had provenance
        "filter_parallel_speedup": measure.entry(
            1.8, "2024-05-01T00:00:00+00:00", "0ld", False, 1.0
        ),
    }
    fresh = measure.entry(Figure.of([1.7, 1.6, 1.9]), "2025-06-01T00:00:00+00:00", "n3w", True, 0.4)
    merged = measure.merge(old, {"filter_parallel_speedup": fresh})
    assert merged["ekf_step_us"] == old_entry
    assert merged["search_total_s"] == {
        "value": 202.1,
        "measured_at": "unknown",
        "commit": "unknown",
    }
    assert merged["filter_parallel_speedup"] == fresh
    assert list(merged) == sorted(merged)
    # bench.json's text: one figure a line, the value first, and it reads back the same
    text = measure.dumps(merged)
    assert json.loads(text) == merged
    lines = text.splitlines()
    assert len(lines) == len(merged) + 2
    assert lines[1].startswith('  "ekf_step_us": {"value": 2.0, "min": 1.0')


def test_main_merges_a_partial_run(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "bench.json"
    out.write_text(json.dumps({"simulate_s": 8.9, "filter_s": 9.0}))
    seen = {}

    def run(repeats: int = 3) -> dict:
        seen["repeats"] = repeats
        return {"fake_s": Figure.of([0.2, 0.1, 0.3, 0.4, 0.5][:repeats]), "fake_count": 7.0}

    monkeypatch.setitem(sys.modules, "bench.bench_fake", types.SimpleNamespace(run=run))
    monkeypatch.setattr(bench_main, "OUT", out)
    monkeypatch.setattr(measure, "git_state", lambda: ("abc1234", True))
    bench_main.main(["bench_fake", "--repeats", "5"])
    figures = json.loads(out.read_text())
    assert seen["repeats"] == 5
    assert figures["simulate_s"] == {"value": 8.9, "measured_at": "unknown", "commit": "unknown"}
    assert figures["fake_s"]["value"] == 0.3 and figures["fake_s"]["repeats"] == 5
    assert figures["fake_s"]["commit"] == "abc1234" and figures["fake_s"]["dirty"] is True
    assert "load_1min" in figures["fake_count"] and "repeats" not in figures["fake_count"]
    assert figures["fake_count"]["measured_at"].endswith("+00:00")  # UTC


def test_the_clone_benches_are_run_only_when_named() -> None:
    scripts = bench_main.default_scripts()
    assert "bench_filters" in scripts
    assert "bench_repro" not in scripts and "bench_retrain" not in scripts
    with pytest.raises(SystemExit):
        bench_main.main(["bench_repro"])  # without --a and --b
    with pytest.raises(SystemExit):
        bench_main.main(["bench_retrain"])  # without --a


def _git(repo: Path, *args: str) -> None:
    subprocess.run(
        ["git", "-c", "user.name=t", "-c", "user.email=t@t", *args],
        cwd=repo,
        check=True,
        capture_output=True,
    )


def test_git_state_dirty_ignores_the_bench_outputs(tmp_path: Path) -> None:
    (tmp_path / "reports").mkdir()
    (tmp_path / "params.yaml").write_text("seed: 1\n")
    (tmp_path / "reports/bench.json").write_text("{}\n")
    _git(tmp_path, "init", "-q")
    _git(tmp_path, "add", ".")
    _git(tmp_path, "commit", "-qm", "x")
    commit, dirty = measure.git_state(tmp_path)
    assert len(commit) >= 7 and dirty is False
    (tmp_path / "untracked.txt").write_text("not tracked\n")
    (tmp_path / "reports/bench.json").write_text('{"a": 1}\n')
    assert measure.git_state(tmp_path)[1] is False
    (tmp_path / "params.yaml").write_text("seed: 2\n")
    assert measure.git_state(tmp_path)[1] is True
    assert measure.git_state(tmp_path / "nowhere") == ("unknown", None)


METRICS = {
    "ekf": {"rmse": 0.18, "rmse_nl": 0.24, "me": 0.71, "me_nl": 0.69},
    "ffnn": {"rmse": 0.16, "rmse_nl": 0.21, "me": 0.66, "me_nl": 0.68},
}
SEEDS = {"ffnn": {"shipped_seed": 0, "seeds": {"0": METRICS["ffnn"], "1": METRICS["ekf"]}}}


def _clone(
    root: Path, metrics: dict = METRICS, causal: dict = METRICS, seeds: dict = SEEDS
) -> Path:
    for name, blob in (
        ("reports/metrics.json", metrics),
        ("reports/causal_eval/metrics.json", causal),
        ("reports/seeds.json", seeds),
    ):
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        (root / name).write_text(json.dumps(blob, indent=2))
    (root / "reports/findings.md").write_text("# findings\n")
    (root / "reports/causal_eval/findings.md").write_text("# causal findings\n")
    return root


def test_repro_diff_is_zero_for_equal_clones(tmp_path: Path) -> None:
    a, b = _clone(tmp_path / "a"), _clone(tmp_path / "b")
    figures = compare(a, b)
    assert figures["repro_max_kpi_diff_deg"] == 0.0
    assert figures["repro_max_kpi_diff_at"] is None
    assert figures["repro_kpis_compared"] == 8 + 8 + 8
    assert figures["repro_label_diffs"] == {}
    assert all(h["identical"] for h in figures["repro_md5"].values())
    assert (
        figures["repro_md5"]["reports/metrics.json"]["a"]
        == (figures["repro_md5"]["reports/metrics.json"]["b"])
    )
    assert figures["repro_clones"]["a"]["commit"] == "unknown"  # not a git checkout


def test_repro_diff_is_the_planted_difference(tmp_path: Path) -> None:
    planted = json.loads(json.dumps(METRICS))
    planted["ffnn"]["me_nl"] += 0.03
    planted["ekf"]["rmse"] -= 0.01
    seeds = json.loads(json.dumps(SEEDS))
    seeds["ffnn"]["shipped_seed"] = 1
    a, b = _clone(tmp_path / "a"), _clone(tmp_path / "b", causal=planted, seeds=seeds)
    figures = compare(a, b)
    assert figures["repro_max_kpi_diff_deg"] == pytest.approx(0.03)
    assert figures["repro_max_kpi_diff_at"] == "reports/causal_eval/metrics.json:ffnn/me_nl"
    assert figures["repro_label_diffs"] == {"reports/seeds.json:ffnn/shipped_seed": [0, 1]}
    # the causal protocol's findings are the same text here, metrics.json the same bytes
    assert figures["repro_md5"]["reports/metrics.json"]["identical"]
    (b / "reports/findings.md").write_text("# findings, reworded\n")
    assert not compare(a, b)["repro_md5"]["reports/findings.md"]["identical"]


def test_repro_diff_fails_on_different_keys(tmp_path: Path) -> None:
    fewer = {"ekf": METRICS["ekf"]}
    a, b = _clone(tmp_path / "a"), _clone(tmp_path / "b", metrics=fewer)
    with pytest.raises(KeyMismatch, match=r"only in a \(4\): reports/metrics.json:ffnn/me"):
        compare(a, b)
    (a / "reports/metrics_powered.json").write_text(json.dumps(METRICS))
    with pytest.raises(KeyMismatch, match="metrics_powered.json"):
        kpi_diff(read_kpis(a), read_kpis(_clone(tmp_path / "c")))


def test_repro_nan_in_both_is_equal_in_one_is_not() -> None:
    nan = float("nan")
    assert kpi_diff({"k": nan}, {"k": nan}).max_diff_deg == 0.0
    assert kpi_diff({"k": nan}, {"k": 0.1}).max_diff_deg == float("inf")


def test_main_writes_the_repro_figures(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "bench.json"
    monkeypatch.setattr(bench_main, "OUT", out)
    monkeypatch.setattr(measure, "git_state", lambda repo=None: ("abc1234", False))
    a, b = _clone(tmp_path / "a"), _clone(tmp_path / "b")
    bench_main.main(["bench_repro", "--a", str(a), "--b", str(b)])
    figures = json.loads(out.read_text())
    assert figures["repro_max_kpi_diff_deg"]["value"] == 0.0
    assert figures["repro_max_kpi_diff_deg"]["commit"] == "abc1234"
    assert "repeats" not in figures["repro_max_kpi_diff_deg"]
    assert figures["repro_md5"]["value"]["reports/findings.md"]["identical"] is True


def test_legacy_figures_go_after_a_full_run_or_when_asked(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "bench.json"
    kept = {"value": 1.0, "measured_at": "2026-12-20T00:00:00+00:00", "commit": "abc1234"}
    out.write_text(json.dumps({"filter_s": 9.0, "old_s": kept}))
    monkeypatch.setattr(bench_main, "OUT", out)
    monkeypatch.setattr(measure, "git_state", lambda: ("def5678", False))
    # a partial run keeps the legacy figure (test_main_merges_a_partial_run); asked, it goes
    bench_main.main(["--drop-legacy"])
    assert json.loads(out.read_text()) == {"old_s": kept}
    # a run of every default module drops what it did not measure again
    out.write_text(json.dumps({"filter_s": 9.0, "old_s": kept}))
    monkeypatch.setattr(bench_main, "default_scripts", lambda: ["bench_fake"])
    fake = types.SimpleNamespace(run=lambda: {"fake_count": 7.0})
    monkeypatch.setitem(sys.modules, "bench.bench_fake", fake)
    bench_main.main([])
    figures = json.loads(out.read_text())
    assert set(figures) == {"old_s", "fake_count"}
    assert figures["fake_count"]["commit"] == "def5678"
