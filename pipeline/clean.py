"""Cleaning: the paper's speed threshold and statistical outlier removal that spares real dynamics.

Each kept series is contiguous and uniformly sampled, because the filters and the LSTM run
through time: a short run of bad samples (a sensor spike, a NaN burst of a few samples) is
replaced by linear interpolation between its good neighbours; a longer invalid stretch (speed
below the threshold, a logger dropout or NaN burst too long to bridge) splits the manoeuvre
there. Every valid stretch of at least `min_samples` is kept as a segment of its own,
`<manoeuvre_id>~<k>` (k from 1, only when there are two or more), which the split keeps in one
subset with its siblings (`segment_origin`), so that no sample outside a hole is lost and no
manoeuvre leaks across subsets. Every removed or replaced sample is counted per channel and
reason.

A spike is a sample whose deviation from a moving median exceeds n_sigma robust standard
deviations (Hampel rule, MAD scaled by 1.4826) in a run no longer than `max_spike_s`, and that
no physically related channel confirms: a limit-handling peak shows in ay, yaw rate, steering
and the lateral tyre forces together, a sensor spike in one channel only. Only input channels
confirm an input's peak: the reference sideslip, which a deployed estimator never has, may be
confirmed by the inputs but never confirms them.
"""

from __future__ import annotations

import logging
import re
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy import ndimage
from tqdm import tqdm

from pipeline.io.canonical import content_hash
from pipeline.schema import (
    IMU,
    REFERENCE,
    SAMPLE_RATE_HZ,
    TIME,
    TRUTH_COLUMNS,
    WHEEL_FORCES,
    WHEELS,
)

log = logging.getLogger(__name__)

MAD_TO_SIGMA = 1.4826

# channels whose deviations confirm each other's: lateral dynamics, longitudinal dynamics
_LATERAL = ("ay", "yaw_rate", "delta", REFERENCE, *(f"fy_{w}" for w in WHEELS))
_LONGITUDINAL = ("ax", "vx", *(f"fx_{w}" for w in WHEELS))
_VERTICAL = (*(f"fz_{w}" for w in WHEELS), "ay", "ax")


SEGMENT_SEP = "~"
_SEGMENT = re.compile(rf"(.+){SEGMENT_SEP}(\d+)")


def segment_id(manoeuvre_id: str, k: int) -> str:
    """The id of the k-th segment (from 1) of a manoeuvre that a hole split."""
    return f"{manoeuvre_id}{SEGMENT_SEP}{k}"


def segment_origin(manoeuvre_id: str) -> str:
    """The manoeuvre a segment was cut from (the id itself for one that was not split): the
    unit the split assigns to one subset."""
    match = _SEGMENT.fullmatch(manoeuvre_id)
    return match.group(1) if match else manoeuvre_id


def related_channels(channel: str) -> tuple[str, ...]:
    """The channels whose deviations confirm `channel`'s as real dynamics."""
    groups = [g for g in (_LATERAL, _LONGITUDINAL, _VERTICAL) if channel in g]
    return tuple(
        dict.fromkeys(c for g in groups for c in g if c not in (channel, REFERENCE))
        if channel != REFERENCE
        else dict.fromkeys(c for g in groups for c in g if c != channel)
    )


@dataclass(frozen=True)
class CleanConfig:
    """The cleaning thresholds. The ingest and clean stages read them from params.yaml
    `clean:` (with pipeline.settings.from_params: every field, no default used); the defaults
    are the paper's, for `sideslip predict` (pipeline.predict, pipeline.cli), which cleans a
    log outside the pipeline. The canonical rate is not a setting."""

    vx_min: float = 2.5
    hampel_window_s: float = 0.03
    scale_window_s: float = 0.25
    hampel_n_sigma: float = 6.0
    agree_n_sigma: float = 4.0
    max_spike_s: float = 0.05
    max_gap_s: float = 0.05
    min_samples: int = 50
    sample_rate_hz: float = field(default=SAMPLE_RATE_HZ, init=False)


@dataclass
class CleanReport:
    """Per channel and reason, how many samples were removed or replaced."""

    n_in: int = 0
    n_out: int = 0
    removed: dict[str, dict[str, int]] = field(default_factory=dict)
    excluded: str | None = None
    # [start_s, end_s] of each kept segment in the input's time, when a hole split it
    segments: list[list[float]] = field(default_factory=list)

    def count(self, channel: str, reason: str, n: int) -> None:
        if n:
            self.removed.setdefault(channel, {})
            self.removed[channel][reason] = self.removed[channel].get(reason, 0) + int(n)

    def to_dict(self) -> dict:
        entry = {
            "n_in": self.n_in,
            "n_out": self.n_out,
            "removed": self.removed,
            "excluded": self.excluded,
        }
        if self.segments:
            entry["segments"] = self.segments
        return entry


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) index pairs of the True runs of a boolean array."""
    padded = np.concatenate([[False], mask, [False]])
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    return list(zip(edges[::2], edges[1::2], strict=True))


def noise_sigma(x: np.ndarray) -> float:
    """The white-noise level of a channel, from the MAD of its first differences (which
    removes the slow dynamics; a difference of white noise has sqrt(2) times its sigma)."""
    steps = np.diff(x)
    return float(MAD_TO_SIGMA * np.median(np.abs(steps - np.median(steps))) / np.sqrt(2.0))


def hampel_score(x: np.ndarray, half_window: int, scale_half_window: int) -> np.ndarray:
    """|x - moving median| in robust standard deviations (the Hampel rule).

    The scale is the largest of: the local MAD; the channel's noise level over the whole
    manoeuvre (so that quiet, quantised or noise-free stretches do not flag every step); and
    the local roughness, the moving median of |second difference| over 2 * scale_half_window
    + 1 samples, scaled to equal the noise sigma on white noise. Genuine fast dynamics (a brake
    pulse, the peak of a limit transient) are rough over many samples, a glitch at one or two
    samples only, so the roughness floor spares the first and not the second."""
    size = 2 * half_window + 1
    median = ndimage.median_filter(x, size=size, mode="nearest")
    deviation = np.abs(x - median)
    mad = ndimage.median_filter(deviation, size=size, mode="nearest")
    floor = max(noise_sigma(x), 1e-12 + 1e-9 * float(np.max(np.abs(x), initial=0.0)))
    second = np.abs(np.diff(x, 2, prepend=x[0], append=x[-1]))
    roughness = ndimage.median_filter(second, size=2 * scale_half_window + 1, mode="nearest")
    scale = np.maximum(np.maximum(MAD_TO_SIGMA * mad, floor), roughness / (0.6745 * np.sqrt(6.0)))
    return deviation / scale


def _returns(x: np.ndarray, start: int, end: int) -> bool:
    """A spike leaves and comes back: the samples either side agree with each other far better
    than with the run. An edge (a step steer, a kerb strike that shifts the level) does not."""
    before = x[start - 1] if start > 0 else x[end]
    after = x[end] if end < x.size else before
    excursion = np.max(np.abs(x[start:end] - 0.5 * (before + after)))
    return abs(after - before) < 0.5 * excursion


def _isolated_runs(
    x: np.ndarray, candidate: np.ndarray, confirmed: np.ndarray, max_run: int
) -> np.ndarray:
    """The candidate runs that are short, unconfirmed and come back to where they left."""
    mask = np.zeros_like(candidate)
    for start, end in _runs(candidate):
        if end - start <= max_run and not confirmed[start:end].any() and _returns(x, start, end):
            mask[start:end] = True
    return mask


def _windows(cfg: CleanConfig, rate_hz: float) -> tuple[int, int, int]:
    half = max(1, int(round(cfg.hampel_window_s * rate_hz)))
    scale = max(half, int(round(cfg.scale_window_s * rate_hz)))
    return half, scale, max(1, int(round(cfg.max_spike_s * rate_hz)))


def channel_spikes(x: np.ndarray, cfg: CleanConfig, rate_hz: float) -> np.ndarray:
    """Spikes of one channel on its own, at its own rate (no related channel to confirm).

    Ingest uses this on channels logged faster than 100 Hz before it resamples them: the
    anti-aliasing filter would otherwise spread a one-sample glitch over several samples,
    with ringing, where it no longer looks like one."""
    half, scale, max_run = _windows(cfg, rate_hz)
    if not np.isfinite(x).all() or x.size <= 2 * scale:
        return np.zeros(x.size, dtype=bool)
    candidate = hampel_score(x, half, scale) > cfg.hampel_n_sigma
    return _isolated_runs(x, candidate, np.zeros_like(candidate), max_run)


def find_spikes(frame: pd.DataFrame, cfg: CleanConfig) -> dict[str, np.ndarray]:
    """Boolean masks of unconfirmed spikes per channel."""
    half, scale, max_run = _windows(cfg, cfg.sample_rate_hz)
    channels = [c for c in (*IMU, *WHEEL_FORCES, REFERENCE) if c in frame.columns]
    scores = {}
    for c in channels:
        x = frame[c].to_numpy(dtype=float)
        if np.isfinite(x).all() and x.size > 2 * scale:
            scores[c] = hampel_score(x, half, scale)
    spikes = {}
    reach = np.ones(2 * max_run + 1, dtype=bool)  # confirmation may lag by a few samples
    for c, score in scores.items():
        candidate = score > cfg.hampel_n_sigma
        if not candidate.any():
            continue
        others = [scores[o] > cfg.agree_n_sigma for o in related_channels(c) if o in scores]
        confirmed = (
            ndimage.binary_dilation(np.logical_or.reduce(others), structure=reach)
            if others
            else np.zeros_like(candidate)
        )
        mask = _isolated_runs(frame[c].to_numpy(dtype=float), candidate, confirmed, max_run)
        if mask.any():
            spikes[c] = mask
    return spikes


def _interpolate(x: np.ndarray, bad: np.ndarray) -> np.ndarray:
    good = ~bad
    out = x.copy()
    out[bad] = np.interp(np.flatnonzero(bad), np.flatnonzero(good), x[good])
    return out


def clean_manoeuvre(
    frame: pd.DataFrame, cfg: CleanConfig
) -> tuple[list[pd.DataFrame], CleanReport]:
    """The cleaned segments of a manoeuvre, in time order (one for a manoeuvre without a hole
    it cannot bridge; none when nothing usable is left), and what was removed."""
    report = CleanReport(n_in=len(frame))
    frame = frame.reset_index(drop=True)
    max_gap = max(1, int(round(cfg.max_gap_s * cfg.sample_rate_hz)))
    # the simulator's truth is carried along (cut with the rows), never cleaned nor judged:
    # neither its NaNs nor its values decide which samples stay
    signal_columns = [c for c in frame.columns if c != TIME and c not in TRUTH_COLUMNS]

    # a long invalid stretch cuts the series; short NaN bursts are bridged
    invalid = np.zeros(len(frame), dtype=bool)
    bridged: dict[str, np.ndarray] = {}
    for c in signal_columns:
        nan = frame[c].isna().to_numpy()
        if nan.all() and c not in IMU:
            continue  # an optional channel the log lacks: nothing to clean
        short = np.zeros_like(nan)
        for start, end in _runs(nan):
            if end - start <= max_gap and start > 0 and end < len(frame):
                short[start:end] = True
            else:
                invalid[start:end] = True
                report.count(c, "nan_burst_removed", end - start)
        if short.any():
            bridged[c] = short
    slow = frame["vx"].to_numpy() <= cfg.vx_min
    report.count("vx", "below_vx_min", int((slow & ~invalid).sum()))
    invalid |= slow

    valid_runs = _runs(~invalid)
    if not valid_runs:
        report.excluded = _nothing_valid(slow, cfg)
        return [], report
    kept = [(start, end) for start, end in valid_runs if end - start >= cfg.min_samples]
    too_short = sum(end - start for start, end in valid_runs) - sum(e - s for s, e in kept)
    if not kept:
        # the count is n_out: the reason reads the same for every manoeuvre, for the summary
        report.excluded = f"too short (fewer than min_samples={cfg.min_samples} samples left)"
        return [], report
    if too_short:
        report.count("all", "segment_shorter_than_min_samples", too_short)
    segments = [_clean_stretch(frame, start, end, bridged, cfg, report) for start, end in kept]
    report.n_out = sum(len(segment) for segment in segments)
    if len(segments) > 1:
        t = frame[TIME].to_numpy(dtype=float)
        report.segments = [[float(t[start]), float(t[end - 1])] for start, end in kept]
    return segments, report


def _clean_stretch(
    frame: pd.DataFrame,
    start: int,
    end: int,
    bridged: Mapping[str, np.ndarray],
    cfg: CleanConfig,
    report: CleanReport,
) -> pd.DataFrame:
    """The valid stretch [start, end) of a manoeuvre, its short NaN bursts and spikes
    interpolated, its time from 0."""
    out = frame.iloc[start:end].reset_index(drop=True).copy()
    for c, short in bridged.items():
        short = short[start:end]
        if short.any() and (~short).any():
            out[c] = _interpolate(out[c].to_numpy(dtype=float), short)
            report.count(c, "nan_interpolated", int(short.sum()))
    for c, mask in find_spikes(out, cfg).items():
        out[c] = _interpolate(out[c].to_numpy(dtype=float), mask)
        report.count(c, "spike_interpolated", int(mask.sum()))
    out[TIME] = out[TIME] - out[TIME].iloc[0]
    return out


def _nothing_valid(slow: np.ndarray, cfg: CleanConfig) -> str:
    """Why no sample of a manoeuvre is valid, in words that read the same for every manoeuvre
    it applies to (so that a summary can count them); `slow` marks the samples at or below
    vx_min, the other invalid ones are in NaN stretches too long to bridge."""
    too_slow = f"speed at or below vx_min={cfg.vx_min} m/s"
    nan = f"NaN stretches longer than max_gap_s={cfg.max_gap_s} s"
    if slow.all():
        return f"no sample left ({too_slow} throughout)"
    if not slow.any():
        return f"no sample left ({nan} throughout)"
    return f"no sample left ({too_slow}, or {nan}, throughout)"


def exclusion_summary(excluded: Mapping[str, str | None]) -> str:
    """One line for a dataset cleaning left empty: how many manoeuvres each reason excluded."""
    reasons = Counter(r for r in excluded.values() if r)
    parts = [f"{n} {reason}" for reason, n in reasons.most_common()]
    return f"no manoeuvre left after cleaning: all {len(excluded)} excluded, " + "; ".join(parts)


@dataclass
class CleanResult:
    """A campaign cleaned by `clean_dataset`: the manoeuvres kept and what cleaning did to
    every one (CleanReport.to_dict, by id, in input order)."""

    cleaned: dict[str, pd.DataFrame]
    manoeuvres: dict[str, dict]
    sample_rate_hz: float

    @property
    def excluded(self) -> dict[str, str]:
        return {i: e["excluded"] for i, e in self.manoeuvres.items() if e["excluded"]}

    def totals(self) -> dict[str, dict[str, int]]:
        """Removed or replaced samples per channel and reason, over the campaign."""
        totals: dict[str, dict[str, int]] = {}
        for entry in self.manoeuvres.values():
            for channel, reasons in entry["removed"].items():
                for reason, n in reasons.items():
                    totals.setdefault(channel, {}).setdefault(reason, 0)
                    totals[channel][reason] += n
        return totals

    @property
    def n_samples_in(self) -> int:
        return sum(e["n_in"] for e in self.manoeuvres.values())

    @property
    def n_samples_out(self) -> int:
        return sum(len(f) for f in self.cleaned.values())

    @property
    def n_split(self) -> int:
        """Manoeuvres that holes split into segments."""
        return sum(1 for e in self.manoeuvres.values() if e.get("segments"))

    def report(self) -> dict:
        """reports/clean.json: every removed sample, per manoeuvre, channel and reason."""
        return {
            "n_manoeuvres_in": len(self.manoeuvres),
            "n_manoeuvres_out": len({segment_origin(i) for i in self.cleaned}),
            # a manoeuvre split at holes counts once above and once per segment here
            "n_manoeuvres_split": self.n_split,
            "n_segments_out": len(self.cleaned),
            "excluded": self.excluded,
            "n_samples_in": self.n_samples_in,
            "n_samples_out": self.n_samples_out,
            "totals": self.totals(),
            "manoeuvres": self.manoeuvres,
        }

    def manifest(self, manifest: pd.DataFrame) -> pd.DataFrame:
        """The input manifest's rows of the manoeuvres kept, one per segment (a split
        manoeuvre's row repeated with its segments' ids), with their new length and hash."""
        segments: dict[str, list[str]] = {}
        for cleaned_id in self.cleaned:
            segments.setdefault(segment_origin(cleaned_id), []).append(cleaned_id)
        kept = manifest[manifest["manoeuvre_id"].isin(segments)]
        kept = kept.loc[kept.index.repeat([len(segments[i]) for i in kept["manoeuvre_id"]])].copy()
        kept["manoeuvre_id"] = [c for i in dict.fromkeys(kept["manoeuvre_id"]) for c in segments[i]]
        kept["n_samples"] = [len(self.cleaned[i]) for i in kept["manoeuvre_id"]]
        kept["duration_s"] = kept["n_samples"] / self.sample_rate_hz
        kept["content_hash"] = [content_hash(self.cleaned[i]) for i in kept["manoeuvre_id"]]
        return kept

    def metrics(self) -> dict[str, float]:
        spikes = sum(r.get("spike_interpolated", 0) for r in self.totals().values())
        return {
            "n_manoeuvres": len(self.cleaned),
            "n_excluded": len(self.excluded),
            "n_split": self.n_split,
            "n_samples": self.n_samples_out,
            "n_removed": self.n_samples_in - self.n_samples_out,
            "n_spikes_interpolated": spikes,
        }


def clean_dataset(frames: Mapping[str, pd.DataFrame], cfg: CleanConfig) -> CleanResult:
    """Every manoeuvre cleaned (`clean_manoeuvre`); an excluded one is logged and reported."""
    cleaned: dict[str, pd.DataFrame] = {}
    per_manoeuvre = {}
    for manoeuvre_id, frame in tqdm(frames.items(), desc="clean", disable=None):
        segments, report = clean_manoeuvre(frame, cfg)
        per_manoeuvre[manoeuvre_id] = report.to_dict()
        if not segments:
            log.warning("%s excluded: %s", manoeuvre_id, report.excluded)
        elif len(segments) == 1:
            cleaned[manoeuvre_id] = segments[0]
        else:
            log.info("%s split by holes into %d segments", manoeuvre_id, len(segments))
            for k, segment in enumerate(segments, start=1):
                cleaned[segment_id(manoeuvre_id, k)] = segment
    return CleanResult(cleaned, per_manoeuvre, cfg.sample_rate_hz)
