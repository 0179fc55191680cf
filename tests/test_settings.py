from dataclasses import dataclass
from typing import Any

import pytest

from pipeline.settings import SettingsError, from_params, to_params


@dataclass(frozen=True)
class Inner:
    alpha: float
    beta: float


@dataclass(frozen=True)
class Outer:
    n: int
    inner: Inner
    bounds: dict[str, Any]
    optional: Inner | None


def test_a_section_becomes_nested_frozen_settings_and_back():
    section = {
        "n": 3,
        "inner": {"alpha": 1.0, "beta": 2.0},
        "bounds": {"x": [0, 1]},
        "optional": None,
    }
    settings = from_params(Outer, section, "stage")
    assert settings.inner == Inner(1.0, 2.0) and settings.bounds == {"x": [0, 1]}
    assert to_params(settings) == section


@pytest.mark.parametrize(
    "section,message",
    [
        (
            {
                "n": 3,
                "inner": {"alpha": 1.0, "beta": 2.0, "gamma": 0},
                "bounds": {},
                "optional": None,
            },
            "unknown key 'stage.inner.gamma'",
        ),
        (
            {"n": 3, "inner": {"alpha": 1.0}, "bounds": {}, "optional": None},
            "'stage.inner.beta' is missing",
        ),
        (
            {
                "n": 3,
                "inner": {"alpha": 1.0, "beta": 2.0},
                "bounds": {},
                "optional": None,
                "typo": 1,
            },
            "unknown key 'stage.typo'",
        ),
        ({"n": 3, "inner": 5, "bounds": {}, "optional": None}, "'stage.inner' must be a mapping"),
    ],
)
def test_unknown_and_missing_keys_are_errors_naming_the_key(section, message):
    with pytest.raises(SettingsError, match=message.replace(".", r"\.")):
        from_params(Outer, section, "stage")
