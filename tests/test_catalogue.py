"""The estimator catalogue is the one list: every family's own configuration covers exactly its
estimators, with the same measurement set."""

from __future__ import annotations

from pipeline.estimators import catalogue
from pipeline.estimators.filter_config import KINDS
from pipeline.estimators.hybrids import COMBINATIONS
from pipeline.estimators.networks import HYBRID_VARIANTS, PAPER_HIDDEN, VARIANTS
from pipeline.reporting import figures, paper


def test_each_family_configures_exactly_its_catalogued_estimators():
    assert tuple(KINDS) == catalogue.names(catalogue.MODEL_BASED)
    assert tuple(VARIANTS) == catalogue.names(catalogue.DATA_DRIVEN)
    assert tuple(HYBRID_VARIANTS) == tuple(COMBINATIONS) == catalogue.names(catalogue.HYBRID)
    assert set(PAPER_HIDDEN) == set(VARIANTS) | set(HYBRID_VARIANTS)
    assert set(figures.COLOURS) == set(catalogue.ESTIMATORS)
    assert set(paper.PAPER) == set(paper.OTHERS)


def test_the_measurement_set_is_the_family_configurations_own():
    for name, kind in KINDS.items():
        assert kind.tyre == catalogue.entry(name).needs_tyre_forces
    for name, variant in {**VARIANTS, **HYBRID_VARIANTS}.items():
        assert variant.needs_tyre_forces == catalogue.entry(name).needs_tyre_forces
    for name, combination in COMBINATIONS.items():
        assert combination.tyre == catalogue.entry(name).needs_tyre_forces


def test_groups_and_tyre_variants():
    assert paper.IMU_ONLY == ("ekf", "ukf", "ffnn", "rnn")
    assert paper.WITH_TYRE == ("ekf_tyre", "ukf_tyre", "ffnn_tyre", "rnn_tyre")
    assert [catalogue.tyre_variant(n) for n in catalogue.names(measurements=catalogue.IMU)] == [
        f"{n}_tyre" for n in catalogue.names(measurements=catalogue.IMU)
    ]
    assert catalogue.tyre_variant("ekf_tyre") is None and catalogue.tyre_variant("x") is None
    assert catalogue.label("hybrid_tyre") == "Hybrid Tyre" and catalogue.label("x") == "x"
