"""The one list of estimators: name, family, measurement set, label, model path.

Everything that lists estimators (stages' command lines, evaluate, the tables, the figures,
the registry) reads this catalogue; the paper's 2 x 2 design is its `family` x `measurements`.
The family-specific configuration (filter kind, network variant, hybrid combination) stays with
its estimator module, keyed by the same names.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

MODEL_BASED = "model-based"
DATA_DRIVEN = "data-driven"
HYBRID = "hybrid"
IMU = "IMU"
IMU_TYRE = "IMU + tyre forces"
# what a stage writes instead of a model where its estimator cannot be built on this data (a
# tyre variant without wheel forces): the model file itself for a filter, this file in the
# model folder for a network or a hybrid; {"estimator": name, "not_applicable": reason}
NOT_APPLICABLE_FILE = "not_applicable.json"


class NotApplicableError(LookupError):
    """The estimator was not built here, for a stated reason (see NOT_APPLICABLE_FILE)."""


@dataclass(frozen=True)
class EstimatorEntry:
    name: str
    family: str  # MODEL_BASED | DATA_DRIVEN | HYBRID
    measurements: str  # IMU | IMU_TYRE
    label: str  # as the paper's tables write it
    model_kind: str  # the models/ sub-folder: filters | networks | hybrids

    @property
    def needs_tyre_forces(self) -> bool:
        return self.measurements == IMU_TYRE

    def model_path(self, models_dir: str | Path = "models") -> Path:
        """A filter is one JSON file, a network or a hybrid a folder."""
        base = Path(models_dir) / self.model_kind
        return base / f"{self.name}.json" if self.model_kind == "filters" else base / self.name


CATALOGUE: dict[str, EstimatorEntry] = {
    e.name: e
    for e in (
        EstimatorEntry("ekf", MODEL_BASED, IMU, "EKF", "filters"),
        EstimatorEntry("ekf_tyre", MODEL_BASED, IMU_TYRE, "EKF Tyre", "filters"),
        EstimatorEntry("ukf", MODEL_BASED, IMU, "UKF", "filters"),
        EstimatorEntry("ukf_tyre", MODEL_BASED, IMU_TYRE, "UKF Tyre", "filters"),
        EstimatorEntry("ffnn", DATA_DRIVEN, IMU, "FFNN", "networks"),
        EstimatorEntry("ffnn_tyre", DATA_DRIVEN, IMU_TYRE, "FFNN Tyre", "networks"),
        EstimatorEntry("rnn", DATA_DRIVEN, IMU, "RNN", "networks"),
        EstimatorEntry("rnn_tyre", DATA_DRIVEN, IMU_TYRE, "RNN Tyre", "networks"),
        EstimatorEntry("hybrid", HYBRID, IMU, "Hybrid", "hybrids"),
        EstimatorEntry("hybrid_tyre", HYBRID, IMU_TYRE, "Hybrid Tyre", "hybrids"),
    )
}
ESTIMATORS: tuple[str, ...] = tuple(CATALOGUE)


def entry(name: str) -> EstimatorEntry:
    if name not in CATALOGUE:
        raise ValueError(f"unknown estimator '{name}'; known: {ESTIMATORS}")
    return CATALOGUE[name]


def names(family: str | None = None, measurements: str | None = None) -> tuple[str, ...]:
    """The estimators of a family and/or measurement set, in catalogue order."""
    return tuple(
        e.name
        for e in CATALOGUE.values()
        if (family is None or e.family == family)
        and (measurements is None or e.measurements == measurements)
    )


def label(name: str) -> str:
    """The name as the paper's tables write it (the name itself for one not catalogued)."""
    return CATALOGUE[name].label if name in CATALOGUE else name


def tyre_variant(name: str) -> str | None:
    """The estimator that adds tyre forces to `name` (ekf -> ekf_tyre), or None: by DESIGN.md,
    `<name>_tyre` is the same estimator on measurement set Y2 / input set I2."""
    variant = f"{name}_tyre"
    if name in CATALOGUE and CATALOGUE[name].measurements == IMU and variant in CATALOGUE:
        return variant
    return None
