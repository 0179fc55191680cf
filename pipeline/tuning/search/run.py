"""The study itself: run_search creates or resumes it, enqueues the paper's trial, and runs
the trials (their objective: train, report every epoch to the pruner, upload the network)
until the study holds its budget or the deadline passes."""

from __future__ import annotations

import logging
import math
import sys
import time
from collections.abc import Sequence
from typing import Any

import optuna
import pandas as pd
import torch

from pipeline.estimators.networks import build_module, n_parameters
from pipeline.estimators.training import train_network
from pipeline.signal import LowPass
from pipeline.tuning.search.artifacts import upload_network
from pipeline.tuning.search.samples import Samples, prepare_samples
from pipeline.tuning.search.settings import SearchBudget, SearchSpace
from pipeline.tuning.search.space import (
    check_space,
    paper_params,
    suggest,
    trial_config,
)
from pipeline.tuning.search.study import (
    SearchResult,
    make_pruner,
    make_sampler,
    recover_interrupted,
    sampled_rank,
)
from pipeline.tuning.trials import NullTracker, TrialTracker

log = logging.getLogger(__name__)


def run_search(
    name: str,
    train_frames: Sequence[pd.DataFrame],
    val_frames: Sequence[pd.DataFrame],
    lowpass: LowPass,
    budget: SearchBudget,
    storage: optuna.storages.BaseStorage,
    study_name: str,
    artifact_store: Any,
    seed: int,
    sampler: str,
    space: SearchSpace,
    tracker: TrialTracker | None = None,
    device: torch.device | str = "cpu",
    progress: bool = True,
    samples: Samples | None = None,
) -> SearchResult:
    """The study `study_name` in `storage` of `name`'s hyper-parameters: train on
    `train_frames` (low-passed inputs), select on `val_frames`; each finished trial's network
    goes to `artifact_store` (its ids in the trial's user attr model_artifacts). The same
    name resumes, another starts anew. Hyperband prunes on the epochs trained (the resource);
    the trials stop at `budget.n_trials` or after `budget.timeout_s`, whichever comes first.

    The timeout is a deadline, not Optuna's optimize(timeout=), which only stops starting new
    trials: a slow trial (a window LSTM epoch can take longer than the whole budget on a
    loaded CPU) would run past it for as long as it likes. A trial still training at the
    deadline stops at its next optimiser step and is pruned with the epochs it reported;
    only while the study has no finished trial does it finish with the network it has, so
    that there is always a best trial to train as the champion."""
    start = time.perf_counter()
    check_space(name, space, budget.paper_mode)
    tracker = tracker or NullTracker()
    if samples is None:
        samples = prepare_samples(name, train_frames, val_frames, lowpass, budget, space, device)

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    kwargs = {
        "storage": storage,
        "study_name": study_name,
        "sampler": make_sampler(sampler, seed, budget.n_startup_trials),
        "pruner": make_pruner(budget),
    }
    # the process whose create wins (the study name is unique in the storage) enqueues the
    # paper's trial: workers that start together both saw an empty study and both enqueued it
    try:
        study = optuna.create_study(direction="minimize", **kwargs)
        created = True
    except optuna.exceptions.DuplicatedStudyError:
        study = optuna.load_study(**kwargs)
        created = False
    resumed = recover_interrupted(study)
    if created:
        study.enqueue_trial(paper_params(name, budget.paper_mode), user_attrs={"paper": True})
    # from here, not from optimize's start: the same instant to a few milliseconds
    deadline = time.perf_counter() + budget.timeout_s if budget.timeout_s else None

    def has_complete() -> bool:
        states = (optuna.trial.TrialState.COMPLETE,)
        return bool(study.get_trials(deepcopy=False, states=states))

    def objective(trial: optuna.Trial) -> float:
        params = suggest(trial, name, space)
        paper = bool(trial.user_attrs.get("paper", False))
        base, train, val = samples.get(bool(params.get("antisymmetric", False)))
        spec, config = trial_config(base, params, budget, seed)
        pruned: optuna.TrialPruned | None = None
        result = None
        seen: list[float] = []
        with tracker.trial(trial.number, params, study=study_name):

            def on_epoch(epoch: int, train_loss: float, val_loss: float) -> None:
                seen.append(val_loss)
                tracker.epoch(epoch, train_loss, val_loss)
                # the resource Hyperband compares trials at: epochs trained so far
                trial.report(val_loss, epoch + 1)
                # a trial at its last epoch is finished: pruning it would only lose its network;
                # the paper's trial, the reference, always runs in full (its rung values
                # still count for the others)
                if epoch + 1 < config.max_epochs and trial.should_prune() and not paper:
                    raise optuna.TrialPruned(f"epoch {epoch}: val loss {val_loss:.4g}")

            try:
                result = train_network(
                    spec, train, val, config, on_epoch, device, progress, deadline=deadline
                )
            except optuna.TrialPruned as exc:
                pruned = exc
            attrs: dict[str, Any] = {"n_parameters": n_parameters(build_module(spec))}
            if result is not None and result.timed_out:
                attrs["stopped_at_deadline"] = True
                # a run cut at the deadline is unfinished, as a pruned one: the study's best
                # stays among finished trials, unless there is none yet
                if has_complete():
                    pruned = optuna.TrialPruned(f"stopped at the deadline, epoch {result.epochs}")
            if result is not None:
                attrs.update(
                    seconds=result.seconds,
                    best_epoch=result.best_epoch,
                    samples_per_s=result.samples_per_s,
                )
                if pruned is None:
                    attrs["model_artifacts"] = upload_network(artifact_store, trial, result.network)
            for key, value in attrs.items():
                trial.set_user_attr(key, value)
            if pruned is None and result is not None:
                value = result.best_val_loss
            else:
                value = min(seen, default=None)
            tracker.end("PRUNED" if pruned else "COMPLETE", value, attrs)
        if pruned is not None:
            raise pruned
        assert result is not None
        return result.best_val_loss if math.isfinite(result.best_val_loss) else float("nan")

    done = (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED)
    remaining = budget.n_trials - len(study.get_trials(deepcopy=False, states=done))
    timed_out = False
    if remaining > 0:
        log.info(
            "%s: study %s, %d trials to run%s",
            name,
            study_name,
            remaining,
            f" or {budget.timeout_s:.0f} s" if budget.timeout_s else "",
        )
        # other processes may share the study: stop when it holds the budget, not when this
        # process has run `remaining` (Optuna's way for distributed optimisation)
        stop = optuna.study.MaxTrialsCallback(budget.n_trials, states=done)

        # the sampler's randomness follows the study's history, not the process: a search
        # stopped and resumed draws the trials an uninterrupted one draws (the tuning's TSBO
        # re-seeds the same way)
        def reseed(study: optuna.Study, _trial: Any = None) -> None:
            rank = sampled_rank(study)
            study.sampler = make_sampler(sampler, seed + rank, budget.n_startup_trials)

        reseed(study)
        # Optuna's bar is a tqdm that writes cursor codes into a log file: only on a terminal
        study.optimize(
            objective,
            n_trials=remaining,
            timeout=budget.timeout_s,
            callbacks=[stop, reseed],
            show_progress_bar=progress and sys.stderr.isatty(),
        )
        timed_out = len(study.get_trials(deepcopy=False, states=done)) < budget.n_trials
    else:
        log.info("%s: study %s already has its %d trials", name, study_name, budget.n_trials)
    best = study.best_trial
    if "model_artifacts" not in best.user_attrs:
        raise FileNotFoundError(f"study {study_name}: the best trial's network is missing")
    return SearchResult(
        name=name,
        study_name=study_name,
        best_number=best.number,
        best_value=float(best.value),
        best_params=dict(best.params),
        best_artifacts=dict(best.user_attrs["model_artifacts"]),
        trials=_trial_rows(study),
        seconds=time.perf_counter() - start,
        resumed_trials=resumed,
        timed_out=timed_out,
    )


def _trial_rows(study: optuna.Study) -> list[dict[str, Any]]:
    rows = []
    for t in study.get_trials(deepcopy=False):
        value = t.value if t.value is not None else None
        if t.state == optuna.trial.TrialState.PRUNED and t.intermediate_values:
            value = min(t.intermediate_values.values())
        rows.append(
            {
                "number": t.number,
                "state": t.state.name,
                "value": value,
                "params": dict(t.params),
                "epochs": len(t.intermediate_values),
                "paper": bool(t.user_attrs.get("paper", False)),
                **{
                    k: v
                    for k, v in t.user_attrs.items()
                    if k in ("seconds", "n_parameters", "model_artifacts", "stopped_at_deadline")
                },
            }
        )
    return rows
