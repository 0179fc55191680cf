"""pipeline.scoring_pool: estimators scored in worker processes write the bits of one process."""

import numpy as np
import pandas as pd
import pytest
import torch

from pipeline.estimators.filter_config import FilterConfig
from pipeline.estimators.filters import SideslipFilter, load_filter, save_filter
from pipeline.estimators.hybrids import NetworkInformedFilter
from pipeline.estimators.networks import (
    TrainedNetwork,
    build_module,
    fit_normalisation,
    paper_spec,
)
from pipeline.scoring import run_estimators
from pipeline.scoring_pool import process_threads, score_jobs
from tests.test_evaluate import manoeuvre


class ThreadsEstimator:
    """Test double: beta_hat = beta + (torch threads of the process it runs in) mrad."""

    name = "threads"
    needs_tyre_forces = False

    def predict(self, frame: pd.DataFrame) -> pd.DataFrame:
        offset = 1e-3 * torch.get_num_threads()
        return pd.DataFrame(
            {"beta_hat": frame["beta"].to_numpy() + offset, "beta_std": np.full(len(frame), 0.01)}
        )


def _manoeuvres():
    types = ["j_turn", "slalom", "track_lap", "skidpad"]
    return [manoeuvre(f"m{i}", t, n=150 + 30 * i, ay_peak=2.0 + 2 * i) for i, t in enumerate(types)]


def _network(name: str, frames, uncertainty: bool):
    torch.manual_seed(len(name))
    spec = paper_spec(name)
    spec.x_min, spec.x_max, spec.y_mean, spec.y_std = fit_normalisation(frames, spec.inputs)
    if uncertainty:  # MC dropout in the worker too
        spec.uncertainty = {"scale": 1.5, "floor": 1e-3, "passes": 4, "seed": 7, "stride": 3}
    return TrainedNetwork(spec, build_module(spec))


@pytest.fixture(scope="module")
def estimators(tmp_path_factory):
    frames = [m.data for m in _manoeuvres()]
    folder = tmp_path_factory.mktemp("filters") / "ekf.json"
    save_filter(FilterConfig(name="ekf"), folder)
    ffnn = _network("ffnn", frames, uncertainty=True)
    return {
        "ekf": load_filter(folder),
        "ffnn": ffnn,
        "hybrid": NetworkInformedFilter("hybrid", SideslipFilter(FilterConfig(name="ukf")), ffnn),
        "rnn": _network("rnn", frames, uncertainty=False),
        "ffnn@1": _network("ffnn_tyre", frames, uncertainty=False),
    }


PART = ("rnn", "ffnn@1")


def _in_one_process(estimators, manoeuvres):
    """score_jobs with one worker and run_estimators on PART, in this (fresh) process."""
    one = score_jobs(estimators, manoeuvres, 4.0, 0.95, workers=1, progress=False)
    alone = run_estimators({n: estimators[n] for n in PART}, manoeuvres, 4.0, False)
    return one, alone.per_manoeuvre


def test_two_workers_write_the_table_and_predictions_of_one_process(estimators):
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    manoeuvres = _manoeuvres()
    # the reference runs in a spawned process as well: this one (pytest's) imported numpy
    # before pipeline pinned its CPU dispatch (pipeline.reproducibility), a stage does not
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        one, alone = pool.submit(_in_one_process, estimators, manoeuvres).result()
    two = score_jobs(estimators, manoeuvres, 4.0, 0.95, workers=2, keep_predictions=["ffnn", "rnn"])
    names = list(estimators)
    assert one.select(names).per_manoeuvre.to_csv() == two.select(names).per_manoeuvre.to_csv()
    # a part of the table is the one a run of those estimators alone writes
    pd.testing.assert_frame_equal(two.select(PART).per_manoeuvre, alone, check_exact=True)
    kept = two.select(names).predictions
    assert set(kept) == {"ffnn", "rnn"}
    for name in kept:
        for mid, frame in kept[name].items():
            pd.testing.assert_frame_equal(frame, one.outcomes[name][0][mid], check_exact=True)
    assert np.isfinite(kept["ffnn"]["m0"]["beta_std"]).all()


def test_a_worker_runs_on_the_parents_thread_counts():
    before = torch.get_num_threads()
    torch.set_num_threads(3)  # a count that is neither 1 nor, on most machines, the cores
    try:
        assert process_threads()["torch"] == 3
        jobs = {"a": ThreadsEstimator(), "b": ThreadsEstimator()}
        out = score_jobs(jobs, _manoeuvres()[:2], 4.0, 0.95, workers=2, progress=False)
    finally:
        torch.set_num_threads(before)
    for name in jobs:
        frame = out.outcomes[name][0]["m1"]
        offset = frame["beta_hat"] - frame["beta"]
        assert np.allclose(offset, 3e-3), name


def test_a_worker_failure_names_the_estimator_and_bad_counts_are_refused(estimators):
    class Broken(ThreadsEstimator):
        pass  # defined in a function: it cannot be pickled to a worker

    with pytest.raises(Exception) as err:
        score_jobs({"ok": ThreadsEstimator(), "broken": Broken()}, _manoeuvres()[:1], 4.0, 0.95, 2)
    assert "while scoring 'broken' in a worker process" in str(err.value.__notes__)
    with pytest.raises(ValueError, match="workers must be >= 1"):
        score_jobs(estimators, _manoeuvres()[:1], 4.0, 0.95, workers=0)
