"""Every seed of a searched network on the test set: evaluate's per-seed KPIs, their median
and range, and the table beside the shipped network."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from pipeline import kpi
from pipeline.estimators import networks as nets
from pipeline.estimators import training
from pipeline.evaluate import load_seeds, seed_test_kpis
from pipeline.reporting.tables import seed_table
from pipeline.schema import Manoeuvre


def test_each_seed_is_scored_on_the_test_manoeuvres(tmp_path) -> None:
    nets.configure_torch(1)
    frames = training.toy_manoeuvres(5, 300, seed=3)
    spec = training.fit_spec(nets.paper_spec("ffnn"), frames[:3])
    samples = training.build_samples(frames[:3], spec)
    for k in (0, 1):
        config = replace(training.PAPER_FFNN, max_epochs=1, epoch_samples=600, seed=k)
        result = training.train_network(replace(spec), samples, samples, config, progress=False)
        nets.save_network(result.network, tmp_path / kpi.SEEDS_DIR / str(k))
    seeds = load_seeds(tmp_path / kpi.SEEDS_DIR)
    assert sorted(seeds) == [0, 1]
    test = [Manoeuvre(f"t{i}", "slalom", True, f) for i, f in enumerate(frames[3:])]
    entry = seed_test_kpis("ffnn", seeds[1], seeds, test, ay_nl=4.0)
    assert entry["shipped_seed"] == 1
    # the oracle: each seed's KPIs per manoeuvre, averaged over the manoeuvres
    for k, network in seeds.items():
        rows = [
            kpi.manoeuvre_kpis(
                m.data["beta"].to_numpy(),
                network.predict(m.data)["beta_hat"].to_numpy(),
                m.data["ay"].to_numpy(),
            )
            for m in test
        ]
        for name in kpi.KPIS:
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
