"""The paper's own numbers and the estimator groups its tables, claims and figures use.

The groups are read from the one estimator catalogue (pipeline/estimators/catalogue.py), in
its order: Table 1 is the model-based family, Table 2 the data-driven one, Table 3 the hybrids
(beyond the paper); "IMU only" and "with tyre forces" are the paper's eight split by
measurement set.
"""

from __future__ import annotations

from collections.abc import Sequence

from pipeline.estimators import catalogue
from pipeline.estimators.catalogue import label as label  # re-exported for the report modules

MODEL_BASED = catalogue.names(catalogue.MODEL_BASED)
DATA_DRIVEN = catalogue.names(catalogue.DATA_DRIVEN)
HYBRID = catalogue.names(catalogue.HYBRID)
OTHERS = (*MODEL_BASED, *DATA_DRIVEN)  # the paper's eight, what a hybrid must beat
IMU_ONLY = tuple(n for n in catalogue.names(measurements=catalogue.IMU) if n in OTHERS)
WITH_TYRE = tuple(n for n in catalogue.names(measurements=catalogue.IMU_TYRE) if n in OTHERS)

KPI_LABELS = {"rmse": "RMSE", "rmse_nl": "RMSE_nl", "me": "ME", "me_nl": "ME_nl"}

# where each family's standard deviation comes from (the interval table and findings)
UNCERTAINTY_SOURCE_BY_FAMILY = {
    catalogue.MODEL_BASED: "covariance, calibrated on val",  # tune.calibrate_std
    catalogue.DATA_DRIVEN: "MC dropout, calibrated on val",
    # both hybrids rescale their std on the validation set (the fused std by 191 for hybrid_tyre)
    catalogue.HYBRID: "network or fused covariance, calibrated on val",
}

# Tables 1 and 2 of the paper (deg), to set this data's numbers against
PAPER = {
    "ekf": {"rmse": 0.421, "rmse_nl": 0.563, "me": 1.368, "me_nl": 1.271},
    "ekf_tyre": {"rmse": 0.391, "rmse_nl": 0.488, "me": 1.257, "me_nl": 1.169},
    "ukf": {"rmse": 0.394, "rmse_nl": 0.490, "me": 1.180, "me_nl": 1.068},
    "ukf_tyre": {"rmse": 0.370, "rmse_nl": 0.448, "me": 1.113, "me_nl": 0.994},
    "ffnn": {"rmse": 0.379, "rmse_nl": 0.645, "me": 1.635, "me_nl": 1.509},
    "ffnn_tyre": {"rmse": 0.209, "rmse_nl": 0.206, "me": 0.784, "me_nl": 0.592},
    "rnn": {"rmse": 0.392, "rmse_nl": 0.560, "me": 1.649, "me_nl": 1.495},
    "rnn_tyre": {"rmse": 0.225, "rmse_nl": 0.234, "me": 0.783, "me_nl": 0.643},
}


def uncertainty_source(name: str) -> str:
    """Where the estimator's standard deviation comes from ("" for one not catalogued)."""
    if name not in catalogue.CATALOGUE:
        return ""
    return UNCERTAINTY_SOURCE_BY_FAMILY[catalogue.CATALOGUE[name].family]


def paper_best(group: Sequence[str], kpi: str) -> float:
    """The paper's best (lowest) value of a KPI over a group of its estimators."""
    return min(PAPER[g][kpi] for g in group)


def paper_pct(candidate: Sequence[str], baseline: Sequence[str], kpi: str) -> float | None:
    """The paper's improvement (baseline - candidate) / baseline in percent, from its tables;
    None when an estimator of either group is not in them."""
    if not all(n in PAPER for n in (*candidate, *baseline)):
        return None
    base = paper_best(baseline, kpi)
    return 100.0 * (base - paper_best(candidate, kpi)) / base
