"""Run a trained estimator on one new log: read (any supported format, via a channel map),
clean as the training data was, check the inputs the estimator needs, estimate, write.

The output has one row per cleaned sample: ``t`` (s from the start of the log, so samples cut
by cleaning leave a visible offset), ``beta_hat`` and ``beta_std`` (rad: the filters' from their
covariance, the networks' from calibrated MC dropout, the hybrids' from their construction;
NaN only for a network saved without a calibration), and ``beta`` where the log carries a
reference.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.clean import CleanConfig, CleanReport, clean_manoeuvre
from pipeline.compensation import CompensationConfig, compensate_campaign
from pipeline.estimators.registry import (
    Estimator,
    load_estimator,
    model_path,
    not_applicable_reason,
)
from pipeline.io.channel_map import ChannelMap, load_channel_map
from pipeline.io.logs import read_log
from pipeline.schema import IMU, REFERENCE, TIME, WHEEL_FORCES, DataError

log = logging.getLogger(__name__)

OUTPUT_FORMATS = (".parquet", ".csv")
_LOG_TIME = "t_log"  # log time, carried through cleaning (which restarts t at zero)


class ModelUnavailable(Exception):
    """The project has no usable model of the estimator asked for; the message says why."""


def unavailable_reason(name: str, models_dir: str | Path = "models") -> str | None:
    """Why `name` cannot run in this project (no model, or its stage did not build one), or
    None when its model is there."""
    path = model_path(name, models_dir)
    if not path.exists():
        return f"no trained '{name}' at {path} (run its stage: dvc repro)"
    return not_applicable_reason(name, models_dir)


def load_model(name: str, models_dir: str | Path = "models") -> Estimator:
    """The trained estimator, or ModelUnavailable with one line saying why there is none."""
    reason = unavailable_reason(name, models_dir)
    if reason:
        raise ModelUnavailable(f"{name} is not available in this project: {reason}")
    try:
        return load_estimator(name, models_dir)
    except DataError:
        raise
    except (OSError, ValueError, LookupError) as err:  # a model file that is damaged
        raise ModelUnavailable(
            f"{name} is not available in this project: its model at "
            f"{model_path(name, models_dir)} cannot be loaded ({err})"
        ) from err


@dataclass
class Prediction:
    frame: pd.DataFrame
    clean: CleanReport
    estimator: str


def required_inputs(estimator: Estimator) -> tuple[str, ...]:
    """Canonical channels the estimator reads: a network's stored input set; for a filter the
    IMU channels, plus for the *_tyre variants the wheel forces (the filters use the lateral
    ones, measurement Y2, but accept a frame only when all twelve are present:
    schema.has_tyre_forces)."""
    spec = getattr(estimator, "spec", None)
    if spec is not None and getattr(spec, "inputs", None):
        return tuple(spec.inputs)
    if estimator.needs_tyre_forces:
        return (*IMU, *WHEEL_FORCES)
    return IMU


def check_inputs(
    frame: pd.DataFrame, needed: tuple[str, ...], channel_map: ChannelMap, source: str, name: str
) -> None:
    """Fail naming the log, the channel and what is wrong when a needed input is unusable."""
    for column in needed:
        spec = channel_map.channels.get(column)
        if spec is None:
            raise DataError(
                source,
                column,
                f"'{name}' needs '{column}' but the channel map {channel_map.source} does not "
                f"map it",
            )
        if column not in frame.columns:
            raise DataError(
                source, spec.channel, f"'{name}' needs '{column}': channel missing or empty"
            )
        n_nan = int(frame[column].isna().sum())
        if n_nan:
            raise DataError(
                source,
                spec.channel,
                f"'{name}' needs '{column}': {n_nan} NaN samples after cleaning",
            )


def predict_log(
    estimator_name: str,
    log_path: str | Path,
    channel_map_path: str | Path,
    models_dir: str | Path = "models",
    clean: CleanConfig | None = None,
    causal: bool = False,
    compensation: CompensationConfig | None = None,
) -> Prediction:
    """The estimate for one log, cleaned with ``clean`` (default: the paper's thresholds) and
    compensated with ``compensation`` (the training data's params.yaml `compensate:`, so the
    estimator sees what it was trained and tuned on; the CAN latency is estimated on this
    log's segments). ``causal`` runs the estimator one sample at a time, as it would run in a
    car (pipeline.estimators.steppers; the same as the batch where the estimator is causal)."""
    source = str(log_path)
    if not Path(log_path).exists():
        raise DataError(source, None, "log file not found")
    estimator = load_model(estimator_name, models_dir)
    channel_map = load_channel_map(channel_map_path)
    clean = clean or CleanConfig()
    # no repairs: a log cut short or with text in a numeric cell is an error here
    raw = read_log(log_path, channel_map, max_gap_s=clean.max_gap_s)
    raw[_LOG_TIME] = raw[TIME]
    for gap in raw.attrs.get("time_gaps", []):
        log.warning(
            "%s: no sample from %.3f s to %.3f s (log time) in %s: not interpolated, cut",
            source,
            gap["start_s"],
            gap["end_s"],
            gap["channels"],
        )
    segments, report = clean_manoeuvre(raw, clean)
    if not segments:
        raise DataError(
            source,
            None,
            f"nothing left after cleaning: {report.excluded} "
            f"({report.n_out} of {report.n_in} samples)",
        )
    removed = report.n_in - report.n_out
    if removed:
        log.info(
            "%s: %d of %d samples removed by cleaning %s",
            source,
            removed,
            report.n_in,
            report.removed,
        )
    if len(segments) > 1:
        log.info(
            "%s: holes split the log into %d segments %s (s from its first sample): each "
            "estimated as a run of its own",
            source,
            len(segments),
            report.segments,
        )
    if compensation is not None:
        by_id = {str(k): frame for k, frame in enumerate(segments)}
        compensated, done = compensate_campaign(by_id, compensation, clean.sample_rate_hz)
        segments = list(compensated.values())
        if done:
            log.info("%s: compensated %s (CAN latency %s s)", source, done["applied"],
                     done["can_latency_s"])  # fmt: skip
    parts = []
    for frame in segments:
        check_inputs(frame, required_inputs(estimator), channel_map, source, estimator_name)
        parts.append(_estimate(estimator, frame, causal))
    result = pd.concat(parts, ignore_index=True)
    if REFERENCE in result.columns and result[REFERENCE].isna().all():
        result = result.drop(columns=REFERENCE)
    n_bad = int((~np.isfinite(result["beta_hat"])).sum())
    if n_bad:
        log.warning("%s: %s gave no estimate on %d samples", source, estimator_name, n_bad)
    return Prediction(result, report, estimator_name)


def _estimate(estimator, frame: pd.DataFrame, causal: bool) -> pd.DataFrame:
    """One cleaned segment's estimate on the log's own time axis, with the reference beside it
    where the log has one."""
    frame = frame.copy()
    t_log = frame.pop(_LOG_TIME).to_numpy()
    if causal:
        from pipeline.estimators.steppers import predict_causal  # torch: only when asked

        out = predict_causal(estimator, frame)
    else:
        out = estimator.predict(frame)
    result = pd.DataFrame(
        {
            TIME: t_log,
            "beta_hat": out["beta_hat"].to_numpy(dtype=float),
            "beta_std": out["beta_std"].to_numpy(dtype=float),
        }
    )
    if REFERENCE in frame.columns:
        result[REFERENCE] = frame[REFERENCE].to_numpy(dtype=float)
    return result


def output_format(out_path: str | Path) -> str:
    """The output's suffix; checked before any work is done."""
    suffix = Path(out_path).suffix.lower()
    if suffix not in OUTPUT_FORMATS:
        raise DataError(str(out_path), None, f"output must end in one of {OUTPUT_FORMATS}")
    return suffix


def write_prediction(frame: pd.DataFrame, out_path: str | Path) -> Path:
    """Parquet or CSV by the file's suffix."""
    out_path = Path(out_path)
    suffix = output_format(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    if suffix == ".parquet":
        frame.to_parquet(out_path, index=False)
    else:
        frame.to_csv(out_path, index=False, float_format="%.9g")
    return out_path
