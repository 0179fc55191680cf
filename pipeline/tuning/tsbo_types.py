"""What the two-stage Bayesian optimisation (pipeline.tuning.tsbo) takes and gives, shared by
its backends: the search space and objective, the settings (as the optimiser takes them and as
params.yaml writes them), trial records and results, and what a tracker is told of an
evaluation."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

from pipeline.settings import SettingsError

Space = Mapping[str, tuple[float, float]]  # name -> (low, high), searched on a log scale
Objective = Callable[[dict[str, float]], float]
OnTrial = Callable[["TrialRecord"], None]

SAMPLERS = ("gp", "tpe", "random")
BACKENDS = ("optuna", "skopt")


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


def tracker_outcome(value: float, rank: int) -> tuple[str, None, dict[str, float]]:
    """What a tracker is told of an evaluation: its state and its cost (as `train_cost`: the
    tuning cost is on the training manoeuvres) at its rank."""
    if math.isfinite(value):
        return "COMPLETE", None, {"evaluation": rank, "train_cost": value}
    return "FAIL", None, {"evaluation": rank}
