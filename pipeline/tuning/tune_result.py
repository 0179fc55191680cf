"""A tuned filter and how it was found (`FilterTuning`): the study, every evaluation with its
training and validation cost, the chosen one, and what the tune stage reports, saves as
provenance and logs of it."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from pipeline.estimators.filter_config import FilterConfig
from pipeline.tuning.objective import CostSpec
from pipeline.tuning.tsbo_types import TrialRecord, TSBOResult, TSBOSettings
from pipeline.tuning.tune_settings import TuneSettings


@dataclass
class FilterTuning:
    """A tuned filter and how it was found: the study, every evaluation with its training and
    validation cost, the chosen one."""

    name: str
    study: str
    settings: TuneSettings
    bo: TSBOSettings
    noise: dict[str, float]
    space: dict[str, tuple[float, float]]
    base: FilterConfig
    result: TSBOResult
    val_kpis: dict[str, np.ndarray]  # per evaluated candidate, in result.evaluated order
    val_cost: np.ndarray
    chosen: int  # index into result.evaluated
    bo_s: float
    seconds: float
    spec: CostSpec | None = None
    # the beta_std calibration fitted on validation (None: the raw covariance is reported)
    calibration: dict[str, Any] | None = None

    @property
    def best(self) -> TrialRecord:
        return self.result.evaluated[self.chosen]

    @property
    def config(self) -> FilterConfig:
        """The chosen filter, with its beta_std calibration when one was fitted."""
        config = self.base.with_tuned(self.best.params)
        if self.calibration is not None:
            config = config.with_tuned(
                {"std_scale": self.calibration["scale"], "std_floor": self.calibration["floor_rad"]}
            )
        return config

    @property
    def validation(self) -> dict[str, float]:
        return {k: float(v[self.chosen]) for k, v in self.val_kpis.items()}

    def trials(self) -> list[dict[str, Any]]:
        return [
            {
                "stage": t.stage,
                "number": t.number,
                "params": t.params,
                "train_cost": t.value,
                "val_cost": float(self.val_cost[i]) if np.isfinite(self.val_cost[i]) else None,
            }
            for i, t in enumerate(self.result.evaluated)
        ]

    def provenance(self) -> dict[str, Any]:
        """What the saved filter says of its tuning."""
        return {
            "study": self.study,
            "backend": self.settings.backend,
            "sampler": self.settings.sampler,
            "tuned": self.best.params,
            "train_cost": self.best.value,
            "validation": self.validation,
            "noise_method": "1.4826 MAD of signal minus zero-phase "
            f"{self.settings.noise.cutoff_hz:g} Hz FIR, train set"
            + (
                ""
                if self.settings.noise_box is None
                else f", tuned within x/{self.settings.noise_box:g}"
            ),
            "cost": self.settings.cost,
            "consistency_weight": self.settings.consistency_weight,
            "beta_std_calibration": self.calibration,
        }

    def params(self, seed: int) -> dict[str, Any]:
        """What the tuning ran with, beyond its settings: for a tracking server."""
        return {
            "estimator": self.name,
            "seed": seed,
            "vehicle": self.base.vehicle.to_dict(),
            "noise": self.noise,
            "space": self.space,
            "bo": asdict(self.bo),
        }

    def metrics(self) -> dict[str, float]:
        return {
            **{f"val_{k}": v for k, v in self.validation.items() if math.isfinite(v)},
            "train_cost": float(self.best.value),
            "val_cost": float(self.val_cost[self.chosen]),
            "n_evaluations": len(self.result.evaluated),
            "tune_s": self.seconds,
        }

    def report(self) -> dict[str, Any]:
        best = self.best
        return {
            "estimator": self.name,
            "study": self.study,
            "space": self.space,
            "box_stage2": self.result.box_stage2,
            "settings": asdict(self.bo),
            "observation_noise": self.noise,
            "n_evaluations": len(self.result.evaluated),
            "n_new_evaluations": self.result.n_evaluations,
            "bo_s": self.bo_s,
            "elapsed_s": self.seconds,
            "best": {
                "stage": best.stage,
                "number": best.number,
                "params": best.params,
                "train_cost": best.value,
                "val_cost": float(self.val_cost[self.chosen]),
            },
            "validation": self.validation,
            "cost": self.settings.cost,
            "signal_scales": None if self.spec is None else self.spec.scales,
            "beta_std_calibration": self.calibration,
            "trials": self.trials(),
        }
