"""Evidence beyond the reference's KPIs: scoring against the simulator's noise-free truth, and
the hybrids' smoothing control.

Truth. The optical reference beta of the built-in campaign carries white noise and a per-run
bias (pipeline/sim/sensors.py: 0.1 deg and 0.05 deg, about 0.11 deg rms together), a floor
under every KPI against it. Where the canonical frames carry the simulator's noise-free beta
(schema.TRUTH), ``truth_kpis`` scores every estimator's estimate, and the reference itself,
against it: how much of each KPI is the reference's noise. Nothing but evaluate reads it.

Smoothing control. The network-informed UKF fuses a network's beta as a pseudo-measurement; a
filter that follows a noisy input only partly is also a low-pass of it, so a hybrid better than
its network may be no more than a smoothed network. The control is that network's beta through
a causal first-order low-pass of the fused filter's bandwidth, measured: the -3 dB frequency of
the fused UKF's own response to a small step in its network input (``step_response``). The
scalar Kalman filter of a random walk observed by the network with the fused UKF's tuned noises
(``fusion_lowpass``) is reported beside it; it leaves out the vehicle model's measurements and
so misjudges the bandwidth (0.84 Hz against a measured 2.27 Hz for the default run's Hybrid),
and stands in only where the fused filter does not follow its network at all. A hybrid that
beats the control adds more than smoothing; one that does not, does not.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pipeline import kpi
from pipeline.contrasts import Contrast
from pipeline.estimators import catalogue
from pipeline.metrics import KPIS, PER_MANOEUVRE_COLUMNS, manoeuvre_kpis
from pipeline.reporting import claims
from pipeline.schema import DT, REFERENCE, TRUTH, Manoeuvre, without_truth

# the row of the truth table that scores the optical reference itself against the truth
REFERENCE_ROW = "optical reference"
FUSED_CANDIDATE = "network_informed_ukf"
VX_FLOOR = 1.0  # m/s: q = (sigma_vy / vx)^2 must stay finite when the car stands


def split_truth(
    manoeuvres: Sequence[Manoeuvre],
) -> tuple[list[Manoeuvre], dict[str, np.ndarray] | None]:
    """The manoeuvres without the truth column, and the truth per manoeuvre id (rad); None
    when not every manoeuvre has one (a user's own logs: no truth table at all, rather than a
    table over a subset that would not be paired with the reference's)."""
    stripped = [Manoeuvre(m.manoeuvre_id, m.type, m.esc, without_truth(m.data)) for m in manoeuvres]
    if not manoeuvres or not all(TRUTH in m.data.columns for m in manoeuvres):
        return stripped, None
    truth = {m.manoeuvre_id: m.data[TRUTH].to_numpy(dtype=float) for m in manoeuvres}
    return stripped, truth


def truth_rows(
    predictions: Mapping[str, Mapping[str, pd.DataFrame]],
    truth: Mapping[str, np.ndarray],
    ay_threshold: float,
) -> pd.DataFrame:
    """The per-manoeuvre KPI table (pipeline.metrics.PER_MANOEUVRE_COLUMNS) against the truth:
    one row per (estimator, manoeuvre), plus REFERENCE_ROW, the optical reference scored as an
    estimate."""
    rows: list[dict[str, object]] = []
    first = next(iter(predictions.values()), {})
    for mid, prediction in first.items():
        values = manoeuvre_kpis(
            truth[mid], prediction[REFERENCE].to_numpy(), prediction["ay"].to_numpy(), ay_threshold
        )
        rows.append({"estimator": REFERENCE_ROW, "manoeuvre_id": mid, **values})
    for name, by_manoeuvre in predictions.items():
        for mid, prediction in by_manoeuvre.items():
            values = manoeuvre_kpis(
                truth[mid],
                prediction["beta_hat"].to_numpy(),
                prediction["ay"].to_numpy(),
                ay_threshold,
            )
            rows.append({"estimator": name, "manoeuvre_id": mid, **values})
    return pd.DataFrame(rows, columns=["estimator", "manoeuvre_id", *PER_MANOEUVRE_COLUMNS])


@dataclass
class TruthResult:
    """The KPIs against the simulator's noise-free beta, beside those against the reference."""

    summary: kpi.KpiSummary  # REFERENCE_ROW and every estimator, against the truth
    reference: Mapping[str, Mapping[str, float]]  # metrics.json's numbers, against the reference

    def noise_share(self) -> dict[str, dict[str, float]]:
        """Per estimator and KPI: (against the reference - against the truth) / against the
        reference, in %: the part of the reported KPI that is the reference's error."""
        out: dict[str, dict[str, float]] = {}
        for name in self.summary.estimators:
            if name not in self.reference:
                continue
            out[name] = {}
            for k in KPIS:
                ref = self.reference[name][k]
                true = self.summary.aggregates[name]["mean"][k].value
                ok = math.isfinite(ref) and math.isfinite(true) and ref > 0
                out[name][k] = 100.0 * (ref - true) / ref if ok else math.nan
        return out

    def as_dict(self) -> dict[str, Any]:
        """kpi_details.json's `truth` section."""
        return {
            "available": True,
            "against": "the simulator's noise-free beta (schema.TRUTH)",
            "reference_row": REFERENCE_ROW,
            "manoeuvres": list(self.summary.manoeuvres),
            "estimators": {
                name: {k: iv.as_dict() for k, iv in by_agg["mean"].items()}
                for name, by_agg in self.summary.aggregates.items()
            },
            "against_reference": {n: dict(v) for n, v in self.reference.items()},
            "reference_noise_pct": self.noise_share(),
        }


def truth_kpis(
    predictions: Mapping[str, Mapping[str, pd.DataFrame]],
    truth: Mapping[str, np.ndarray] | None,
    reference_metrics: Mapping[str, Mapping[str, float]],
    ay_threshold: float,
    n_resamples: int,
    confidence: float,
    seed: int,
) -> TruthResult | None:
    """Every estimator's four KPIs against the truth (mean over manoeuvres, with the same
    seeded bootstrap as the reference's), or None without a truth."""
    if truth is None or not predictions:
        return None
    table = truth_rows(predictions, truth, ay_threshold)
    summary = kpi.summarise(
        table, [], [], n_resamples=n_resamples, confidence=confidence, seed=seed
    )
    return TruthResult(summary, reference_metrics)


def absent_truth() -> dict[str, Any]:
    """kpi_details.json's `truth` section where the data has no truth (a user's own logs)."""
    return {
        "available": False,
        "why": "the data carries no noise-free beta (only the simulator writes one; a user's "
        "own logs have none): every KPI is against the reference alone",
    }


# --- the hybrids' smoothing control ---------------------------------------------------------


def fusion_lowpass(z: np.ndarray, q: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The scalar Kalman filter of a random walk x_k = x_(k-1) + w (var q_k) measured as
    z_k = x_k + v (var r_k): a causal first-order low-pass y_k = y_(k-1) + K_k (z_k - y_(k-1))
    whose gain K_k the noises set (steady state, constant q and r: K = P/(P + r) with
    P = (q + sqrt(q^2 + 4 q r)) / 2, pole 1 - K). Returns y and K. A NaN measurement is
    skipped (the prediction holds); the filter starts on the first finite one."""
    z, q, r = (np.asarray(a, dtype=float) for a in (z, q, r))
    y = np.full(z.shape, np.nan)
    gain = np.full(z.shape, np.nan)
    x, p = math.nan, math.nan
    for k in range(z.size):
        if math.isnan(x):
            if math.isfinite(z[k]) and math.isfinite(r[k]):
                x, p = float(z[k]), float(r[k])
                y[k], gain[k] = x, 1.0
            continue
        p += q[k]
        if math.isfinite(z[k]) and math.isfinite(r[k]):
            g = p / (p + r[k])
            x += g * (z[k] - x)
            p *= 1.0 - g
            gain[k] = g
        y[k] = x
    return y, gain


def cutoff_hz(gain: float, dt: float = DT) -> float:
    """The -3 dB frequency of the first-order low-pass with gain K at step dt (pole 1 - K):
    f = -ln(1 - K) / (2 pi dt), the continuous equivalent (exact for a small K)."""
    if not 0.0 < gain < 1.0:
        return math.nan
    return -math.log(1.0 - gain) / (2.0 * math.pi * dt)


def gain_for_cutoff(cutoff: float, dt: float = DT) -> float:
    """The gain K of the first-order low-pass with its -3 dB at `cutoff` Hz (cutoff_hz's
    inverse): K = 1 - exp(-2 pi f dt)."""
    return 1.0 - math.exp(-2.0 * math.pi * cutoff * dt)


def first_order(z: np.ndarray, gain: float) -> np.ndarray:
    """The causal first-order low-pass y_k = y_(k-1) + K (z_k - y_(k-1)), started on the first
    finite sample; a NaN sample holds the output. Without a finite gain, z unsmoothed."""
    z = np.asarray(z, dtype=float)
    if not math.isfinite(gain):
        return z.copy()
    y = np.full(z.shape, np.nan)
    x = math.nan
    for k in range(z.size):
        if math.isfinite(z[k]):
            x = float(z[k]) if math.isnan(x) else x + gain * (z[k] - x)
        y[k] = x
    return y


def fusion_noises(
    sigma_vy: float, pseudo_beta_scale: float, vx: np.ndarray, network_std: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """q and r of the scalar random walk that stands for the fused UKF: its tuned process
    noise on vy per step as noise on beta = vy / vx, and its pseudo-measurement noise, the
    network's std times the tuned scale (pipeline.estimators.filters). The vehicle model's
    own measurements (ay, yaw rate) are left out: the control smooths the network alone."""
    vx = np.maximum(np.abs(np.asarray(vx, dtype=float)), VX_FLOOR)
    q = (sigma_vy / vx) ** 2
    r = (pseudo_beta_scale * np.asarray(network_std, dtype=float)) ** 2
    return q, r


STEP_DEG = 0.01  # the step in the network's beta whose response measures the fused filter


def step_response(
    base: np.ndarray, stepped: np.ndarray, start: int, step: float
) -> tuple[float, float]:
    """(DC gain, -3 dB frequency in Hz) of a filter's response to a step of `step` in one input
    from sample `start`, given its outputs without (`base`) and with (`stepped`) the step: the
    gain is the median response over the last quarter, the frequency that of the first-order
    low-pass that reaches 63.2 % of it as late, 1 / (2 pi tau). NaN where it never responds."""
    response = (np.asarray(stepped, dtype=float) - np.asarray(base, dtype=float)) / step
    after = response[start:]
    tail = after[int(0.75 * after.size) :] if after.size >= 4 else after
    gain = float(np.median(tail)) if tail.size else math.nan
    if not (math.isfinite(gain) and gain > 1e-3):
        return gain, math.nan
    reached = np.flatnonzero(after >= (1.0 - math.exp(-1.0)) * gain)
    if not reached.size:
        return gain, math.nan
    return gain, 1.0 / (2.0 * math.pi * (int(reached[0]) + 1) * DT)


@dataclass
class ControlResult:
    """Per hybrid: its fused candidate and the smoothing control, against the reference."""

    summary: kpi.KpiSummary | None  # the hybrids, their fused candidates and controls
    settings: dict[str, dict[str, Any]] = field(default_factory=dict)  # per hybrid
    skipped: dict[str, str] = field(default_factory=dict)  # hybrid -> why no control
    verdicts: list[dict[str, object]] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        """kpi_details.json's `hybrid_controls` section."""
        out: dict[str, Any] = {"controls": self.settings, "skipped": self.skipped}
        if self.summary is not None:
            out["estimators"] = {
                name: {k: iv.as_dict() for k, iv in by_agg["mean"].items()}
                for name, by_agg in self.summary.aggregates.items()
            }
            out["contrasts"] = dict(self.summary.contrasts)
            out["verdicts"] = self.verdicts
        return out


def control_name(network: str) -> str:
    """The control's name in the tables and kpi_details.json: its network plus the low-pass
    (one per hybrid: each hybrid fuses a network of its own measurement set)."""
    return f"{catalogue.label(network)} + low-pass"


def fused_name(hybrid: str) -> str:
    """The hybrid's network-informed UKF candidate, whichever candidate it ships."""
    return f"{catalogue.label(hybrid)} network-informed UKF"


def control_contrast(hybrid: str) -> str:
    return f"{hybrid} vs smoothing control"


def fused_contrast(hybrid: str) -> str:
    return f"{hybrid} network-informed UKF vs smoothing control"


def fused_candidates(hybrids: Sequence[str], models_dir: str | Path) -> dict[str, Any | None]:
    """Each trained hybrid's network-informed UKF candidate (whichever candidate it ships:
    stages/hybrid.py builds both), or None where its folder has none."""
    from pipeline.estimators.hybrids import HYBRID_FILE, load_hybrid

    out: dict[str, Any | None] = {}
    for name in hybrids:
        folder = catalogue.entry(name).model_path(models_dir)
        spec = folder / HYBRID_FILE
        has = spec.is_file() and FUSED_CANDIDATE in json.loads(spec.read_text())["candidates"]
        out[name] = load_hybrid(folder, FUSED_CANDIDATE) if has else None
    return out


def control_claims(hybrids: Sequence[tuple[str, bool]]) -> list[claims.Claim]:
    """Per (hybrid, whether its network-informed UKF is a separate candidate): the shipped
    hybrid, and that candidate, beat the smoothing control."""
    out = []
    for h, separate in hybrids:
        label = catalogue.label(h)
        out.append(
            claims.Claim(
                f"{label} adds more than smoothing its network",
                control_contrast(h),
                KPIS,
                "better",
            )
        )
        if separate:
            out.append(
                claims.Claim(
                    f"{label}'s network-informed UKF adds more than smoothing its network",
                    fused_contrast(h),
                    KPIS,
                    "better",
                )
            )
    return out


def _row(
    name: str,
    manoeuvre_id: str,
    prediction: pd.DataFrame,
    beta_hat: np.ndarray,
    ay_threshold: float,
) -> dict[str, object]:
    """One per-manoeuvre KPI row of `beta_hat` against the reference of `prediction`."""
    values = manoeuvre_kpis(
        prediction[REFERENCE].to_numpy(), beta_hat, prediction["ay"].to_numpy(), ay_threshold
    )
    return {"estimator": name, "manoeuvre_id": manoeuvre_id, **values}


def hybrid_controls(
    candidates: Mapping[str, Any | None],
    per_manoeuvre: pd.DataFrame,
    predictions: Mapping[str, Mapping[str, pd.DataFrame]],
    manoeuvres: Sequence[Manoeuvre],
    *,
    ay_threshold: float,
    n_resamples: int,
    confidence: float,
    seed: int,
    min_manoeuvres: int,
    margin_pct: float,
    shipped: Mapping[str, str] | None = None,
) -> ControlResult:
    """Each evaluated hybrid (the keys of `candidates`, each with its network-informed UKF
    candidate, fused_candidates) beside that candidate (the fused filter) and the smoothing
    control of its network, all against the reference, with the paired bootstrap differences
    hybrid - control and fused - control and their verdicts. `per_manoeuvre` and
    `predictions` are evaluate's scoring of the catalogue's estimators on `manoeuvres`.

    The network's predictions are the ones evaluate already made for that network (the
    candidate's network is the searched network of that name, models/networks/<name>);
    the fused UKF reruns on them, which costs a filter pass per manoeuvre, no network pass."""
    shipped = shipped or {}
    result = ControlResult(None)
    rows: list[dict[str, object]] = []
    contrasts: list[Contrast] = []
    done: list[tuple[str, bool]] = []
    for name, candidate in candidates.items():
        if candidate is None:
            result.skipped[name] = "no network-informed UKF candidate in its model folder"
            continue
        network = candidate.network.name
        if network not in predictions:
            result.skipped[name] = f"its network '{network}' was not evaluated"
            continue
        config = candidate.ukf.config
        # a hybrid that ships its network-informed UKF is that filter: no second column
        separate = shipped.get(name) != FUSED_CANDIDATE
        gains: list[np.ndarray] = []
        measured: list[tuple[float, float]] = []
        runs = []  # per manoeuvre: the network's beta and std, the fused filter's beta
        for m in manoeuvres:
            net = predictions[network][m.manoeuvre_id]
            z = net["beta_hat"].to_numpy(dtype=float)
            std = net["beta_std"].to_numpy(dtype=float)
            q, r = fusion_noises(config.sigma_vy, config.pseudo_beta_scale, m.data["vx"], std)
            gains.append(fusion_lowpass(z, q, r)[1][1:])
            fused = candidate.ukf.predict(m.data, beta_pseudo=z, beta_pseudo_std=std)
            fused_beta = fused["beta_hat"].to_numpy()
            # the fused filter's own response to a small step in its network input, from a
            # quarter into the manoeuvre (past the start-up): the bandwidth the control gets
            start, eps = len(z) // 4, math.radians(STEP_DEG)
            shifted = z + np.where(np.arange(len(z)) >= start, eps, 0.0)
            stepped = candidate.ukf.predict(m.data, beta_pseudo=shifted, beta_pseudo_std=std)
            measured.append(step_response(fused_beta, stepped["beta_hat"].to_numpy(), start, eps))
            runs.append((m.manoeuvre_id, net, z, fused_beta))
        all_gains = np.concatenate(gains) if gains else np.array([])
        all_gains = all_gains[np.isfinite(all_gains)]
        scalar_gain = float(np.median(all_gains)) if all_gains.size else math.nan
        response = _measured(measured)
        # the control smooths the network as much as the fused filter does: the first-order
        # low-pass at the fused filter's measured -3 dB; the scalar random walk's gain (which
        # leaves out the vehicle model's own measurements, so it misjudges the bandwidth)
        # only where the fused filter does not follow its network at all
        if math.isfinite(response["cutoff_hz"]):
            gain = gain_for_cutoff(response["cutoff_hz"])
            bandwidth_from = "the fused UKF's measured step response (its -3 dB frequency)"
        else:
            gain = scalar_gain
            bandwidth_from = (
                "the scalar random walk's steady-state gain (the fused UKF does not follow a "
                "step in its network input)"
            )
        for mid, net, z, fused_beta in runs:
            rows.append(_row(control_name(network), mid, net, first_order(z, gain), ay_threshold))
            if separate:
                rows.append(_row(fused_name(name), mid, net, fused_beta, ay_threshold))
        own = per_manoeuvre.loc[per_manoeuvre["estimator"] == name]
        rows += own[["estimator", "manoeuvre_id", *PER_MANOEUVRE_COLUMNS]].to_dict("records")
        result.settings[name] = {
            "network": network,
            "control": control_name(network),
            "fused": fused_name(name) if separate else None,
            "shipped_candidate": shipped.get(name),
            "sigma_vy": config.sigma_vy,
            "pseudo_beta_scale": config.pseudo_beta_scale,
            "median_gain": gain,
            "median_cutoff_hz": cutoff_hz(gain),
            "scalar_random_walk": {
                "median_gain": scalar_gain,
                "median_cutoff_hz": cutoff_hz(scalar_gain),
                "gain_p10_p90": [float(v) for v in np.percentile(all_gains, [10, 90])]
                if all_gains.size
                else [math.nan, math.nan],
                "how": "steady-state Kalman gain of the scalar random walk with the fused "
                "UKF's tuned noises: q = (sigma_vy / vx)^2 per step, r = (pseudo_beta_scale "
                "* network std)^2 per sample (pipeline.evidence.fusion_lowpass)",
            },
            "measured": response,
            "bandwidth_from": bandwidth_from,
        }
        control = (control_name(network),)
        contrasts.append(Contrast(control_contrast(name), (name,), control))
        if separate:
            contrasts.append(Contrast(fused_contrast(name), (fused_name(name),), control))
        done.append((name, separate))
    if not rows:
        return result
    table = pd.DataFrame(rows, columns=["estimator", "manoeuvre_id", *PER_MANOEUVRE_COLUMNS])
    result.summary = kpi.summarise(
        table, contrasts, [], n_resamples=n_resamples, confidence=confidence, seed=seed
    )
    result.verdicts = claims.check_claims(
        result.summary,
        claims=control_claims(done),
        min_manoeuvres=min_manoeuvres,
        margin_pct=margin_pct,
        leans=claims.CONTROL_LEANS,
    )
    return result


def _measured(responses: Sequence[tuple[float, float]]) -> dict[str, Any]:
    """The median DC gain and -3 dB frequency of the fused filter's step responses."""
    gains = np.array([g for g, _ in responses], dtype=float)
    freqs = np.array([f for _, f in responses], dtype=float)
    ok = np.isfinite(freqs)
    return {
        "step_deg": STEP_DEG,
        "dc_gain": float(np.nanmedian(gains)) if np.isfinite(gains).any() else math.nan,
        "cutoff_hz": float(np.median(freqs[ok])) if ok.any() else math.nan,
        "n_manoeuvres": int(ok.sum()),
        "how": "the fused UKF rerun with its network beta stepped by step_deg from a quarter "
        "into each manoeuvre: gain = median response over the last quarter, cut-off = "
        "1 / (2 pi tau) with tau the time to 63.2 % of it (pipeline.evidence.step_response)",
    }
