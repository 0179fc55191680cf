"""params.yaml's `tune:` section, read strictly (`TuneSettings`): the two-stage BO budgets, the
backend and storage, the cost, the search box options, the observation-noise low-pass, the
initial covariance and the UKF's sigma points."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from pipeline.estimators.filter_config import EQ6_BANDS
from pipeline.settings import SettingsError
from pipeline.tuning.objective import COSTS
from pipeline.tuning.tsbo_types import BACKENDS, TSBOSettings, TwoStageBO


@dataclass(frozen=True)
class NoiseSettings:
    """The low-pass whose residual is sensor noise."""

    cutoff_hz: float
    numtaps: int


@dataclass(frozen=True)
class InitialCovariance:
    p0_vy: float  # m/s
    p0_r: float  # rad/s


@dataclass(frozen=True)
class SigmaPoints:
    """The UKF's Merwe sigma-point parameters."""

    alpha: float
    beta: float
    kappa: float


@dataclass(frozen=True)
class TuneSettings(TwoStageBO):
    """params.yaml `tune:`. n_stage1/n_stage2 are the Y1 filters' budgets, the *_tyre ones the
    Y2 filters' (six tuned parameters instead of two)."""

    storage: str | None  # None: the journal file the caller names; or an RDB URL
    backend: str  # optuna | skopt
    n_stage1_tyre: int
    n_stage2_tyre: int
    top_k_validation: int
    max_samples_per_manoeuvre: int | None  # keep only the first n samples of each manoeuvre
    box: Mapping[
        str, Sequence[float]
    ]  # the log-scaled search box at 1970 kg (objective.scaled_box)
    bounds: Mapping[str, Sequence[float]]  # absolute overrides of the box, and opt-in parameters
    noise: NoiseSettings
    initial: InitialCovariance
    ukf: SigmaPoints
    log_trials: bool  # one nested tracking run per evaluation (the stage's business)
    cost: str  # beta | beta_innovation (objective.COSTS)
    consistency_weight: float  # weight of the NIS/NEES chi-square penalty (0: none)
    noise_box: float | None  # None: R from sensor statistics; f: tuned in [s / f, s * f]
    eq6_band: str  # literal | clipped (filter_config.EQ6_BANDS)
    calibrate_std: bool  # fit beta_std = sqrt(a^2 std_P^2 + b^2) on validation after tuning
    mu_box: float | None  # None: the identified friction; f: tuned in [mu / f, mu * f]
    heartbeat_interval_s: int  # shared (RDB) storage: a worker silent for grace_period_s
    grace_period_s: int  # is dead and its trial redone

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.backend not in BACKENDS:
            raise SettingsError(f"params.yaml: tune.backend '{self.backend}' not one of {BACKENDS}")
        if self.cost not in COSTS:
            raise SettingsError(f"params.yaml: tune.cost '{self.cost}' not one of {COSTS}")
        if self.eq6_band not in EQ6_BANDS:
            raise SettingsError(
                f"params.yaml: tune.eq6_band '{self.eq6_band}' not one of {EQ6_BANDS}"
            )
        if not self.consistency_weight >= 0:
            raise SettingsError("params.yaml: tune.consistency_weight must be >= 0")
        if self.mu_box is not None and not self.mu_box > 1:
            raise SettingsError(f"params.yaml: tune.mu_box {self.mu_box} must be > 1 or null")
        if self.noise_box is not None and not self.noise_box > 1:
            raise SettingsError(f"params.yaml: tune.noise_box {self.noise_box} must be > 1 or null")

    def bo(self, tyre: bool, seed: int) -> TSBOSettings:
        if tyre:
            return self.tsbo(seed, self.n_stage1_tyre, self.n_stage2_tyre)
        return self.tsbo(seed)
