"""Two-stage Bayesian optimisation (TSBO) of a black-box cost on log-scaled bounds.

Stage 1 searches the whole (wide, log-scaled) box; stage 2 searches a box narrowed around the
stage-1 best, `shrink` times the stage-1 width in every log-dimension (shifted, not clipped,
to stay inside the original bounds), warm-started with the stage-1 evaluations that fall in
it. This is the reading of Bertipaglia et al. (IEEE IV 2022) given in the reference notes;
the surrogate here is Optuna's Gaussian-process sampler (or TPE / random for comparison).

Each stage runs on a persisted Optuna study (pipeline.tuning.optuna_stage: resuming after a
kill, several workers, failed evaluations); settings, trial records and results are
pipeline.tuning.tsbo_types'. `random_search` is the baseline. `skopt_tsbo`
(pipeline.tuning.tsbo_skopt) runs the same two stages with scikit-optimize's gp_minimize (the
alternative backend), persisted as a JSON-lines log of evaluations.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from pipeline.tuning.optuna_stage import distributions, open_study, run_stage, stage_records
from pipeline.tuning.trials import TrialTracker
from pipeline.tuning.tsbo_types import (
    Objective,
    OnTrial,
    Space,
    TrialRecord,
    TSBOResult,
    TSBOSettings,
)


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
    study1 = open_study(storage, f"{study_name}-stage1")
    ran = run_stage(
        study1, objective, space, n1, s.sampler, s.seed, s.n_startup, 1, on_trial, tracker=tracker
    )
    trials = stage_records(study1, 1)
    if not two_stage:
        return TSBOResult(trials, None, ran)

    study2 = open_study(storage, f"{study_name}-stage2")
    if "box" in study2.user_attrs:
        box = {k: tuple(v) for k, v in study2.user_attrs["box"].items()}
    else:
        best = min((t for t in trials if t.value is not None), key=lambda t: t.value, default=None)
        centre = best.params if best else {k: math.sqrt(lo * hi) for k, (lo, hi) in space.items()}
        box = narrowed_box(space, centre, s.shrink)
        study2.set_user_attr("box", {k: list(v) for k, v in box.items()})
    dists = distributions(box)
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
    return TSBOResult(trials + stage_records(study2, 2), box, ran)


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
