"""The two stages of pipeline.tuning.tsbo with scikit-optimize's gp_minimize (the alternative
backend to Optuna), persisted as a JSON-lines log of evaluations."""

from __future__ import annotations

import json
import math
from pathlib import Path

from pipeline.tuning.trials import NullTracker, TrialTracker
from pipeline.tuning.tsbo import narrowed_box
from pipeline.tuning.tsbo_types import (
    Objective,
    OnTrial,
    Space,
    TrialRecord,
    TSBOResult,
    TSBOSettings,
    tracker_outcome,
)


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
                tracker.end(*tracker_outcome(value, number + 1), step=number + 1)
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
