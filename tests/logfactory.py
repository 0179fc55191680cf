"""Builders of small vendor-style logs in every supported format, for the ingest tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import yaml

from pipeline.schema import WHEEL_FORCES

STEERING_RATIO = 15.0

# canonical column -> (vendor channel, vendor unit, factor raw = SI * factor, sign)
VENDOR = {
    "vx": ("VehSpd", "km/h", 3.6, 1.0),
    "ax": ("IMU_AccX", "g", 1 / 9.80665, 1.0),
    "ay": ("IMU_AccY", "g", 1 / 9.80665, 1.0),
    "yaw_rate": ("IMU_YawRate", "deg/s", 180 / np.pi, -1.0),  # vendor: clockwise positive
    "delta": ("SteerWhlAng", "deg", 180 / np.pi * STEERING_RATIO, 1.0),
    "beta": ("Corrsys_Beta", "deg", 180 / np.pi, 1.0),
    **{c: (f"WFT_{c[3:].upper()}_F{c[1]}", "kN", 1e-3, 1.0) for c in WHEEL_FORCES},
}


def canonical_manoeuvre(n: int = 800, seed: int = 0, tyre: bool = True) -> pd.DataFrame:
    """Smooth, plausible signals at 100 Hz in SI (a sine-steer manoeuvre at 20 m/s)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 100.0
    phase = rng.uniform(0, np.pi)
    delta = 0.03 * np.sin(2 * np.pi * 0.5 * t + phase)
    frame = {
        "t": t,
        "vx": 20.0 + 0.5 * np.sin(0.3 * t),
        "ax": 0.3 * np.cos(0.3 * t),
        "ay": 6.0 * np.sin(2 * np.pi * 0.5 * t + phase - 0.2),
        "yaw_rate": 0.3 * np.sin(2 * np.pi * 0.5 * t + phase - 0.1),
        "delta": delta,
        "beta": 0.02 * np.sin(2 * np.pi * 0.5 * t + phase - 0.3),
    }
    if tyre:
        for i, c in enumerate(WHEEL_FORCES):
            base = 4500.0 if c.startswith("fz") else 1500.0
            frame[c] = base * (1 + 0.3 * np.sin(2 * np.pi * 0.5 * t + phase + 0.1 * i))
    return pd.DataFrame(frame)


def to_vendor(frame: pd.DataFrame, time_name: str = "Time") -> pd.DataFrame:
    out = {time_name: frame["t"].to_numpy()}
    for column, (name, _, factor, sign) in VENDOR.items():
        if column in frame:
            out[name] = sign * factor * frame[column].to_numpy()
    return pd.DataFrame(out)


def channel_map_dict(time_name: str = "Time", tyre: bool = True) -> dict:
    channels = {}
    for column, (name, unit, _, sign) in VENDOR.items():
        if column in WHEEL_FORCES and not tyre:
            continue
        entry = {"channel": name, "unit": unit}
        if sign < 0:
            entry["sign"] = -1
        if column == "delta":
            entry["scale"] = 1 / STEERING_RATIO
        channels[column] = entry
    return {"time": {"channel": time_name, "unit": "s"}, "channels": channels}


def write_channel_map(path: Path, **kwargs) -> Path:
    path.write_text(yaml.safe_dump(channel_map_dict(**kwargs), sort_keys=False))
    return path


def write_log(frame: pd.DataFrame, path: Path, fmt: str) -> Path:
    """Write a canonical frame as a vendor log of the given format (parquet, csv, mat5, mat73, mf4)."""
    vendor = to_vendor(frame)
    if fmt == "parquet":
        vendor.to_parquet(path, index=False)
    elif fmt == "csv":
        vendor.to_csv(path, index=False, float_format="%.17g")
    elif fmt == "mat5":
        from scipy.io import savemat

        savemat(path, {"data": {k: vendor[k].to_numpy() for k in vendor.columns}})
    elif fmt == "mat73":
        import h5py

        with h5py.File(path, "w") as handle:
            group = handle.create_group("data")
            for k in vendor.columns:
                group.create_dataset(k, data=vendor[k].to_numpy()[None, :])
    elif fmt == "mf4":
        write_mdf4(vendor, path)
    else:
        raise ValueError(fmt)
    return path


def write_mdf4(
    vendor: pd.DataFrame,
    path: Path,
    wft_rate_hz: float | None = None,
    jitter_s: float = 0.0,
    seed: int = 0,
    wft_hole_s: tuple[float, float] | None = None,
) -> Path:
    """MDF4 with units in the channel metadata; optionally the WFT group at another rate, and
    with no WFT sample between the times of `wft_hole_s` (a transducer dropout)."""
    from asammdf import MDF, Signal

    units = {name: unit for name, unit, _, _ in VENDOR.values()}
    rng = np.random.default_rng(seed)
    t = vendor["Time"].to_numpy()
    mdf = MDF(version="4.10")
    imu, wft = [], []
    t_imu = t + rng.uniform(-jitter_s, jitter_s, t.size) if jitter_s else t
    t_imu = np.sort(t_imu)
    for name in vendor.columns:
        if name == "Time":
            continue
        if name.startswith("WFT") and wft_rate_hz:
            t_wft = np.arange(t[0], t[-1], 1.0 / wft_rate_hz)
            if wft_hole_s:
                t_wft = t_wft[(t_wft <= wft_hole_s[0]) | (t_wft >= wft_hole_s[1])]
            wft.append(
                Signal(
                    np.interp(t_wft, t, vendor[name].to_numpy()), t_wft, name=name, unit=units[name]
                )
            )
        else:
            values = (
                np.interp(t_imu, t, vendor[name].to_numpy())
                if jitter_s
                else vendor[name].to_numpy()
            )
            (wft if name.startswith("WFT") else imu).append(
                Signal(values, t_imu, name=name, unit=units[name])
            )
    mdf.append(imu, comment="IMU and vehicle bus")
    if wft:
        mdf.append(wft, comment="wheel force transducers")
    mdf.save(path, overwrite=True)
    mdf.close()
    return path


def write_catalogue(log_dir: Path, rows: list[tuple[str, str, str, str]]) -> Path:
    path = log_dir / "catalogue.csv"
    pd.DataFrame(rows, columns=["file", "manoeuvre_id", "type", "esc"]).to_csv(path, index=False)
    return path
