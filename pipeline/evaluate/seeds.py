"""Every seed of a searched network on the test set: the seeds' networks loaded, their scored
rows for the bootstrap's second level, and their test KPIs with median, range and spread
(reports/seeds.json).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from pipeline import kpi
from pipeline.estimators.registry import Estimator
from pipeline.metrics import seed_spread
from pipeline.schema import Manoeuvre
from pipeline.scoring import ScoredPredictions, run_estimators


def load_seeds(folder: str | Path) -> dict[int, Estimator]:
    """Every seed's network of a searched network's seeds/ folder, by index."""
    from pipeline.estimators.networks import load_network

    paths = sorted(
        (p for p in Path(folder).iterdir() if p.name.isdigit()), key=lambda p: int(p.name)
    )
    return {int(p.name): load_network(p) for p in paths}


def seed_name(name: str, index: int) -> str:
    """The scoring name of network `name`'s seed `index` ("rnn@3")."""
    return f"{name}@{index}"


def seed_table(
    name: str, scored: ScoredPredictions, seeds: Mapping[int, Estimator]
) -> pd.DataFrame:
    """The seeds' scored rows (`seed_name`s) as per_manoeuvre.csv's rows with estimator `name`
    and the seed's index in kpi.SEED_COLUMN (kpi.summarise's `seeds`)."""
    table = scored.per_manoeuvre
    index = {seed_name(name, k): int(k) for k in seeds}
    return table.assign(**{kpi.SEED_COLUMN: table["estimator"].map(index), "estimator": name})


def score_seeds(
    name: str,
    seeds: Mapping[int, Estimator],
    manoeuvres: Sequence[Manoeuvre],
    ay_nl: float,
) -> pd.DataFrame:
    """Every seed of network `name` scored on the manoeuvres (`seed_table`)."""
    scored = run_estimators(
        {seed_name(name, k): e for k, e in seeds.items()},
        manoeuvres,
        ay_nl,
        progress=False,
    )
    return seed_table(name, scored, seeds)


def seed_test_kpis(
    name: str,
    shipped: Estimator,
    seeds: Mapping[int, Estimator],
    manoeuvres: Sequence[Manoeuvre],
    ay_nl: float,
    scored: pd.DataFrame | None = None,
) -> dict[str, Any]:
    """The test KPIs (deg, mean over manoeuvres as metrics.json) of every seed of network
    `name`, their median, range and spread, and which seed was shipped (the one trained with
    the shipped network's seed): how much of a difference between two networks is seed noise.
    `scored`: the seeds' rows of `score_seeds` where they were already run."""
    if scored is None:
        scored = score_seeds(name, seeds, manoeuvres, ay_nl)
    by_seed = scored.assign(
        estimator=scored["estimator"] + "@" + scored[kpi.SEED_COLUMN].astype(str)
    )
    means = kpi.summarise(by_seed, [], [], n_resamples=1).metrics()
    per_seed = {str(k): means[f"{name}@{k}"] for k in seeds}
    trained_with = getattr(shipped, "spec", None)
    shipped_seed = None
    for k, e in seeds.items():
        spec = getattr(e, "spec", None)
        if spec is not None and trained_with is not None:
            if spec.training.get("seed") == trained_with.training.get("seed"):
                shipped_seed = k
    return {
        "shipped_seed": shipped_seed,
        "seeds": per_seed,
        "spread": seed_spread(list(per_seed.values())),
    }
