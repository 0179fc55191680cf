"""The network variants (each estimator's network kind and input set) and the paper's
architectures (paper section 3)."""

from __future__ import annotations

from dataclasses import dataclass

from pipeline.schema import IMU, SAMPLE_RATE_HZ, WHEEL_FORCES

# What a tuned UKF adds to a hybrid network's inputs (pipeline/estimators/hybrids.py): its
# beta, the beta standard deviation from its covariance and its innovations (measurement minus
# the prior's predicted measurement), all computed causally on the cleaned log.
UKF_FEATURES_Y1 = ("ukf_beta", "ukf_beta_std", "ukf_innov_ay", "ukf_innov_yaw_rate")
UKF_FEATURES_Y2 = (*UKF_FEATURES_Y1, "ukf_innov_fy_front", "ukf_innov_fy_rear")

INPUT_SETS: dict[str, tuple[str, ...]] = {
    "I1": IMU,
    "I2": (*IMU, *WHEEL_FORCES),
    "I1U": (*IMU, *UKF_FEATURES_Y1),
    "I2U": (*IMU, *WHEEL_FORCES, *UKF_FEATURES_Y2),
}
KINDS = ("ffnn", "lstm")


@dataclass(frozen=True)
class Variant:
    """What distinguishes the four estimators: network kind and input set."""

    kind: str
    input_set: str

    @property
    def inputs(self) -> tuple[str, ...]:
        return INPUT_SETS[self.input_set]

    @property
    def needs_tyre_forces(self) -> bool:
        return self.input_set.startswith("I2")


VARIANTS: dict[str, Variant] = {
    "ffnn": Variant("ffnn", "I1"),
    "ffnn_tyre": Variant("ffnn", "I2"),
    "rnn": Variant("lstm", "I1"),
    "rnn_tyre": Variant("lstm", "I2"),
}
# the UKF-informed networks of the hybrid estimators: searched like the others, trained on
# inputs that include the UKF's features
HYBRID_VARIANTS: dict[str, Variant] = {
    "hybrid": Variant("ffnn", "I1U"),
    "hybrid_tyre": Variant("ffnn", "I2U"),
}

# Paper section 3. The window is 0.20 s at 100 Hz.
PAPER_HIDDEN: dict[str, tuple[int, ...]] = {
    "ffnn": (250, 100),
    "ffnn_tyre": (150, 50),
    "rnn": (100, 80),
    "rnn_tyre": (100, 50),
    # no paper architecture: the hybrids start from the FFNN of the same measurement set
    "hybrid": (250, 100),
    "hybrid_tyre": (150, 50),
}
PAPER_WINDOW = int(round(0.20 * SAMPLE_RATE_HZ))
PAPER_DROPOUT = 0.2


def variant(name: str) -> Variant:
    known = {**VARIANTS, **HYBRID_VARIANTS}
    if name not in known:
        raise ValueError(f"unknown network '{name}'; known: {tuple(known)}")
    return known[name]
