"""One stage of the two-stage BO on an Optuna study: ask, evaluate and tell until the study
holds its budget of evaluations, from any number of processes at once.

Persistence: each stage is an Optuna study in a storage (a JournalStorage file by default,
any RDB URL such as PostgreSQL otherwise). A rerun after the process was killed resumes:
finished evaluations are kept and only the missing ones run. The sampler is re-seeded from
(seed, stage, number of finished evaluations) before every ask, so a resumed run proposes
what the uninterrupted run would have proposed.

A failed evaluation (the objective returns NaN or inf: a diverging filter) is recorded as a
FAIL trial and the study goes on.
"""

from __future__ import annotations

import logging
import math
import os
import socket
import time

from pipeline.tuning.trials import NullTracker, TrialTracker
from pipeline.tuning.tsbo_types import Objective, OnTrial, Space, TrialRecord, tracker_outcome

log = logging.getLogger(__name__)

EVALUATED = "evaluated"  # user attr marking a trial this module finished (not a stale one)
WORKER = f"{socket.gethostname()}:{os.getpid()}"
DIVERGED = "diverged"  # user attr of an evaluation that failed because the filter diverged


def _sampler(kind: str, seed: int, n_startup: int):
    import optuna

    if kind == "gp":
        return optuna.samplers.GPSampler(
            seed=seed, n_startup_trials=n_startup, deterministic_objective=True
        )
    if kind == "tpe":
        return optuna.samplers.TPESampler(seed=seed, n_startup_trials=n_startup)
    return optuna.samplers.RandomSampler(seed=seed)


def distributions(box: Space):
    from optuna.distributions import FloatDistribution

    return {k: FloatDistribution(lo, hi, log=True) for k, (lo, hi) in box.items()}


def is_evaluation(trial) -> bool:
    """A finished evaluation: completed, or failed because the filter diverged. A trial whose
    worker died, even after evaluating, is not one (its retry is)."""
    from optuna.trial import TrialState

    if not trial.user_attrs.get(EVALUATED) or trial.user_attrs.get("warm"):
        return False
    return trial.state == TrialState.COMPLETE or (
        trial.state == TrialState.FAIL and bool(trial.user_attrs.get(DIVERGED))
    )


def stage_records(study, stage: int) -> list[TrialRecord]:
    from optuna.trial import TrialState

    out = []
    for t in study.get_trials(deepcopy=False):
        warm = bool(t.user_attrs.get("warm", False))
        if not (warm or is_evaluation(t)):
            continue
        value = t.value if t.state == TrialState.COMPLETE else None
        out.append(TrialRecord(stage, t.number, dict(t.params), value, warm))
    return out


def _fail_stale(study) -> None:
    """Trials of dead workers are failed; they carry no EVALUATED mark, so they do not count.

    On a shared (RDB) storage the heartbeat says which trials are dead, and its retry callback
    enqueues their parameters again. On a journal file there is one worker per study, so any
    trial still RUNNING when it starts was left by a killed process."""
    from optuna.storages import fail_stale_trials
    from optuna.trial import TrialState

    from pipeline.tuning.storage import is_shared

    if is_shared(study._storage):
        fail_stale_trials(study)
        return
    for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        study.tell(t.number, state=TrialState.FAIL)


def _counts(study) -> tuple[int, int, int]:
    """(evaluations finished, running elsewhere, queued for a retry)."""
    from optuna.trial import TrialState

    finished = running = waiting = 0
    for t in study.get_trials(deepcopy=False):
        if t.user_attrs.get("warm"):
            continue
        if is_evaluation(t):
            finished += 1
        elif t.state == TrialState.RUNNING:
            running += 1
        elif t.state == TrialState.WAITING:
            waiting += 1
    return finished, running, waiting


def _rank(study, number: int) -> int:
    """1 + how many live or finished evaluations hold a smaller trial number than `number`:
    trial numbers are handed out atomically, so this orders the workers' concurrent asks."""
    from optuna.trial import TrialState

    rank = 1
    for t in study.get_trials(deepcopy=False):
        if t.number >= number or t.user_attrs.get("warm"):
            continue
        if is_evaluation(t) or t.state in (TrialState.RUNNING, TrialState.WAITING):
            rank += 1
    return rank


def run_stage(
    study,
    objective: Objective,
    box: Space,
    n_trials: int,
    sampler: str,
    seed: int,
    n_startup: int,
    stage: int,
    on_trial: OnTrial | None = None,
    poll_s: float = 1.0,
    tracker: TrialTracker | None = None,
) -> int:
    """Ask/evaluate/tell until the study holds exactly `n_trials` evaluations; returns how
    many this process ran. Any number of processes may run it on the same study at once: an
    ask that would exceed the budget is withdrawn, and a process whose work is done waits for
    the evaluations still running elsewhere, redoing those whose worker died. `tracker` sees
    each evaluation this process runs, while it runs."""
    from optuna.exceptions import UpdateFinishedTrialError
    from optuna.trial import TrialState

    from pipeline.tuning.storage import Heartbeat

    tracker = tracker or NullTracker()
    _fail_stale(study)
    dists = distributions(box)
    ran = 0
    while True:
        finished, running, waiting = _counts(study)
        if finished >= n_trials:
            return ran
        if finished + running >= n_trials and not waiting:
            time.sleep(poll_s)  # the rest is running elsewhere
            _fail_stale(study)  # a dead worker's trial comes back as a queued retry
            continue
        trial = study.ask()  # the trial exists (RUNNING) from here: beat before proposing
        rank = _rank(study, trial.number)
        if rank > n_trials:
            trial.set_user_attr("surplus", True)  # another worker asked first
            study.tell(trial, state=TrialState.FAIL)
            continue
        trial.set_user_attr("worker", WORKER)  # which process ran it, for operators and tests
        # seeded by the evaluation's rank, before the first suggest samples: a resumed study
        # proposes what an uninterrupted one would, and concurrent workers (distinct ranks)
        # do not propose the same point
        study.sampler = _sampler(sampler, seed * 7919 + 1000 * stage + rank - 1, n_startup)
        try:
            with Heartbeat(study._storage, trial._trial_id):
                params = {
                    k: float(trial.suggest_float(k, d.low, d.high, log=True))
                    for k, d in dists.items()
                }
                with tracker.trial(trial.number, {**params, "tsbo_stage": stage}, study.study_name):
                    value = float(objective(params))
                    tracker.end(*tracker_outcome(value, rank), step=rank)
            trial.set_user_attr(EVALUATED, True)
            if math.isfinite(value):
                study.tell(trial, value)
            else:
                trial.set_user_attr(DIVERGED, True)
                study.tell(trial, state=TrialState.FAIL)
        except UpdateFinishedTrialError:
            # another worker took this one for dead (a stall longer than the grace period):
            # its parameters are queued again and the evaluation counts there, not here
            log.warning(
                "trial %d was failed as stale while running; its retry counts", trial.number
            )
            continue
        ran += 1
        record = TrialRecord(stage, trial.number, params, value if math.isfinite(value) else None)
        if on_trial:
            on_trial(record)


def open_study(storage, name: str):
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    return optuna.create_study(
        storage=storage, study_name=name, direction="minimize", load_if_exists=True
    )
