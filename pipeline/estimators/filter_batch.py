"""Many EKF / UKF candidates on many manoeuvres at once, on all cores (the tuning inner loop).

`pack` concatenates manoeuvres into the contiguous arrays of `PackedData`; `candidate_errors`
runs every candidate parameter set (a theta row, FilterConfig.theta) on every packed
manoeuvre with the compiled batch kernel (pipeline.estimators._kernels.batch), in the
thread-balanced order of `balanced_order`; `candidate_kpis` turns its error statistics into
the tuning's KPIs.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numba as nb
import numpy as np
import pandas as pd

from pipeline.estimators._kernels.batch import batch_errors
from pipeline.estimators._kernels.layout import (
    E_MAX,
    E_MAX_NL,
    E_N,
    E_N_NL,
    E_NEES,
    E_NIS,
    E_SSE,
    E_SSE_NL,
    E_SSI,
    N_ERR,
)
from pipeline.estimators.filter_config import kind_of
from pipeline.estimators.filters import INNOVATION_COLUMNS, _inputs, _pseudo_arrays
from pipeline.schema import DT, DataError, has_tyre_forces
from pipeline.vehicle import Vehicle


@dataclass(frozen=True)
class PackedData:
    """Manoeuvres concatenated into contiguous arrays for the compiled batch kernel."""

    ids: tuple[str, ...]
    offsets: np.ndarray
    delta: np.ndarray
    vx: np.ndarray
    ay: np.ndarray
    yaw_rate: np.ndarray
    fy_front: np.ndarray
    fy_rear: np.ndarray
    beta: np.ndarray
    nonlinear: np.ndarray
    has_forces: bool
    # pseudo-measurements of beta and their std per sample (NaN arrays when there are none)
    beta_pseudo: np.ndarray
    beta_pseudo_std: np.ndarray
    has_pseudo: bool

    @property
    def n_samples(self) -> int:
        return int(self.offsets[-1])

    @property
    def lengths(self) -> np.ndarray:
        return np.diff(self.offsets)


def pack(
    frames: Mapping[str, pd.DataFrame] | Sequence[tuple[str, pd.DataFrame]],
    ay_threshold: float,
    tyre: bool = True,
    max_samples: int | None = None,
    pseudo: Mapping[str, tuple[np.ndarray, np.ndarray]] | None = None,
) -> PackedData:
    """Concatenate manoeuvres; `tyre` keeps the axle forces when every frame has them.
    Samples with |ay| >= `ay_threshold` [m/s^2] are the non-linear range of the _nl errors
    (params.yaml evaluate.ay_nl: the cost a tuning minimises scores what evaluate scores).
    `max_samples` keeps only the first samples of each manoeuvre (tuning-time decimation:
    the filter must run at its own sample rate, so data are shortened, never resampled).
    `pseudo` maps every manoeuvre id to its (beta_pseudo, beta_pseudo_std) arrays, one value
    per sample of the frame (NaN where there is none), for the network-informed filters."""
    items = list(frames.items()) if isinstance(frames, Mapping) else list(frames)
    if not items:
        raise ValueError("no manoeuvres to pack")
    with_forces = tyre and all(has_tyre_forces(f) for _, f in items)
    cols: dict[str, list[np.ndarray]] = {
        c: [] for c in ("delta", "vx", "ay", "yaw_rate", "fyf", "fyr", "beta", "bp", "bps")
    }
    lengths = []
    for mid, frame in items:
        if pseudo is None:
            bp = bps = np.full(len(frame), np.nan)
        elif mid not in pseudo:
            raise DataError(mid, "beta_pseudo", "no pseudo-measurement for this manoeuvre")
        else:
            bp, bps = _pseudo_arrays(*pseudo[mid], len(frame), mid)
        if max_samples is not None:
            frame = frame.iloc[:max_samples]
            bp, bps = bp[:max_samples], bps[:max_samples]
        cols["bp"].append(bp)
        cols["bps"].append(bps)
        if "beta" not in frame.columns:
            raise DataError(mid, "beta", "reference sideslip needed to score a filter")
        delta, vx, ay, yaw_rate, fyf, fyr = _inputs(frame, with_forces, mid)
        for key, arr in zip(
            ("delta", "vx", "ay", "yaw_rate", "fyf", "fyr"),
            (delta, vx, ay, yaw_rate, fyf, fyr),
            strict=True,
        ):
            cols[key].append(arr)
        cols["beta"].append(frame["beta"].to_numpy(dtype=np.float64))
        lengths.append(len(frame))
    cat = {k: np.ascontiguousarray(np.concatenate(v)) for k, v in cols.items()}
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
    return PackedData(
        ids=tuple(mid for mid, _ in items),
        offsets=offsets,
        delta=cat["delta"],
        vx=cat["vx"],
        ay=cat["ay"],
        yaw_rate=cat["yaw_rate"],
        fy_front=cat["fyf"],
        fy_rear=cat["fyr"],
        beta=cat["beta"],
        nonlinear=np.abs(cat["ay"]) >= ay_threshold,
        has_forces=with_forces,
        beta_pseudo=cat["bp"],
        beta_pseudo_std=cat["bps"],
        has_pseudo=pseudo is not None,
    )


def candidate_errors(
    name: str, vehicle: Vehicle, thetas: np.ndarray, data: PackedData, dt: float = DT
) -> np.ndarray:
    """Error statistics (n_sets, n_manoeuvres, 6) of each candidate (theta row) on each
    manoeuvre, columns E_* of _kernels.layout (sums of squared beta error, counts, maxima; all
    and in the non-linear range the data were packed with);
    NaN rows where a filter diverged. Runs on all numba threads. Data packed with `pseudo`
    are filtered with the pseudo update, its noise scaled by each theta's T_PSEUDO_SCALE."""
    kind = kind_of(name)
    if kind.tyre and not data.has_forces:
        raise DataError("dataset", "fy_*", f"'{name}' needs tyre forces; the data have none")
    thetas = np.ascontiguousarray(np.atleast_2d(thetas), dtype=np.float64)
    n_sets = thetas.shape[0]
    n_man = len(data.ids)
    task_lengths = np.tile(
        data.lengths, n_sets
    )  # task t: candidate t // n_man, manoeuvre t % n_man
    order = balanced_order(task_lengths, nb.get_num_threads())
    out = np.empty((n_sets, n_man, N_ERR))
    # without pseudo data the arguments are omitted, which compiles the plain filter's kernel
    pseudo = (data.beta_pseudo, data.beta_pseudo_std) if data.has_pseudo else ()
    batch_errors(
        kind.is_ukf,
        kind.nz,
        vehicle.packed(),
        thetas,
        dt,
        data.offsets,
        order,
        data.delta,
        data.vx,
        data.ay,
        data.yaw_rate,
        data.fy_front,
        data.fy_rear,
        data.beta,
        data.nonlinear,
        out,
        *pseudo,
    )
    return out


def balanced_order(lengths: np.ndarray, n_threads: int) -> np.ndarray:
    """The tasks (their lengths, the work each takes) in an order whose contiguous equal-count
    blocks, one per thread, carry nearly equal work. numba gives each thread one contiguous
    block of a prange's iterations (measured: parallel_chunksize changed nothing), so the
    longest-first order handed one core all the long manoeuvres (two-thread speedup 1.47 on
    bench_filters' problem). Longest first, dealt to the blocks in a snake (0, 1, .., n-1,
    n-1, .., 0, ...), each block then longest first."""
    lengths = np.asarray(lengths)
    n = len(lengths)
    by_length = np.argsort(-lengths, kind="stable")
    n_threads = max(1, min(int(n_threads), n))
    period = np.r_[np.arange(n_threads), np.arange(n_threads)[::-1]]
    block = period[np.arange(n) % (2 * n_threads)]
    return np.concatenate([by_length[block == b] for b in range(n_threads)]).astype(np.int64)


def candidate_kpis(errors: np.ndarray) -> dict[str, np.ndarray]:
    """The tuning's KPIs in degrees per candidate (rows of `errors`): rmse and rmse_nl, the
    means over manoeuvres (rmse_nl over those that reach the non-linear range), as
    pipeline.kpi's "mean" aggregate; pooled_me and pooled_me_nl, the largest absolute error
    over the whole set, as pipeline.kpi's "pooled" aggregate of me and me_nl (not the mean of
    the per-manoeuvre maxima that Tables 1 and 2 call ME). NaN for a candidate that diverged
    on any manoeuvre. Also the consistency statistics anis (NIS, not divided by nz) and anees
    (of beta, the covariance's own std), and rms_innov_<measurement> (signal units; 0 for the
    forces of a Y1 filter)."""
    errors = np.atleast_3d(errors)
    with np.errstate(invalid="ignore", divide="ignore"):
        rmse = np.sqrt(errors[..., E_SSE] / errors[..., E_N])
        has_nl = errors[..., E_N_NL] > 0
        rmse_nl = np.where(has_nl, np.sqrt(errors[..., E_SSE_NL] / errors[..., E_N_NL]), np.nan)
    diverged = np.isnan(errors[..., E_SSE]).any(axis=1)
    deg = 180.0 / math.pi
    out = {
        "rmse": rmse.mean(axis=1) * deg,
        "rmse_nl": np.array(
            [
                np.nanmean(row[m]) if m.any() else np.nan
                for row, m in zip(rmse_nl, has_nl, strict=True)
            ]
        )
        * deg,
        "pooled_me": errors[..., E_MAX].max(axis=1) * deg,
        "pooled_me_nl": np.where(
            has_nl.any(axis=1), np.where(has_nl, errors[..., E_MAX_NL], 0.0).max(axis=1), np.nan
        )
        * deg,
    }
    with np.errstate(invalid="ignore", divide="ignore"):
        n = errors[..., E_N]
        # consistency: each manoeuvre's time-averaged NIS (divide by nz for the normalised
        # one) and NEES of beta, averaged over manoeuvres (a manoeuvre is one run, as
        # pipeline.consistency's ANEES); RMS innovation per measurement, mean over manoeuvres
        out["anis"] = (errors[..., E_NIS] / n).mean(axis=1)
        out["anees"] = (errors[..., E_NEES] / n).mean(axis=1)
        for j, col in enumerate(INNOVATION_COLUMNS[:4]):
            out[f"rms_{col}"] = np.sqrt(errors[..., E_SSI + j] / n).mean(axis=1)
    for key in out:
        out[key] = np.where(diverged, np.nan, out[key])
    return out
