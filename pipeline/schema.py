"""Canonical signals of a manoeuvre and their validation.

SI units, radians, ISO 8855 axes (x forward, y left, z up; positive yaw rate and positive
steering turn left; beta = atan(vy / vx)).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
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
# the simulator's noise-free sideslip, where the campaign has one (ingest reads it from the
# simulator's truth/ folder; a user's own logs have none). Evaluation only: every reader but
# clean (which carries it) and evaluate gets the frames without it (pipeline.io.canonical),
# so no estimator, tuning, training or calibration can see it
TRUTH = "beta_true"
TRUTH_COLUMNS = (TRUTH,)
# the reason the *_tyre estimators give where the data lacks the wheel forces
NO_TYRE_FORCES = "not applicable: the data has no wheel-force channels"
ALL_COLUMNS = (*REQUIRED, *WHEEL_FORCES, REFERENCE)

UNITS = {
    TIME: "s",
    "vx": "m/s",
    "ax": "m/s^2",
    "ay": "m/s^2",
    "yaw_rate": "rad/s",
    "delta": "rad",
    REFERENCE: "rad",
    TRUTH: "rad",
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

# a manoeuvre of this set is never trained, tuned, calibrated or selected on: split puts it in
# its own subset, which only evaluate reads (the built-in powered test campaign)
POWERED_TEST = "powered_test"
MANOEUVRE_SETS = ("", POWERED_TEST)

MANIFEST_COLUMNS = (
    "manoeuvre_id",
    "type",
    "esc",
    "set",  # "" or POWERED_TEST: held out for evaluate only (catalogue column `set`)
    "source_file",
    "n_samples",
    "duration_s",
    "content_hash",
)


class DataError(ValueError):
    """Bad input data; the message names the file, the channel and the problem.

    Optional, keyword only: `canonical`, the canonical column a log channel maps to (shown as
    "channel 'IMU_YawRate' (yaw_rate)"); `line`, a 1-based line number of a text file (the
    catalogue); `row`, a 1-based data row of a log (the header not counted); `column`, a
    column of a table that is not a log channel (the catalogue's 'esc').
    """

    def __init__(
        self,
        source: str,
        channel: str | None,
        problem: str,
        *,
        canonical: str | None = None,
        line: int | None = None,
        row: int | None = None,
        column: str | None = None,
    ) -> None:
        self.source = str(source)
        self.channel = channel
        self.problem = problem
        self.canonical = canonical
        self.line = line
        self.row = row
        self.column = column
        super().__init__(f"{self.location}: {problem}")

    @property
    def location(self) -> str:
        """Where the problem is: "file[, line N][, column 'c'][, channel 'x' (c)][, data row N]"."""
        parts = [self.source]
        if self.line is not None:
            parts.append(f"line {self.line}")
        if self.column:
            parts.append(f"column '{self.column}'")
        if self.channel:
            named = self.canonical and self.canonical != self.channel
            parts.append(f"channel '{self.channel}'" + (f" ({self.canonical})" if named else ""))
        if self.row is not None:
            parts.append(f"data row {self.row}")
        return ", ".join(parts)

    def __reduce__(self) -> tuple:
        # ingest reads logs in worker processes: an error comes back whole, not as its message
        return (_data_error, (self.source, self.channel, self.problem, self._extras()))

    def _extras(self) -> dict[str, object]:
        keys = ("canonical", "line", "row", "column")
        return {k: getattr(self, k) for k in keys if getattr(self, k) is not None}


def _data_error(
    source: str, channel: str | None, problem: str, extras: dict[str, object]
) -> DataError:
    return DataError(source, channel, problem, **extras)


def without_truth(frame: pd.DataFrame) -> pd.DataFrame:
    """The frame without the evaluation-only truth columns (itself when it has none)."""
    present = [c for c in TRUTH_COLUMNS if c in frame.columns]
    return frame.drop(columns=present) if present else frame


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


def tyre_forces_missing(subsets: Mapping[str, Sequence[pd.DataFrame]]) -> str | None:
    """Why estimators that need the wheel forces cannot run on these subsets (e.g. train and
    val), or None when every manoeuvre carries all twelve channels.

    A campaign with forces on some manoeuvres only is not applicable either: the tyre variants
    would be tuned, trained and scored on another set of manoeuvres than the rest, and the
    paper's comparison is paired on one test set. The reason says how many have them.
    """
    counts = {
        name: (sum(map(has_tyre_forces, frames)), len(frames)) for name, frames in subsets.items()
    }
    with_forces = sum(n for n, _ in counts.values())
    total = sum(t for _, t in counts.values())
    if with_forces == total:
        return None
    if with_forces == 0:
        return NO_TYRE_FORCES
    per_subset = ", ".join(f"{name} {n} of {t}" for name, (n, t) in counts.items())
    return (
        f"not applicable: the wheel-force channels are on {with_forces} of {total} manoeuvres "
        f"only ({per_subset}); the tyre variants need them on every manoeuvre"
    )
