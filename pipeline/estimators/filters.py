"""EKF and UKF sideslip estimators on the single-track Dugoff model (paper section 2).

`SideslipFilter.predict` runs a whole manoeuvre; `FilterStep` is the causal
one-sample-at-a-time form of a deployed 100 Hz filter; `save_filter` and `load_filter` write and
read models/filters/<name>.json. What a filter is (the four kinds, `FilterConfig`) is
pipeline.estimators.filter_config; the compiled kernels are pipeline.estimators._kernels; many
candidate parameter sets on many manoeuvres at once (the tuning inner loop) is
pipeline.estimators.filter_batch.

Both forms, and the batch evaluation, optionally fuse a pseudo-measurement of sideslip per
sample (beta_pseudo and its standard deviation, e.g. a network's estimate): the
network-informed EKF/UKF. Its noise is (pseudo_beta_scale * beta_pseudo_std)^2, so the scale
is what the tuning adjusts when the network's own uncertainty is too confident or too timid.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pipeline.estimators._kernels.layout import (
    A_FLAG_FRONT,
    A_FLAG_REAR,
    A_STEP,
    D_ADAPT_FRONT,
    D_ADAPT_REAR,
    D_BETA_STD,
    D_FY_FRONT,
    D_FY_REAR,
    D_INNOV,
    D_VY,
    D_YAW_RATE,
    N_AUX,
    N_DIAG,
    WORK_COLS,
    WORK_ROWS,
)
from pipeline.estimators._kernels.run import causal_step, innovations, run_manoeuvre
from pipeline.estimators.catalogue import NotApplicableError
from pipeline.estimators.filter_config import FilterConfig
from pipeline.schema import DataError, axle_lateral_forces, has_tyre_forces


def _inputs(frame: pd.DataFrame, tyre: bool, source: str = "frame"):
    for col in ("vx", "ay", "yaw_rate", "delta"):
        if col not in frame.columns:
            raise DataError(source, col, "missing")
    arrays = [
        np.ascontiguousarray(frame[c].to_numpy(dtype=np.float64))
        for c in ("delta", "vx", "ay", "yaw_rate")
    ]
    if tyre:
        if not has_tyre_forces(frame):
            raise DataError(source, "fy_fl..fy_rr", "tyre forces needed by a *_tyre filter")
        fy_front, fy_rear = axle_lateral_forces(frame)
        arrays += [
            np.ascontiguousarray(fy_front, dtype=np.float64),
            np.ascontiguousarray(fy_rear, dtype=np.float64),
        ]
    else:
        n = len(frame)
        arrays += [np.zeros(n), np.zeros(n)]
    return arrays


def _pseudo_arrays(
    beta_pseudo: Any, beta_pseudo_std: Any, n: int, source: str = "frame"
) -> tuple[np.ndarray, np.ndarray] | None:
    """The pseudo-measurement as two float64 arrays of length n, or None for the plain filter."""
    if beta_pseudo is None and beta_pseudo_std is None:
        return None
    if beta_pseudo is None or beta_pseudo_std is None:
        raise ValueError(f"{source}: beta_pseudo and beta_pseudo_std go together; one is missing")
    out = []
    for name, values in (("beta_pseudo", beta_pseudo), ("beta_pseudo_std", beta_pseudo_std)):
        arr = np.ascontiguousarray(np.asarray(values, dtype=np.float64).reshape(-1))
        if arr.shape[0] != n:
            raise DataError(source, name, f"{arr.shape[0]} samples, the manoeuvre has {n}")
        out.append(arr)
    return out[0], out[1]


# SideslipFilter.predict's innovation columns, in the kernels' D_INNOV order
INNOVATION_COLUMNS = ("innov_ay", "innov_yaw_rate", "innov_fy_front", "innov_fy_rear", "innov_beta")


class SideslipFilter:
    """A configured EKF/UKF: runs whole manoeuvres (`predict`) or steps causally (`stepper`)."""

    def __init__(self, config: FilterConfig, extras: Mapping[str, Any] | None = None) -> None:
        self.config = config
        self.name = config.name
        self.needs_tyre_forces = config.kind.tyre
        self.extras = dict(extras or {})
        self._p = config.vehicle.packed()
        self._theta = config.theta()

    def predict(
        self,
        frame: pd.DataFrame,
        beta_pseudo: np.ndarray | pd.Series | None = None,
        beta_pseudo_std: np.ndarray | pd.Series | None = None,
    ) -> pd.DataFrame:
        """beta_hat, beta_std [rad] and diagnostics, one row per row of `frame`: the estimated
        states and axle forces, the adaptation flags and the innovations (measurement minus the
        prior's prediction; innov_fy_* NaN for Y1). With beta_pseudo and beta_pseudo_std [rad]
        (one per row, NaN where there is none) the filter fuses them as a pseudo-measurement
        after each update; innov_beta is its innovation (NaN where none was fused)."""
        kind = self.config.kind
        n = len(frame)
        delta, vx, ay, yaw_rate, fyf, fyr = _inputs(frame, kind.tyre)
        pseudo = _pseudo_arrays(beta_pseudo, beta_pseudo_std, n)
        beta = np.empty(n)
        diag = np.empty((n, N_DIAG))
        if n:
            args = (
                kind.is_ukf,
                kind.nz,
                self._p,
                self._theta,
                self.config.dt,
                delta,
                vx,
                ay,
                yaw_rate,
                fyf,
                fyr,
                beta,
                diag,
            )
            # without pseudo data the arguments are omitted, which compiles the plain filter
            run_manoeuvre(*args, *(pseudo or ()))
        out = pd.DataFrame(
            {
                "beta_hat": beta,
                "beta_std": self.config.calibrate_std(diag[:, D_BETA_STD]),
                "vy_hat": diag[:, D_VY],
                "yaw_rate_hat": diag[:, D_YAW_RATE],
                "fy_front_hat": diag[:, D_FY_FRONT],
                "fy_rear_hat": diag[:, D_FY_REAR],
                "adapt_front": diag[:, D_ADAPT_FRONT],
                "adapt_rear": diag[:, D_ADAPT_REAR],
                **{col: diag[:, D_INNOV + j] for j, col in enumerate(INNOVATION_COLUMNS)},
            },
            index=frame.index,
        )
        return out

    def stepper(self) -> FilterStep:
        return FilterStep(self.config)

    def save(self, path: str | Path) -> None:
        save_filter(self.config, path, self.extras)


class FilterStep:
    """The causal form: one call per 100 Hz sample, as the filter would run in a car."""

    def __init__(self, config: FilterConfig) -> None:
        self.config = config
        kind = config.kind
        self._is_ukf = kind.is_ukf
        self._nz = kind.nz
        self._p = config.vehicle.packed()
        self._theta = config.theta()
        self.reset()

    def reset(self) -> None:
        self.x = np.zeros(2)
        self.P = np.zeros((2, 2))
        self._aux = np.zeros(N_AUX)
        self._work = np.zeros((WORK_ROWS, WORK_COLS))

    @property
    def adapt_flags(self) -> tuple[float, float]:
        return float(self._aux[A_FLAG_FRONT]), float(self._aux[A_FLAG_REAR])

    @property
    def innovations(self) -> dict[str, float]:
        """The last step's innovations, keyed as predict's columns (all NaN before a step)."""
        if self._aux[A_STEP] == 0.0:
            return dict.fromkeys(INNOVATION_COLUMNS, math.nan)
        values = innovations(self._is_ukf, self._nz, self._work)
        return {col: float(v) for col, v in zip(INNOVATION_COLUMNS, values, strict=True)}

    def step(
        self,
        delta: float,
        vx: float,
        ay: float,
        yaw_rate: float,
        fy_front: float = 0.0,
        fy_rear: float = 0.0,
        beta_pseudo: float = math.nan,
        beta_pseudo_std: float = math.nan,
    ) -> tuple[float, float]:
        """Feed one sample, optionally with a pseudo-measurement beta_pseudo +- beta_pseudo_std
        [rad] (NaN: none); returns (beta_hat, beta_std) [rad]. Raises on divergence."""
        ok, beta, std = causal_step(
            self._is_ukf,
            self._nz,
            self._p,
            self._theta,
            self.config.dt,
            self.x,
            self.P,
            self._aux,
            self._work,
            delta,
            vx,
            ay,
            yaw_rate,
            fy_front,
            fy_rear,
            float(beta_pseudo),
            float(beta_pseudo_std),
        )
        if not ok:
            raise FloatingPointError("filter diverged: covariance not positive definite")
        return beta, float(self.config.calibrate_std(np.float64(std)))


def save_filter(
    config: FilterConfig, path: str | Path, extras: Mapping[str, Any] | None = None
) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    blob = config.to_dict()
    if extras:
        blob["provenance"] = dict(extras)
    path.write_text(json.dumps(blob, indent=2, sort_keys=False, default=float) + "\n")


def load_filter(path: Path) -> SideslipFilter:
    """models/filters/<name>.json -> a ready-to-run filter (the registry's entry point)."""
    blob = json.loads(Path(path).read_text())
    if "not_applicable" in blob:
        raise NotApplicableError(
            f"{path}: '{blob.get('estimator')}' was not tuned: {blob['not_applicable']}"
        )
    return SideslipFilter(FilterConfig.from_dict(blob), blob.get("provenance"))
