"""The figures of the evaluation: their data (DataFrames, also written as CSV: the DVC plots,
so that `dvc plots diff` compares them between commits) and the matplotlib figures (PNGs, for
people).

Every plot_* function returns a matplotlib Figure and writes nothing; `plot_set` gathers what
the evaluate stage shows, in the order it is written, and pipeline.reporting.write saves it.
Figures are built on matplotlib.figure.Figure, not pyplot: no global figure state, nothing to
close, any backend.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from pipeline.estimators import catalogue
from pipeline.metrics import z_value
from pipeline.reporting.paper import DATA_DRIVEN, HYBRID, IMU_ONLY, MODEL_BASED, WITH_TYRE, label
from pipeline.schema import Manoeuvre, axle_lateral_forces, has_tyre_forces

log = logging.getLogger(__name__)

# one colour per estimator, the same in every figure
COLOURS = {
    "ekf": "tab:blue",
    "ekf_tyre": "tab:cyan",
    "ukf": "tab:green",
    "ukf_tyre": "tab:olive",
    "ffnn": "tab:red",
    "ffnn_tyre": "tab:orange",
    "rnn": "tab:purple",
    "rnn_tyre": "tab:pink",
    "hybrid": "tab:brown",
    "hybrid_tyre": "tab:gray",
}
# Fig. 11 sets the hybrids' bands beside those of the estimators the tyre hybrid is built from
INTERVAL_REFERENCES = ("ukf_tyre", "ffnn_tyre")
TYRE_VARIANTS = catalogue.names(measurements=catalogue.IMU_TYRE)

# --------------------------------------------------------------------------------------------
# figure data


def pick_manoeuvre(
    manoeuvres: Sequence[Manoeuvre], type_: str, by: str = "beta", need_tyre: bool = False
) -> Manoeuvre | None:
    """The manoeuvre of a type with the largest peak |by| (the limit j_turn: largest |beta|)."""
    candidates = [
        m
        for m in manoeuvres
        if m.type == type_ and by in m.data and (not need_tyre or has_tyre_forces(m.data))
    ]
    if not candidates:
        return None
    return max(candidates, key=lambda m: float(np.nanmax(np.abs(m.data[by].to_numpy()))))


def error_histogram(
    predictions: Mapping[str, Mapping[str, pd.DataFrame]], bin_width: float = 0.25
) -> pd.DataFrame:
    """Counts of the signed error beta_hat - beta (deg) over all test samples in bins of
    ``bin_width`` with one edge at zero; one count column per estimator (Fig. 6 and 8)."""
    errors = {
        name: np.degrees(
            np.concatenate(
                [(p["beta_hat"] - p["beta"]).to_numpy(dtype=float) for p in by_id.values()]
            )
        )
        for name, by_id in predictions.items()
    }
    errors = {n: e[np.isfinite(e)] for n, e in errors.items()}
    finite = [e for e in errors.values() if e.size]
    if not finite:
        return pd.DataFrame(columns=["error_deg", "bin_lo", "bin_hi"])
    lo = math.floor(min(e.min() for e in finite) / bin_width) * bin_width
    hi = math.ceil(max(e.max() for e in finite) / bin_width + 1e-9) * bin_width
    hi = max(hi, lo + bin_width)
    edges = lo + bin_width * np.arange(int(round((hi - lo) / bin_width)) + 1)
    out = pd.DataFrame({"error_deg": (edges[:-1] + edges[1:]) / 2})
    out["bin_lo"], out["bin_hi"] = edges[:-1], edges[1:]
    for name, e in errors.items():
        out[name] = np.histogram(e, bins=edges)[0]
    return out


def time_series(
    predictions: Mapping[str, Mapping[str, pd.DataFrame]], manoeuvre_id: str
) -> pd.DataFrame:
    """beta and every estimator's beta_hat over time (deg) on one manoeuvre."""
    names = [n for n, by_id in predictions.items() if manoeuvre_id in by_id]
    if not names:
        raise KeyError(f"no predictions for manoeuvre '{manoeuvre_id}'")
    first = predictions[names[0]][manoeuvre_id]
    out = pd.DataFrame({"t": first["t"].to_numpy(), "beta": np.degrees(first["beta"].to_numpy())})
    for name in names:
        out[name] = np.degrees(predictions[name][manoeuvre_id]["beta_hat"].to_numpy())
    return out


def axle_force_series(
    manoeuvre: Manoeuvre, predictions: Mapping[str, Mapping[str, pd.DataFrame]]
) -> pd.DataFrame:
    """Fig. 4: measured front axle lateral force, each filter's estimate of it, ay, and each
    filter's adaptation flag, on one manoeuvre."""
    frame = manoeuvre.data
    fy_front, _ = axle_lateral_forces(frame)
    out = pd.DataFrame({"t": frame["t"].to_numpy(), "fy_front": fy_front, "ay": frame["ay"]})
    for name, by_id in predictions.items():
        p = by_id.get(manoeuvre.manoeuvre_id)
        if p is None:
            continue
        if "fy_front_hat" in p:
            out[f"fy_front_{name}"] = p["fy_front_hat"].to_numpy()
        # only the *_tyre filters adapt their force noise (Eq. 6); the others' flag is always 0
        if "adapt_front" in p and name in TYRE_VARIANTS:
            out[f"adapt_front_{name}"] = p["adapt_front"].to_numpy(dtype=float)
    return out


def force_mismatch(series: pd.DataFrame) -> dict[str, float]:
    """RMS of estimated minus measured front axle force (N) per filter in an axle series."""
    out = {}
    for column in series.columns:
        if column.startswith("fy_front_"):
            err = series[column].to_numpy() - series["fy_front"].to_numpy()
            out[column.removeprefix("fy_front_")] = float(np.sqrt(np.nanmean(err**2)))
    return out


def calibration_curve(
    predictions: Mapping[str, Mapping[str, pd.DataFrame]],
    levels: Sequence[float] = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 0.99),
) -> pd.DataFrame:
    """Observed coverage of the Gaussian interval beta_hat +- z(c) std against the nominal
    confidence c, pooled over the test samples, per estimator with a standard deviation (the
    diagonal is a calibrated estimator; below it, overconfident)."""
    table = {"nominal": list(levels)}
    for name, by_manoeuvre in predictions.items():
        frames = list(by_manoeuvre.values())
        error = np.concatenate([np.abs(f["beta_hat"] - f["beta"]).to_numpy() for f in frames])
        std = np.concatenate([f["beta_std"].to_numpy(dtype=float) for f in frames])
        with np.errstate(invalid="ignore"):
            ok = np.isfinite(error) & np.isfinite(std) & (std > 0)
        if not ok.any():
            continue
        table[name] = [float(np.mean(error[ok] <= z_value(c) * std[ok])) for c in levels]
    return pd.DataFrame(table)


# --------------------------------------------------------------------------------------------
# figures


def _present(names: Sequence[str], available: Sequence[str]) -> list[str]:
    return [n for n in names if n in available]


def plot_error_histograms(hist: pd.DataFrame, panels: Mapping[str, Sequence[str]]) -> Figure:
    """Side-by-side step histograms on a log count axis (Fig. 6 one panel, Fig. 8 two); a
    panel none of whose estimators ran is left out."""
    panels = {k: v for k, v in panels.items() if _present(v, list(hist.columns))}
    if not panels:
        raise ValueError("no estimator of any panel is in the histogram")
    fig = Figure(figsize=(6 * len(panels), 4))
    axes = fig.subplots(1, len(panels), squeeze=False)
    for ax, (title, names) in zip(axes[0], panels.items(), strict=True):
        for name in _present(names, list(hist.columns)):
            counts = hist[name].to_numpy(dtype=float)
            ax.stairs(
                np.where(counts > 0, counts, np.nan),
                np.append(hist["bin_lo"].to_numpy(), hist["bin_hi"].to_numpy()[-1]),
                label=label(name),
                color=COLOURS.get(name),
            )
        ax.set_yscale("log")
        ax.set_xlabel("sideslip error [deg] (0.25 deg bins)")
        ax.set_ylabel("samples")
        ax.set_title(title)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    fig.tight_layout()
    return fig


def plot_time_series(series: Mapping[str, tuple[pd.DataFrame, Sequence[str]]]) -> Figure:
    """beta against estimates over time, one panel per (title -> (series, estimators))."""
    fig = Figure(figsize=(7 * len(series), 4))
    axes = fig.subplots(1, len(series), squeeze=False)
    for ax, (title, (frame, names)) in zip(axes[0], series.items(), strict=True):
        ax.plot(frame["t"], frame["beta"], color="black", lw=2.0, label="reference")
        for name in _present(names, list(frame.columns)):
            ax.plot(frame["t"], frame[name], lw=1.2, color=COLOURS.get(name), label=label(name))
        ax.set_xlabel("t [s]")
        ax.set_ylabel("beta [deg]")
        ax.set_title(title)
        ax.grid(True, alpha=0.3)
        ax.legend()
    fig.tight_layout()
    return fig


def plot_axle_force(series: pd.DataFrame, title: str) -> Figure:
    """Fig. 4: top, measured vs estimated front axle force; bottom, ay and adaptation flags."""
    fig = Figure(figsize=(8, 6))
    top, bottom = fig.subplots(2, 1, sharex=True)
    top.plot(series["t"], series["fy_front"] / 1e3, color="black", lw=2.0, label="measured")
    for column in series.columns:
        if column.startswith("fy_front_"):
            name = column.removeprefix("fy_front_")
            top.plot(series["t"], series[column] / 1e3, color=COLOURS.get(name), label=label(name))
    top.set_ylabel("Fy front [kN]")
    top.set_title(title)
    top.legend()
    top.grid(True, alpha=0.3)
    bottom.plot(series["t"], series["ay"], color="black", label="ay")
    bottom.axhline(5.0, ls="--", color="gray", lw=1.0)
    bottom.axhline(-5.0, ls="--", color="gray", lw=1.0)
    bottom.set_ylabel("ay [m/s^2]")
    bottom.set_xlabel("t [s]")
    flags = bottom.twinx()
    for column in series.columns:
        if column.startswith("adapt_front_"):
            name = column.removeprefix("adapt_front_")
            flags.step(
                series["t"],
                series[column],
                where="post",
                color=COLOURS.get(name),
                label=f"adaptation {label(name)}",
            )
    flags.set_ylabel("adaptation flag")
    flags.set_ylim(-0.1, 1.1)
    flags.legend(loc="lower right")
    bottom.grid(True, alpha=0.3)
    fig.tight_layout()
    return fig


def plot_calibration(curve: pd.DataFrame) -> Figure:
    """Observed coverage against the nominal confidence, per estimator with a std."""
    fig = Figure(figsize=(5.5, 5))
    ax = fig.subplots()
    ax.plot([0, 1], [0, 1], color="black", lw=1, ls="--", label="calibrated")
    for name in curve.columns[1:]:
        ax.plot(
            curve["nominal"],
            curve[name],
            marker="o",
            ms=3,
            color=COLOURS.get(name),
            label=label(name),
        )
    ax.set_xlabel("nominal confidence of the Gaussian interval")
    ax.set_ylabel("observed coverage on the test set")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def plot_intervals(
    predictions: Mapping[str, Mapping[str, pd.DataFrame]],
    manoeuvre_id: str,
    names: Sequence[str],
    title: str,
    z: float = 1.96,
) -> Figure:
    """beta against each estimator's estimate and its 95 % band, one panel per estimator."""
    names = [n for n in names if n in predictions and manoeuvre_id in predictions[n]]
    fig = Figure(figsize=(5.5 * len(names), 4))
    axes = fig.subplots(1, len(names), squeeze=False)
    for ax, name in zip(axes[0], names, strict=True):
        frame = predictions[name][manoeuvre_id]
        t, hat = frame["t"], np.degrees(frame["beta_hat"])
        band = np.degrees(z * frame["beta_std"].to_numpy(dtype=float))
        ax.plot(t, np.degrees(frame["beta"]), color="black", lw=2.0, label="reference")
        ax.plot(t, hat, color=COLOURS.get(name), lw=1.2, label=label(name))
        if np.isfinite(band).any():
            ax.fill_between(
                t,
                hat - band,
                hat + band,
                color=COLOURS.get(name),
                alpha=0.25,
                label="95 % interval",
            )
        ax.set_xlabel("t [s]")
        ax.set_ylabel("beta [deg]")
        ax.set_title(f"{title}: {label(name)}")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


# --------------------------------------------------------------------------------------------
# what the evaluate stage shows

# file names of the figure data under reports/plots/evaluate/, shared with dvc.yaml's plots
PLOT_FILES = {
    "calibration": "calibration.csv",
    "error_hist": "error_hist.csv",
    "jturn": "jturn_limit.csv",
    "slalom": "slalom.csv",
    "track_lap": "track_lap.csv",
    "skidpad": "skidpad_front_force.csv",
}


@dataclass
class PlotSet:
    """The evaluation's figure data and figures, file name -> DataFrame (written as CSV) or
    Figure (written as PNG) in the order they are written, with which manoeuvre each figure
    shows and why a figure is missing, where one is."""

    outputs: dict[str, pd.DataFrame | Figure] = field(default_factory=dict)
    manoeuvres: dict[str, str] = field(default_factory=dict)
    missing: dict[str, str] = field(default_factory=dict)
    front_force_rms_n: dict[str, float] | None = None  # Fig. 4: per filter, when drawn

    def summary(self, files: Sequence[str]) -> dict[str, object]:
        """The `plots` entry of kpi_details.json, given the paths the outputs were written to."""
        out: dict[str, object] = {
            "files": list(files),
            "manoeuvres": self.manoeuvres,
            "missing": self.missing,
        }
        if self.front_force_rms_n is not None:
            out["front_force_rms_n"] = self.front_force_rms_n
        return out

    def observations(self) -> list[str]:
        """Lines for findings.md's 'Other observations' (Fig. 4's force mismatch)."""
        if self.front_force_rms_n is None:
            return []
        rms = ", ".join(f"{label(k)} {v:.0f} N" for k, v in self.front_force_rms_n.items())
        return [
            f"Fig. 4 skidpad {self.manoeuvres['skidpad']}: RMS front axle force mismatch "
            f"(estimated - measured) {rms}; the paper: EKF Tyre below EKF."
        ]


def plot_set(
    predictions: Mapping[str, Mapping[str, pd.DataFrame]],
    manoeuvres: Sequence[Manoeuvre],
    bin_width: float = 0.25,
) -> PlotSet:
    """Every figure of the evaluation and its data: the error histograms (Figs. 6, 8), beta
    over time on the limit J-turn, a slalom and the track lap (Figs. 5, 7, 9, 10), the front
    axle force on a skidpad (Fig. 4), the calibration curve and the hybrids' bands (Fig. 11)."""
    plots = PlotSet()
    out = plots.outputs
    have = list(predictions)

    hist = error_histogram(predictions, bin_width)
    out[PLOT_FILES["error_hist"]] = hist
    if set(DATA_DRIVEN) & set(have):
        out["fig6.png"] = plot_error_histograms(hist, {"data-driven": DATA_DRIVEN})
    out["fig8.png"] = plot_error_histograms(
        hist, {"IMU only": IMU_ONLY, "with tyre forces": WITH_TYRE}
    )

    chosen = {
        "jturn": pick_manoeuvre(manoeuvres, "j_turn", "beta"),
        "slalom": pick_manoeuvre(manoeuvres, "slalom", "beta"),
        "track_lap": pick_manoeuvre(manoeuvres, "track_lap", "beta"),
        "skidpad": pick_manoeuvre(manoeuvres, "skidpad", "ay", need_tyre=True),
    }
    series: dict[str, pd.DataFrame] = {}
    for key, m in chosen.items():
        if m is None:
            plots.missing[key] = "no such manoeuvre in the test set"
            log.info("figure for %s skipped: no such manoeuvre in the test set", key)
            continue
        plots.manoeuvres[key] = m.manoeuvre_id
        if key == "skidpad":
            series[key] = axle_force_series(m, predictions)
        else:
            series[key] = time_series(predictions, m.manoeuvre_id)
        out[PLOT_FILES[key]] = series[key]

    if "jturn" in series:
        jt = series["jturn"]
        title = f"limit J-turn {chosen['jturn'].manoeuvre_id}"
        for fig, names, group in (
            ("fig5", MODEL_BASED, "model-based"),
            ("fig7", DATA_DRIVEN, "data-driven"),
            ("fig9", WITH_TYRE, "with tyre forces"),
        ):
            if _present(names, have):
                out[f"{fig}.png"] = plot_time_series({f"{title}: {group}": (jt, names)})
    # Fig. 10 shows the tyre-force estimators; without them, the IMU ones are shown instead
    fig10_names = WITH_TYRE if _present(WITH_TYRE, have) else IMU_ONLY
    panels = {
        f"{key.replace('_', ' ')} {chosen[key].manoeuvre_id}": (series[key], fig10_names)
        for key in ("track_lap", "slalom")
        if key in series
    }
    if panels and _present(fig10_names, have):
        out["fig10.png"] = plot_time_series(panels)
    if "skidpad" in series and any(c.startswith("fy_front_") for c in series["skidpad"]):
        sp = chosen["skidpad"].manoeuvre_id
        out["fig4.png"] = plot_axle_force(series["skidpad"], f"skidpad {sp}")
        plots.front_force_rms_n = force_mismatch(series["skidpad"])
    elif "skidpad" in series:
        plots.missing["fig4"] = "no filter reported fy_front_hat"

    curve = calibration_curve(predictions)
    out[PLOT_FILES["calibration"]] = curve
    if len(curve.columns) > 1:
        out["calibration.png"] = plot_calibration(curve)
    # the hybrids and the estimators they build on with their 95 % bands, on the limit J-turn
    if "jturn" in series and _present(HYBRID, have):
        shown = [*_present(HYBRID, have), *_present(INTERVAL_REFERENCES, have)]
        jturn_id = chosen["jturn"].manoeuvre_id
        out["fig11_intervals.png"] = plot_intervals(
            predictions, jturn_id, shown, f"limit J-turn {jturn_id}"
        )
    return plots
