"""What a dataset covers: the paper's Fig. 1 (log-scaled |beta| against |ay|) and headline figures."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pandas as pd

NONLINEAR_AY = 4.0  # m/s^2, the paper's threshold for the non-linear region
# "HF noise": what the pipeline's 5-Hz low-pass (params.yaml filter:) takes out of a channel,
# the figure by which a log's sensors compare with a real car's (docs/realism.md)
HF_CUTOFF_HZ = 5.0
HF_CHANNELS = {"ay": 1.0, "ax": 1.0, "yaw_rate_deg_s": float(np.degrees(1.0))}  # SI -> reported


def hf_rms(values: np.ndarray, rate_hz: float, cutoff_hz: float = HF_CUTOFF_HZ) -> float:
    """RMS of the part of a uniformly sampled signal above `cutoff_hz` (4th-order Butterworth,
    zero phase); NaN for fewer than 32 finite samples."""
    from scipy import signal

    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)]
    if values.size < 32:
        return float("nan")
    sos = signal.butter(4, cutoff_hz, "highpass", fs=rate_hz, output="sos")
    return float(np.sqrt(np.mean(signal.sosfiltfilt(sos, values - values.mean()) ** 2)))


def hf_noise(frames: Mapping[str, pd.DataFrame], manifest: pd.DataFrame) -> dict[str, dict]:
    """Per campaign (the manifest's `set`: "campaign" for the unnamed one), the median over its
    runs of each inertial channel's HF RMS: ay and ax in m/s^2, yaw rate in deg/s."""
    sets = manifest.set_index("manoeuvre_id")["set"].fillna("").to_dict()
    per_set: dict[str, list[dict[str, float]]] = {}
    for manoeuvre_id, frame in frames.items():
        rate = 1.0 / float(np.median(np.diff(frame["t"].to_numpy())))
        row = {
            name: hf_rms(frame[name.removesuffix("_deg_s")].to_numpy() * scale, rate)
            for name, scale in HF_CHANNELS.items()
        }
        per_set.setdefault(sets.get(manoeuvre_id, "") or "campaign", []).append(row)
    return {
        campaign: {
            **{name: float(np.nanmedian([r[name] for r in rows])) for name in HF_CHANNELS},
            "n_runs": len(rows),
        }
        for campaign, rows in sorted(per_set.items())
    }


def beta_ay_histogram(
    frames: Mapping[str, pd.DataFrame],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Counts of samples in bins of 1 deg of |beta| by 1 m/s^2 of |ay| (Fig. 1)."""
    beta = np.concatenate(
        [np.abs(np.degrees(f["beta"].to_numpy())) for f in frames.values() if "beta" in f]
    )
    ay = np.concatenate([np.abs(f["ay"].to_numpy()) for f in frames.values() if "beta" in f])
    beta_edges = np.arange(0.0, max(1.0, np.ceil(np.nanmax(beta, initial=0.0))) + 1.0)
    ay_edges = np.arange(0.0, max(1.0, np.ceil(np.nanmax(ay, initial=0.0))) + 1.0)
    counts, _, _ = np.histogram2d(ay, beta, bins=(ay_edges, beta_edges))
    return counts, ay_edges, beta_edges


def dataset_summary(frames: Mapping[str, pd.DataFrame], manifest: pd.DataFrame) -> dict:
    """Headline figures: size, how much is non-linear, how far the sideslip goes."""
    ay = np.concatenate([np.abs(f["ay"].to_numpy()) for f in frames.values()])
    peaks = {
        i: float(np.degrees(np.nanmax(np.abs(f["beta"].to_numpy()))))
        for i, f in frames.items()
        if "beta" in f and f["beta"].notna().any()
    }
    return {
        "n_manoeuvres": len(frames),
        "duration_h": float(sum(len(f) for f in frames.values()) / 100.0 / 3600.0),
        "share_ay_nonlinear": float(np.mean(ay >= NONLINEAR_AY)),
        "peak_abs_ay": float(np.max(ay)),
        "peak_abs_beta_deg": max(peaks.values(), default=float("nan")),
        "n_peak_beta_over_8deg": int(sum(p >= 8.0 for p in peaks.values())),
        "types": manifest["type"].value_counts().sort_index().to_dict(),
        "hf_noise": hf_noise(frames, manifest),
    }


def plot_beta_ay(frames: Mapping[str, pd.DataFrame], path: str | Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm

    counts, ay_edges, beta_edges = beta_ay_histogram(frames)
    fig, ax = plt.subplots(figsize=(6.5, 4.5), dpi=120)
    mesh = ax.pcolormesh(
        ay_edges, beta_edges, np.where(counts > 0, counts, np.nan).T, norm=LogNorm(), cmap="viridis"
    )
    fig.colorbar(mesh, ax=ax, label="samples (log scale)")
    ax.set_xlabel("|a_y| [m/s²]")
    ax.set_ylabel("|β| [deg]")
    ax.set_title("Sideslip against lateral acceleration (bins 1 deg × 1 m/s²)")
    ax.axvline(NONLINEAR_AY, color="w", ls="--", lw=1)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
