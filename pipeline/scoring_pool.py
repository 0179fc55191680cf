"""Scoring many estimators at once, in worker processes: the evaluate stages' shipped
estimators and every seed of every searched network on one manoeuvre set.

Each job is one estimator on every manoeuvre, through the calls pipeline.scoring makes
(`predict_manoeuvre`, `score`). A worker runs on the parent's thread counts (params.yaml
`threads`), so an estimator's bits do not depend on which process ran it, nor on how many
there are: the tables are the ones one process writes, in the same order (tested). The
workers count is a param (evaluate.workers), never the machine's cores.
"""

from __future__ import annotations

import logging
import multiprocessing
import time
from collections.abc import Iterable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import pandas as pd
from tqdm import tqdm

from pipeline import metrics
from pipeline.estimators.registry import Estimator
from pipeline.schema import REFERENCE, Manoeuvre
from pipeline.scoring import ScoredPredictions, predict_manoeuvre, score

log = logging.getLogger(__name__)

# pipeline.scoring.run_estimators's table
TABLE_COLUMNS = (
    "estimator",
    "manoeuvre_id",
    "type",
    "esc",
    *metrics.PER_MANOEUVRE_COLUMNS,
    *metrics.UNCERTAINTY_COLUMNS,
)

Rows = list[dict[str, object]]
Outcome = tuple[dict[str, pd.DataFrame] | None, Rows, float]


def _score_one(
    name: str,
    estimator: Estimator,
    manoeuvres: Sequence[Manoeuvre],
    ay_nl: float,
    interval_confidence: float,
    keep_predictions: bool,
) -> Outcome:
    start = time.perf_counter()
    predictions: dict[str, pd.DataFrame] = {}
    rows: Rows = []
    for manoeuvre in manoeuvres:
        prediction = predict_manoeuvre(estimator, manoeuvre)
        if keep_predictions:
            predictions[manoeuvre.manoeuvre_id] = prediction
        rows.append(score(name, manoeuvre, prediction, ay_nl, interval_confidence))
    return (predictions if keep_predictions else None), rows, time.perf_counter() - start


# what a worker holds for the life of the pool: the manoeuvres and the scoring settings
_WORKER: dict[str, Any] = {}


def _worker_init(
    manoeuvres: Sequence[Manoeuvre],
    ay_nl: float,
    interval_confidence: float,
    threads: Mapping[str, int],
) -> None:
    # torch and numba imported first: configure_threads sets only the imported libraries
    import numba  # noqa: F401
    import torch  # noqa: F401

    from pipeline.reproducibility import configure_threads

    configure_threads(threads)
    _WORKER.update(manoeuvres=manoeuvres, ay_nl=ay_nl, interval_confidence=interval_confidence)


def _worker_score(name: str, estimator: Estimator, keep_predictions: bool) -> Outcome:
    return _score_one(
        name,
        estimator,
        _WORKER["manoeuvres"],
        _WORKER["ay_nl"],
        _WORKER["interval_confidence"],
        keep_predictions,
    )


def process_threads() -> dict[str, int]:
    """This process's torch and numba thread counts (pipeline.reproducibility's form)."""
    import numba
    import torch

    return {"torch": int(torch.get_num_threads()), "numba": int(numba.get_num_threads())}


class ScoredJobs:
    """Every job's rows, seconds and (where kept) predictions."""

    def __init__(self, outcomes: Mapping[str, Outcome]) -> None:
        self.outcomes = dict(outcomes)

    def select(self, names: Iterable[str] | Mapping[str, str]) -> ScoredPredictions:
        """These estimators' result, as pipeline.scoring.run_estimators gives it for them
        alone: the table built from their rows (a column's dtype is inferred from the rows it
        holds), their predictions where kept. A mapping {name: job} names each job's result
        `name` (one pool scores two protocols' estimators under names of their own)."""
        jobs = dict(names) if isinstance(names, Mapping) else {n: n for n in names}
        rows = [
            {**r, "estimator": name} if name != job else r
            for name, job in jobs.items()
            for r in self.outcomes[job][1]
        ]
        return ScoredPredictions(
            {n: self.outcomes[j][0] for n, j in jobs.items() if self.outcomes[j][0] is not None},
            pd.DataFrame(rows, columns=list(TABLE_COLUMNS)),
            {n: self.outcomes[j][2] for n, j in jobs.items()},
        )


def score_jobs(
    estimators: Mapping[str, Estimator],
    manoeuvres: Sequence[Manoeuvre],
    ay_nl: float,
    interval_confidence: float,
    workers: int,
    keep_predictions: Iterable[str] | None = None,
    progress: bool = True,
) -> ScoredJobs:
    """Every estimator on every manoeuvre, in `workers` spawned processes (one: here). Only
    the `keep_predictions` estimators' predictions are returned (None: all); the others'
    rows only, which is all a seed's scoring needs."""
    without_reference = [m.manoeuvre_id for m in manoeuvres if REFERENCE not in m.data]
    if without_reference:
        raise ValueError(f"manoeuvres without reference '{REFERENCE}': {without_reference[:5]}")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    names = list(estimators)
    keep = set(names) if keep_predictions is None else set(keep_predictions)
    bar = tqdm(
        total=len(names), desc="evaluate", unit="estimator", disable=None if progress else True
    )
    outcomes: dict[str, Outcome] = {}
    if workers > 1 and len(names) > 1:
        # spawn, not fork: a forked child of a process whose OpenMP pool has run can hang
        with ProcessPoolExecutor(
            min(workers, len(names)),
            mp_context=multiprocessing.get_context("spawn"),
            initializer=_worker_init,
            initargs=(list(manoeuvres), ay_nl, interval_confidence, process_threads()),
        ) as pool:
            futures = {n: pool.submit(_worker_score, n, estimators[n], n in keep) for n in names}
            for name, future in futures.items():
                try:
                    outcomes[name] = future.result()
                except Exception as err:
                    err.add_note(f"while scoring '{name}' in a worker process")
                    raise
                _done(name, outcomes[name], len(manoeuvres), bar)
    else:
        for name in names:
            outcomes[name] = _score_one(
                name, estimators[name], manoeuvres, ay_nl, interval_confidence, name in keep
            )
            _done(name, outcomes[name], len(manoeuvres), bar)
    bar.close()
    return ScoredJobs(outcomes)


def _done(name: str, outcome: Outcome, n_manoeuvres: int, bar: tqdm) -> None:
    invalid = sum(int(r["n_invalid"]) for r in outcome[1])  # type: ignore[call-overload]
    log.info(
        "%s: %d manoeuvres in %.1f s%s",
        name,
        n_manoeuvres,
        outcome[2],
        f", {invalid} samples without an estimate (not scored)" if invalid else "",
    )
    bar.update()
