"""Typed settings read strictly from params.yaml sections.

A stage's section becomes a frozen dataclass through `from_params(cls, section, where)`: every
field must be present (params.yaml is the one place a tunable number lives, so a dataclass
default would be a second one) and every key must be a field (a typo in params.yaml must not be
silently ignored). Nested dataclasses are read the same way; a field typed `Mapping` keeps its
mapping as given (e.g. a type mix or per-parameter bounds).
"""

from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Mapping
from typing import Any, TypeVar

T = TypeVar("T")


class SettingsError(ValueError):
    """A params.yaml section that does not match its settings class; names the key."""


def _dataclass_of(annotation: Any) -> type | None:
    """The dataclass in `annotation` (X, X | None, Optional[X]), if any."""
    if dataclasses.is_dataclass(annotation):
        return annotation
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        for arg in typing.get_args(annotation):
            if dataclasses.is_dataclass(arg):
                return arg
    return None


def from_params(cls: type[T], section: Mapping[str, Any] | None, where: str) -> T:
    """`cls` built from `section`; `where` is the section's path in params.yaml (e.g. "tune")
    for the error message. Unknown and missing keys are errors naming the key."""
    if not isinstance(section, Mapping):
        raise SettingsError(f"params.yaml: '{where}' must be a mapping, got {section!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(section) - set(fields))
    if unknown:
        raise SettingsError(
            f"params.yaml: unknown key '{where}.{unknown[0]}' (known: {', '.join(fields)})"
        )
    missing = [name for name in fields if name not in section]
    if missing:
        raise SettingsError(f"params.yaml: '{where}.{missing[0]}' is missing")
    values = {}
    for name, value in section.items():
        nested = _dataclass_of(hints[name])
        if nested is not None and value is not None:
            value = from_params(nested, value, f"{where}.{name}")
        values[name] = value
    return cls(**values)


def to_params(settings: Any) -> dict[str, Any]:
    """The inverse of `from_params`: plain dicts, for MLflow params and study fingerprints."""
    return dataclasses.asdict(settings)
