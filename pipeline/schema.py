"""Canonical signals of a manoeuvre and their validation.

SI units, radians, ISO 8855 axes (x forward, y left, z up; positive yaw rate and positive
steering turn left; beta = atan(vy / vx)).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

SAMPLE_RATE_HZ = 100.0
DT = 1.0 / SAMPLE_RATE_HZ

TIME = "t"
IMU = ("vx", "ax", "ay", "yaw_rate", "delta")
REQUIRED = (TIME, *IMU)
WHEELS = ("fl", "fr", "rl", "rr")
WHEEL_FORCES = tuple(f"f{axis}_{wheel}" for wheel in WHEELS for axis in ("x", "y", "z"))
REFERENCE = "beta"
ALL_COLUMNS = (*REQUIRED, *WHEEL_FORCES, REFERENCE)

UNITS = {
    TIME: "s",
    "vx": "m/s",
    "ax": "m/s^2",
    "ay": "m/s^2",
    "yaw_rate": "rad/s",
    "delta": "rad",
    REFERENCE: "rad",
    **{c: "N" for c in WHEEL_FORCES},
}

MANOEUVRE_TYPES = (
    "lane_change",
    "slalom",
    "random_steer",
    "j_turn",
    "spiral",
    "braking_in_turn",
    "skidpad",
    "track_lap",
)

MANIFEST_COLUMNS = (
    "manoeuvre_id",
    "type",
    "esc",
    "source_file",
    "n_samples",
    "duration_s",
    "content_hash",
)


class DataError(ValueError):
    """Bad input data; the message names the file, the channel and the problem."""

    def __init__(self, source: str, channel: str | None, problem: str) -> None:
        self.source = str(source)
        self.channel = channel
        self.problem = problem
        where = f"{self.source}" + (f", channel '{channel}'" if channel else "")
        super().__init__(f"{where}: {problem}")


def has_tyre_forces(frame: pd.DataFrame) -> bool:
    """True when all twelve wheel-force channels are present and not entirely missing."""
    return all(c in frame.columns and frame[c].notna().any() for c in WHEEL_FORCES)


def axle_lateral_forces(frame: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """Front and rear axle lateral forces (wheel frame) as measured by the transducers."""
    fy_front = frame["fy_fl"].to_numpy() + frame["fy_fr"].to_numpy()
    fy_rear = frame["fy_rl"].to_numpy() + frame["fy_rr"].to_numpy()
    return fy_front, fy_rear


@dataclass(frozen=True)
class Manoeuvre:
    """One manoeuvre in canonical form: its manifest row and its signals."""

    manoeuvre_id: str
    type: str
    esc: bool | None
    data: pd.DataFrame
