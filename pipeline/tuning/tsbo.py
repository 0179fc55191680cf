"""Two-stage Bayesian optimisation (TSBO) of a black-box cost on log-scaled bounds.

Stage 1 searches the whole (wide, log-scaled) box; stage 2 searches a box narrowed around the
stage-1 best, `shrink` times the stage-1 width in every log-dimension (shifted, not clipped,
to stay inside the original bounds), warm-started with the stage-1 evaluations that fall in
it. This is the reading of Bertipaglia et al. (IEEE IV 2022) given in the reference notes;
the surrogate here is Optuna's Gaussian-process sampler (or TPE / random for comparison).

Persistence: each stage is an Optuna study in a storage (a JournalStorage file by default,
any RDB URL such as PostgreSQL otherwise). A rerun after the process was killed resumes:
finished evaluations are kept and only the missing ones run. The sampler is re-seeded from
(seed, stage, number of finished evaluations) before every ask, so a resumed run proposes
what the uninterrupted run would have proposed.

A failed evaluation (the objective returns NaN or inf: a diverging filter) is recorded as a
FAIL trial and the study goes on.

`skopt_tsbo` runs the same two stages with scikit-optimize's gp_minimize (the alternative
backend), persisted as a JSON-lines log of evaluations.
"""

from __future__ import annotations

import json
import logging
import math
import os
import socket
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.settings import SettingsError
from pipeline.tuning.trials import NullTracker, TrialTracker

log = logging.getLogger(__name__)

Space = Mapping[str, tuple[float, float]]  # name -> (low, high), searched on a log scale
Objective = Callable[[dict[str, float]], float]
OnTrial = Callable[["TrialRecord"], None]

SAMPLERS = ("gp", "tpe", "random")
BACKENDS = ("optuna", "skopt")
EVALUATED = "evaluated"  # user attr marking a trial this module finished (not a stale one)
WORKER = f"{socket.gethostname()}:{os.getpid()}"
DIVERGED = "diverged"  # user attr of an evaluation that failed because the filter diverged


@dataclass(frozen=True)
class TSBOSettings:
    n_stage1: int
    n_stage2: int
    shrink: float  # stage-2 log-width / stage-1 log-width, per dimension
    n_startup: int  # random evaluations before the surrogate takes over in stage 1
    n_startup_stage2: int  # counting the warm-start evaluations
    sampler: str
    seed: int

    def __post_init__(self) -> None:
        if self.sampler not in SAMPLERS:
            raise ValueError(f"sampler '{self.sampler}' not one of {SAMPLERS}")
        if not 0 < self.shrink <= 1:
            raise ValueError("shrink must lie in (0, 1]")


@dataclass(frozen=True)
class TwoStageBO:
    """A two-stage BO as a params.yaml section writes it (tune, hybrid.fusion): budgets, the
    sampler, and the weight of the non-linear RMSE in the cost. The seed is the pipeline's."""

    n_stage1: int
    n_stage2: int
    shrink: float
    n_startup: int
    n_startup_stage2: int
    sampler: str
    cost_nl_weight: float

    def __post_init__(self) -> None:
        if self.sampler not in SAMPLERS:
            raise SettingsError(f"params.yaml: sampler '{self.sampler}' is not one of {SAMPLERS}")
        if not 0 < self.shrink <= 1:
            raise SettingsError(f"params.yaml: shrink {self.shrink} must lie in (0, 1]")

    def tsbo(
        self, seed: int, n_stage1: int | None = None, n_stage2: int | None = None
    ) -> TSBOSettings:
        """The optimiser's settings (with other budgets when given: the tyre filters')."""
        return TSBOSettings(
            n_stage1=int(self.n_stage1 if n_stage1 is None else n_stage1),
            n_stage2=int(self.n_stage2 if n_stage2 is None else n_stage2),
            shrink=float(self.shrink),
            n_startup=int(self.n_startup),
            n_startup_stage2=int(self.n_startup_stage2),
            sampler=self.sampler,
            seed=int(seed),
        )


@dataclass
class TrialRecord:
    stage: int
    number: int
    params: dict[str, float]
    value: float | None  # None for a failed evaluation
    warm: bool = False  # a stage-1 evaluation copied into stage 2 (not a new evaluation)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class TSBOResult:
    trials: list[TrialRecord]
    box_stage2: dict[str, tuple[float, float]] | None
    n_evaluations: int = 0
    extras: dict[str, Any] = field(default_factory=dict)

    @property
    def evaluated(self) -> list[TrialRecord]:
        """The trials that cost an objective evaluation, in the order they ran."""
        return [t for t in self.trials if not t.warm]

    @property
    def best(self) -> TrialRecord:
        ok = [t for t in self.evaluated if t.value is not None]
        if not ok:
            raise RuntimeError("no evaluation succeeded: every candidate diverged")
        return min(ok, key=lambda t: t.value)

    def top(self, k: int) -> list[TrialRecord]:
        ok = sorted((t for t in self.evaluated if t.value is not None), key=lambda t: t.value)
        return ok[:k]


def narrowed_box(
    space: Space, centre: Mapping[str, float], shrink: float
) -> dict[str, tuple[float, float]]:
    """The stage-2 box: `shrink` of each log-width, centred on `centre`, kept inside `space`."""
    box = {}
    for name, (lo, hi) in space.items():
        llo, lhi = math.log(lo), math.log(hi)
        width = shrink * (lhi - llo)
        c = min(max(math.log(centre[name]), llo), lhi)
        a = min(max(c - width / 2, llo), lhi - width)
        box[name] = (math.exp(a), math.exp(a + width))
    return box


def _finite(value: float | None) -> bool:
    return value is not None and math.isfinite(value)


# ----------------------------------------------------------------------------- optuna


def _sampler(kind: str, seed: int, n_startup: int):
    import optuna

    if kind == "gp":
        return optuna.samplers.GPSampler(
            seed=seed, n_startup_trials=n_startup, deterministic_objective=True
        )
    if kind == "tpe":
        return optuna.samplers.TPESampler(seed=seed, n_startup_trials=n_startup)
    return optuna.samplers.RandomSampler(seed=seed)


def _distributions(box: Space):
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


def _records(study, stage: int) -> list[TrialRecord]:
    from optuna.trial import TrialState

    out = []
    for t in study.get_trials(deepcopy=False):
        warm = bool(t.user_attrs.get("warm", False))
        if not (warm or is_evaluation(t)):
            continue
        value = t.value if t.state == TrialState.COMPLETE else None
        out.append(TrialRecord(stage, t.number, dict(t.params), value, warm))
    return out


def _outcome(value: float, rank: int) -> tuple[str, None, dict[str, float]]:
    """What a tracker is told of an evaluation: its state and its cost (as `train_cost`: the
    tuning cost is on the training manoeuvres) at its rank."""
    if math.isfinite(value):
        return "COMPLETE", None, {"evaluation": rank, "train_cost": value}
    return "FAIL", None, {"evaluation": rank}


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
    dists = _distributions(box)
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
                    tracker.end(*_outcome(value, rank), step=rank)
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


def _open_study(storage, name: str):
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    return optuna.create_study(
        storage=storage, study_name=name, direction="minimize", load_if_exists=True
    )


def tsbo(
    objective: Objective,
    space: Space,
    settings: TSBOSettings,
    storage,
    study_name: str,
    on_trial: OnTrial | None = None,
    two_stage: bool = True,
    tracker: TrialTracker | None = None,
) -> TSBOResult:
    """Two-stage BO (or, with two_stage=False, one stage of n_stage1 + n_stage2 evaluations:
    the baseline it is benchmarked against)."""
    from optuna.trial import create_trial

    s = settings
    n1 = s.n_stage1 if two_stage else s.n_stage1 + s.n_stage2
    study1 = _open_study(storage, f"{study_name}-stage1")
    ran = run_stage(
        study1, objective, space, n1, s.sampler, s.seed, s.n_startup, 1, on_trial, tracker=tracker
    )
    trials = _records(study1, 1)
    if not two_stage:
        return TSBOResult(trials, None, ran)

    study2 = _open_study(storage, f"{study_name}-stage2")
    if "box" in study2.user_attrs:
        box = {k: tuple(v) for k, v in study2.user_attrs["box"].items()}
    else:
        best = min((t for t in trials if t.value is not None), key=lambda t: t.value, default=None)
        centre = best.params if best else {k: math.sqrt(lo * hi) for k, (lo, hi) in space.items()}
        box = narrowed_box(space, centre, s.shrink)
        study2.set_user_attr("box", {k: list(v) for k, v in box.items()})
    dists = _distributions(box)
    warm_done = {t.user_attrs.get("warm_from") for t in study2.get_trials(deepcopy=False)}
    for t in trials:
        inside = all(box[k][0] <= v <= box[k][1] for k, v in t.params.items())
        if t.value is not None and inside and t.number not in warm_done:
            study2.add_trial(
                create_trial(
                    params=t.params,
                    distributions=dists,
                    value=t.value,
                    user_attrs={"warm": True, "warm_from": t.number},
                )
            )
    ran += run_stage(
        study2,
        objective,
        box,
        s.n_stage2,
        s.sampler,
        s.seed,
        s.n_startup_stage2,
        2,
        on_trial,
        tracker=tracker,
    )
    return TSBOResult(trials + _records(study2, 2), box, ran)


def random_search(
    objective: Objective, space: Space, n: int, seed: int, on_trial: OnTrial | None = None
) -> TSBOResult:
    """Log-uniform random search (a baseline), not persisted."""
    rng = np.random.default_rng(seed)
    trials = []
    for i in range(n):
        params = {
            k: float(math.exp(rng.uniform(math.log(lo), math.log(hi))))
            for k, (lo, hi) in space.items()
        }
        value = float(objective(params))
        rec = TrialRecord(1, i, params, value if math.isfinite(value) else None)
        trials.append(rec)
        if on_trial:
            on_trial(rec)
    return TSBOResult(trials, None, n)


# ----------------------------------------------------------------------------- skopt


def skopt_tsbo(
    objective: Objective,
    space: Space,
    settings: TSBOSettings,
    log_path: str | Path | None,
    on_trial: OnTrial | None = None,
    two_stage: bool = True,
    tracker: TrialTracker | None = None,
    study_name: str = "skopt",
) -> TSBOResult:
    """The two stages with skopt.gp_minimize. A failed evaluation enters gp_minimize as a
    penalty (twice the worst finite cost so far, 1e3 before any), which it needs to keep its
    surrogate finite; it is recorded as failed. Evaluations are appended to `log_path` as
    JSON lines and reused on a rerun (a resumed run is valid but not identical to an
    uninterrupted one: gp_minimize's random state is not persisted)."""
    from skopt import gp_minimize
    from skopt.space import Real

    s = settings
    log_file = Path(log_path) if log_path else None
    done: list[TrialRecord] = []
    if log_file and log_file.exists():
        done = [
            TrialRecord(**json.loads(line))
            for line in log_file.read_text().splitlines()
            if line.strip()
        ]
    else:
        if log_file:
            log_file.parent.mkdir(parents=True, exist_ok=True)
            log_file.write_text("")
    names = list(space)
    trials: list[TrialRecord] = list(done)
    ran = 0
    tracker = tracker or NullTracker()

    def penalty() -> float:
        finite = [t.value for t in trials if t.value is not None]
        return 2.0 * max(finite) if finite else 1e3

    def run(stage: int, box: Space, n_calls: int, n_initial: int, seed: int) -> None:
        nonlocal ran
        previous = [t for t in trials if t.stage == stage and not t.warm]
        x0 = [[t.params[k] for k in names] for t in trials if t.stage == stage]
        y0 = [t.value if t.value is not None else penalty() for t in trials if t.stage == stage]
        if stage == 2:
            for t in trials:
                inside = all(box[k][0] <= t.params[k] <= box[k][1] for k in names)
                if t.stage == 1 and t.value is not None and inside:
                    x0.append([t.params[k] for k in names])
                    y0.append(t.value)
        remaining = n_calls - len(previous)
        if remaining <= 0:
            return

        def func(x: list[float]) -> float:
            nonlocal ran
            params = {k: float(v) for k, v in zip(names, x, strict=True)}
            number = len([t for t in trials if t.stage == stage])
            study = f"{study_name}-stage{stage}"
            with tracker.trial(number, {**params, "tsbo_stage": stage}, study):
                value = float(objective(params))
                ok = math.isfinite(value)
                tracker.end(*_outcome(value, number + 1), step=number + 1)
            rec = TrialRecord(stage, number, params, value if ok else None)
            trials.append(rec)
            ran += 1
            if log_file:
                with log_file.open("a") as handle:
                    handle.write(json.dumps(rec.to_dict()) + "\n")
            if on_trial:
                on_trial(rec)
            return value if ok else penalty()

        dims = [Real(box[k][0], box[k][1], prior="log-uniform", name=k) for k in names]
        n_init = max(0, min(n_initial - len(y0), remaining))
        gp_minimize(
            func,
            dims,
            n_calls=remaining,
            n_initial_points=n_init,
            x0=x0 or None,
            y0=y0 or None,
            random_state=seed + len(previous),
            acq_func="gp_hedge",
        )

    n1 = s.n_stage1 if two_stage else s.n_stage1 + s.n_stage2
    run(1, space, n1, s.n_startup, s.seed)
    if not two_stage:
        return TSBOResult(trials, None, ran)
    best = min(
        (t for t in trials if t.stage == 1 and t.value is not None),
        key=lambda t: t.value,
        default=None,
    )
    centre = best.params if best else {k: math.sqrt(lo * hi) for k, (lo, hi) in space.items()}
    box = narrowed_box(space, centre, s.shrink)
    run(2, box, s.n_stage2, s.n_startup_stage2, s.seed + 1)
    return TSBOResult(trials, box, ran)
