"""Channel maps: how the channels of a vendor log become the canonical columns.

For each canonical column: the source channel name, its unit, and optionally a scale (e.g. the
inverse steering ratio to turn a steering-wheel angle into a road-wheel angle) and a sign flip
(a vendor axis convention that differs from ISO 8855). SI = sign * scale * to_si(raw).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from pipeline.schema import ALL_COLUMNS, REQUIRED, TIME, DataError

# unit -> (factor, offset) with SI = factor * raw + offset
_UNIT_TO_SI: dict[str, float] = {
    "s": 1.0,
    "ms": 1e-3,
    "us": 1e-6,
    "m/s": 1.0,
    "km/h": 1.0 / 3.6,
    "kph": 1.0 / 3.6,
    "mph": 0.44704,
    "m/s^2": 1.0,
    "m/s2": 1.0,
    "g": 9.80665,
    "rad": 1.0,
    "deg": np.pi / 180.0,
    "rad/s": 1.0,
    "deg/s": np.pi / 180.0,
    "N": 1.0,
    "kN": 1e3,
}
# what each canonical column's unit must convert into
_DIMENSION = {
    "s": "time",
    "ms": "time",
    "us": "time",
    "m/s": "speed",
    "km/h": "speed",
    "kph": "speed",
    "mph": "speed",
    "m/s^2": "accel",
    "m/s2": "accel",
    "g": "accel",
    "rad": "angle",
    "deg": "angle",
    "rad/s": "rate",
    "deg/s": "rate",
    "N": "force",
    "kN": "force",
}
_COLUMN_DIMENSION = {
    TIME: "time",
    "vx": "speed",
    "ax": "accel",
    "ay": "accel",
    "yaw_rate": "rate",
    "delta": "angle",
    "beta": "angle",
}


def column_dimension(column: str) -> str:
    return _COLUMN_DIMENSION.get(column, "force")


def unit_factor(unit: str, source: str = "channel map", channel: str | None = None) -> float:
    if unit not in _UNIT_TO_SI:
        raise DataError(source, channel, f"unknown unit '{unit}'; known: {sorted(_UNIT_TO_SI)}")
    return _UNIT_TO_SI[unit]


@dataclass(frozen=True)
class ChannelSpec:
    channel: str
    unit: str
    scale: float = 1.0
    sign: float = 1.0

    def to_si(self, raw: np.ndarray) -> np.ndarray:
        return self.sign * self.scale * unit_factor(self.unit, channel=self.channel) * raw


@dataclass(frozen=True)
class ChannelMap:
    time: ChannelSpec
    channels: Mapping[str, ChannelSpec] = field(default_factory=dict)
    source: str = "channel map"

    @property
    def source_channels(self) -> list[str]:
        return [spec.channel for spec in self.channels.values()]


def parse_channel_map(raw: Mapping[str, Any], source: str = "channel map") -> ChannelMap:
    """Validate a channel map; every problem names the canonical column it concerns."""
    if not isinstance(raw, Mapping) or "channels" not in raw:
        raise DataError(source, None, "a channel map needs a 'channels' mapping")
    time_raw = raw.get("time", {"channel": "time", "unit": "s"})
    specs: dict[str, ChannelSpec] = {}
    for column, entry in {TIME: time_raw, **raw["channels"]}.items():
        if column not in ALL_COLUMNS:
            raise DataError(source, column, f"not a canonical column; known: {ALL_COLUMNS}")
        if not isinstance(entry, Mapping) or "channel" not in entry or "unit" not in entry:
            raise DataError(source, column, "needs 'channel' and 'unit'")
        unit = str(entry["unit"])
        unit_factor(unit, source, column)
        if _DIMENSION[unit] != column_dimension(column):
            raise DataError(
                source, column, f"unit '{unit}' is not a {column_dimension(column)} unit"
            )
        sign = float(entry.get("sign", 1.0))
        if sign not in (1.0, -1.0):
            raise DataError(source, column, f"sign must be 1 or -1, not {sign}")
        specs[column] = ChannelSpec(
            str(entry["channel"]), unit, float(entry.get("scale", 1.0)), sign
        )
    missing = [c for c in REQUIRED if c != TIME and c not in specs]
    if missing:
        raise DataError(source, missing[0], f"required canonical columns not mapped: {missing}")
    time_spec = specs.pop(TIME)
    return ChannelMap(time=time_spec, channels=specs, source=source)


def load_channel_map(path: str | Path) -> ChannelMap:
    path = Path(path)
    if not path.exists():
        raise DataError(str(path), None, "channel map file not found")
    with path.open() as handle:
        try:
            raw = yaml.safe_load(handle)
        except yaml.YAMLError as err:
            raise DataError(str(path), None, f"not valid YAML: {err}") from err
    return parse_channel_map(raw, str(path))
