"""params.yaml's `evaluate:` section (`EvaluateSettings`), checked on construction."""

from __future__ import annotations

from dataclasses import dataclass

from pipeline.estimators import catalogue
from pipeline.settings import SettingsError


@dataclass(frozen=True)
class EvaluateSettings:
    """params.yaml `evaluate:` (read with pipeline.settings.from_params)."""

    estimators: tuple[str, ...]  # the user's selection, names of the estimator catalogue
    ay_nl: float  # m/s^2: |ay| at or above it is the non-linear range (_nl KPIs)
    bootstrap_resamples: int  # over test manoeuvres
    confidence: float  # of the bootstrap intervals
    hist_bin_deg: float  # Figs. 6 and 8
    interval_confidence: float  # the Gaussian interval whose coverage and width are reported
    min_test_manoeuvres: int  # below it findings.md decides no claim
    equivalence_pct: float  # an interval of the improvement within +- this: "equivalent"
    power: float  # of the minimum detectable differences in reports/power.json
    # processes that score the estimators and seeds (a count: no result depends on it)
    workers: int
    # s: the start-up window at the head of each test series (pipeline.startup, kpi_tables.md)
    startup_s: float

    def __post_init__(self) -> None:
        unknown = [name for name in self.estimators if name not in catalogue.CATALOGUE]
        if unknown:
            raise SettingsError(
                f"params.yaml: evaluate.estimators: unknown estimator '{unknown[0]}' "
                f"(known: {', '.join(catalogue.ESTIMATORS)})"
            )
        coerced = {
            "estimators": tuple(self.estimators),
            "ay_nl": float(self.ay_nl),
            "bootstrap_resamples": int(self.bootstrap_resamples),
            "confidence": float(self.confidence),
            "hist_bin_deg": float(self.hist_bin_deg),
            "interval_confidence": float(self.interval_confidence),
            "min_test_manoeuvres": int(self.min_test_manoeuvres),
            "equivalence_pct": float(self.equivalence_pct),
            "power": float(self.power),
            "workers": int(self.workers),
            "startup_s": float(self.startup_s),
        }
        for key, value in coerced.items():
            object.__setattr__(self, key, value)
        for key in ("confidence", "interval_confidence", "power"):
            if not 0.0 < getattr(self, key) < 1.0:
                raise SettingsError(
                    f"params.yaml: evaluate.{key} must lie in (0, 1), got {getattr(self, key)}"
                )
        for key in (
            "ay_nl",
            "hist_bin_deg",
            "bootstrap_resamples",
            "equivalence_pct",
            "workers",
            "startup_s",
        ):
            if not getattr(self, key) > 0:
                raise SettingsError(f"params.yaml: evaluate.{key} must be > 0")
