"""Every seed of a searched network on the test set: evaluate's per-seed KPIs, their median
and range, and the table beside the shipped network."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from pipeline import metrics
from pipeline.estimators import networks as nets
from pipeline.estimators import sample_sets, toy_data, training
from pipeline.evaluate.seeds import load_seeds, seed_test_kpis
from pipeline.reporting.uncertainty_tables import seed_table
from pipeline.schema import Manoeuvre


def test_each_seed_is_scored_on_the_test_manoeuvres(tmp_path) -> None:
    nets.configure_torch(1)
    frames = toy_data.toy_manoeuvres(5, 300, seed=3)
    spec = sample_sets.fit_spec(nets.paper_spec("ffnn"), frames[:3])
    samples = sample_sets.build_samples(frames[:3], spec)
    for k in (0, 1):
        config = replace(training.PAPER_FFNN, max_epochs=1, epoch_samples=600, seed=k)
        result = training.train_network(replace(spec), samples, samples, config, progress=False)
        nets.save_network(result.network, tmp_path / metrics.SEEDS_DIR / str(k))
    seeds = load_seeds(tmp_path / metrics.SEEDS_DIR)
    assert sorted(seeds) == [0, 1]
    test = [Manoeuvre(f"t{i}", "slalom", True, f) for i, f in enumerate(frames[3:])]
    entry = seed_test_kpis("ffnn", seeds[1], seeds, test, ay_nl=4.0)
    assert entry["shipped_seed"] == 1
    # the oracle: each seed's KPIs per manoeuvre, averaged over the manoeuvres
    for k, network in seeds.items():
        rows = [
            metrics.manoeuvre_kpis(
                m.data["beta"].to_numpy(),
                network.predict(m.data)["beta_hat"].to_numpy(),
                m.data["ay"].to_numpy(),
                4.0,
            )
            for m in test
        ]
        for name in metrics.KPIS:
            values = [r[name] for r in rows if np.isfinite(r[name])]
            expected = np.mean(values) if values else np.nan
            assert entry["seeds"][str(k)][name] == pytest.approx(expected, nan_ok=True)
    rmse = [entry["seeds"][k]["rmse"] for k in ("0", "1")]
    assert rmse[0] != rmse[1]
    assert entry["spread"]["rmse"]["spread"] == pytest.approx(abs(rmse[0] - rmse[1]))

    entry["shipped"] = entry["seeds"]["1"]
    table = seed_table({"ffnn": entry})
    assert f"{np.median(rmse):.3f} [{min(rmse):.3f}, {max(rmse):.3f}]" in table
    assert table.splitlines()[2].split(" | ")[1] == "2"  # two seeds


def test_evaluate_resamples_the_seeds_and_decides_the_claims_seed_by_seed(tmp_path) -> None:
    """evaluate_estimators with a searched network on disk: the bootstrap draws its seeds
    (kpi.summarise's seeds), the point estimates stay the shipped network's, and each claim
    comparing it has a verdict per seed."""
    from pipeline.estimators.filter_config import FilterConfig
    from pipeline.estimators.filters import save_filter
    from pipeline.estimators.registry import model_path
    from pipeline.evaluate.run import evaluate_estimators
    from tests.test_evaluate import evaluate_settings

    nets.configure_torch(1)
    frames = toy_data.toy_manoeuvres(7, 300, seed=5)
    spec = sample_sets.fit_spec(nets.paper_spec("ffnn"), frames[:3])
    samples = sample_sets.build_samples(frames[:3], spec)
    folder = model_path("ffnn", tmp_path / "models")
    for k in (0, 1, 2):
        config = replace(training.PAPER_FFNN, max_epochs=1, epoch_samples=600, seed=k)
        result = training.train_network(replace(spec), samples, samples, config, progress=False)
        nets.save_network(result.network, folder / metrics.SEEDS_DIR / str(k))
        if k == 2:  # the shipped one
            nets.save_network(result.network, folder)
    save_filter(FilterConfig(name="ekf"), model_path("ekf", tmp_path / "models"))
    test = [Manoeuvre(f"t{i}", "slalom", True, f) for i, f in enumerate(frames[3:])]
    settings = evaluate_settings(
        estimators=["ekf", "ffnn"], bootstrap_resamples=200, min_test_manoeuvres=2
    )
    result = evaluate_estimators(test, tmp_path / "models", settings, 0, False, draw_plots=False)
    assert result.summary.seeds == {"ffnn": 3}
    assert result.summary.as_dict()["bootstrap"]["unit"] == "manoeuvre and seed"
    # metrics.json: the shipped network's, which is seed 2
    assert result.metrics()["ffnn"] == pytest.approx(result.seeds["ffnn"]["seeds"]["2"])
    assert len(result.per_seed) == 3
    for k, summary in enumerate(result.per_seed):
        assert not summary.seeds
        assert summary.metrics()["ffnn"] == pytest.approx(result.seeds["ffnn"]["seeds"][str(k)])
        assert summary.metrics()["ekf"] == result.metrics()["ekf"]
    decided = result.claim_verdicts()
    dd = next(r for r in decided.paper if r["source"] == "data-driven vs model-based (IMU)")
    assert dd["seeds"] == {"ffnn": 3} and len(dd["seed_overall"]) == 3
    assert all(len(row["seed_verdicts"]) == 3 for row in dd["kpis"])
    text = result.findings_markdown()
    assert "Seeds (FFNN 3; resampled in the intervals): " in text
    assert "the paper's protocol" in text
    details = result.details([])
    assert details["family_wise"]["method"] == "holm"
    assert details["family_wise"]["m"] == len(details["family_wise"]["decisions"]) > 0
