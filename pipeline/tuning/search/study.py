"""Optuna plumbing of a search's study: its sampler and pruner, the sampler's re-seeding
rank, the recovery of trials a killed process left running, and the study's result
(SearchResult, with its trial counts)."""

from __future__ import annotations

import logging
import warnings
from dataclasses import asdict, dataclass, field
from typing import Any

import optuna

from pipeline.tuning.search.settings import SAMPLERS, SearchBudget
from pipeline.tuning.storage import is_shared

log = logging.getLogger(__name__)


def make_sampler(kind: str, seed: int, n_startup_trials: int) -> optuna.samplers.BaseSampler:
    if kind not in SAMPLERS:
        raise ValueError(f"sampler '{kind}' is not one of {SAMPLERS}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        if kind == "gp":
            return optuna.samplers.GPSampler(seed=seed, n_startup_trials=n_startup_trials)
        # group=True models the conditional widths (units_l2 exists only with 3 layers)
        return optuna.samplers.TPESampler(
            seed=seed, n_startup_trials=n_startup_trials, multivariate=True, group=True
        )


def make_pruner(budget: SearchBudget) -> optuna.pruners.BasePruner:
    """Hyperband over epochs: most trials stop after min_epochs, the promising ones go on to
    reduction_factor times more, up to max_epochs (Li et al. 2018; Optuna's asynchronous
    successive halving in every bracket). `asha` is the first bracket alone (Li et al. 2020):
    every trial's first rung is min_epochs. Hyperband's other brackets start pruning later
    (3 or 9 epochs with 1 / 9 / 3), and the first trial of each, with nothing to compare it
    with, runs to max_epochs: with min 1, max 9, factor 3 that is three 9-epoch trials and a
    mean of ~4.3 epochs a trial, against one (the paper's) and ~2.3 for asha, so a budget of
    seconds sees more configurations."""
    if budget.pruner == "asha":
        return optuna.pruners.SuccessiveHalvingPruner(
            min_resource=budget.min_epochs,
            reduction_factor=budget.reduction_factor,
            min_early_stopping_rate=0,
            bootstrap_count=budget.bootstrap_count,
        )
    return optuna.pruners.HyperbandPruner(
        min_resource=budget.min_epochs,
        max_resource=budget.max_epochs,
        reduction_factor=budget.reduction_factor,
        bootstrap_count=budget.bootstrap_count,
    )


def sampled_rank(study: optuna.Study) -> int:
    """How many trials the sampler has drawn in an uninterrupted history of this study: the
    finished trials, less the retries of interrupted ones (a retry repeats its parameters, and
    the interrupted attempt it replaces is counted already)."""
    trials = study.get_trials(deepcopy=False)
    finished = [t for t in trials if t.state.is_finished()]
    return len(finished) - sum(1 for t in finished if "retry_of" in t.user_attrs)


def recover_interrupted(study: optuna.Study) -> int:
    """Fail the trials a killed process left RUNNING and queue their parameters again.

    With an RDB storage the heartbeat does this for crashed workers of a live study; a
    journal file has no heartbeat, and a search restarted on it is the only writer."""
    storage = study._storage
    if is_shared(storage):  # the study's storage is a cached wrapper around the RDB one
        return 0
    stale = study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,))
    for trial in stale:
        storage.set_trial_state_values(trial._trial_id, optuna.trial.TrialState.FAIL)
        study.enqueue_trial(trial.params, user_attrs={"retry_of": trial.number})
        log.info("trial %d was interrupted; queued again with the same parameters", trial.number)
    return len(stale)


@dataclass
class SearchResult:
    name: str
    study_name: str
    best_number: int
    best_value: float
    best_params: dict[str, Any]
    best_artifacts: dict[str, str]  # the best trial's network: file name -> artifact id
    trials: list[dict[str, Any]] = field(default_factory=list)
    seconds: float = 0.0
    resumed_trials: int = 0
    timed_out: bool = False  # the budget's timeout_s ended the trials before n_trials

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def counts(self) -> dict[str, int]:
        """n_trials (every trial of the study), n_complete, n_pruned, n_failed."""
        states = [t["state"] for t in self.trials]
        return {
            "n_trials": len(states),
            "n_complete": states.count("COMPLETE"),
            "n_pruned": states.count("PRUNED"),
            "n_failed": states.count("FAIL"),
        }
