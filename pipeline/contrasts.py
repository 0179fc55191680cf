"""The comparisons of the paper that the KPI bootstrap (pipeline.kpi.summarise) makes paired:
each `Contrast` one estimator or group against another, each `Interaction` the difference of
two contrasts' improvements; paper_contrasts and paper_interactions list section 4.3's.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from pipeline.estimators import catalogue


@dataclass(frozen=True)
class Contrast:
    """A comparison the paper discusses: ``candidate`` against ``baseline``.

    Either side is one estimator, or a group whose best (lowest) value is taken per KPI and per
    bootstrap resample, so that choosing the best of a group is part of what the interval covers.
    """

    name: str
    candidate: tuple[str, ...]
    baseline: tuple[str, ...]


def paper_contrasts(available: Iterable[str]) -> list[Contrast]:
    """The comparisons of section 4.3 (and the hybrids' goals) whose estimators are all
    available; the groups are the estimator catalogue's families and measurement sets."""
    have = set(available)
    mb, dd = catalogue.MODEL_BASED, catalogue.DATA_DRIVEN
    imu, tyre = catalogue.IMU, catalogue.IMU_TYRE
    pairs = [
        ("ukf vs ekf", ("ukf",), ("ekf",)),
        ("ekf_tyre vs ukf", ("ekf_tyre",), ("ukf",)),
        (
            "ukf_tyre vs other model-based",
            ("ukf_tyre",),
            tuple(n for n in catalogue.names(mb) if n != "ukf_tyre"),
        ),
        ("ukf_tyre vs ekf_tyre", ("ukf_tyre",), ("ekf_tyre",)),
        ("rnn vs ffnn", ("rnn",), ("ffnn",)),
        ("rnn_tyre vs ffnn_tyre", ("rnn_tyre",), ("ffnn_tyre",)),
    ]
    # what tyre forces do to each estimator
    for base in catalogue.names(measurements=imu):
        with_tyre = catalogue.tyre_variant(base)
        if with_tyre:
            pairs.append((f"{with_tyre} vs {base}", (with_tyre,), (base,)))
    others = (*catalogue.names(mb), *catalogue.names(dd))
    for hybrid in catalogue.names(catalogue.HYBRID):
        measurements = catalogue.entry(hybrid).measurements
        pairs += [
            (f"{hybrid} vs all others", (hybrid,), others),
            (f"{hybrid} vs model-based", (hybrid,), catalogue.names(mb, measurements)),
            (f"{hybrid} vs data-driven", (hybrid,), catalogue.names(dd, measurements)),
        ]
    pairs += [
        ("data-driven vs model-based (IMU)", catalogue.names(dd, imu), catalogue.names(mb, imu)),
        (
            "data-driven vs model-based (tyre)",
            catalogue.names(dd, tyre),
            catalogue.names(mb, tyre),
        ),
        ("data-driven tyre vs IMU", catalogue.names(dd, tyre), catalogue.names(dd, imu)),
        ("model-based tyre vs IMU", catalogue.names(mb, tyre), catalogue.names(mb, imu)),
    ]
    out = []
    for name, candidate, baseline in pairs:
        candidate = tuple(c for c in candidate if c in have)
        baseline = tuple(b for b in baseline if b in have)
        if candidate and baseline:
            out.append(Contrast(name, candidate, baseline))
    return out


@dataclass(frozen=True)
class Interaction:
    """``first`` contrast's improvement_pct minus ``second``'s (percentage points)."""

    name: str
    first: str
    second: str


def paper_interactions() -> list[Interaction]:
    """The paper: tyre forces help the EKF more than the UKF (the UKF copes better with
    non-linearity), and help the networks more than the filters."""
    return [
        Interaction("tyre benefit: ekf minus ukf", "ekf_tyre vs ekf", "ukf_tyre vs ukf"),
        Interaction(
            "tyre benefit: data-driven minus model-based",
            "data-driven tyre vs IMU",
            "model-based tyre vs IMU",
        ),
    ]
