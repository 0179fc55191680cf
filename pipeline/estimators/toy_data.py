"""Small synthetic manoeuvres for tests and benchmarks when no dataset is at hand."""

from __future__ import annotations

import numpy as np
import pandas as pd

from pipeline.schema import REFERENCE


def toy_manoeuvres(
    n_manoeuvres: int, n_samples: int, seed: int = 0, tyre_forces: bool = True
) -> list[pd.DataFrame]:
    """Small synthetic manoeuvres for tests and benchmarks when no dataset is at hand.

    Smooth random steering through a steady-state single-track response; beta lags the
    steering (so the window carries information) and saturates at high lateral acceleration
    (so the non-linear region differs). Not a vehicle simulation: pipeline/sim is.
    """
    from pipeline.schema import DT, WHEEL_FORCES

    rng = np.random.default_rng(seed)
    frames = []
    t = np.arange(n_samples) * DT
    for _ in range(n_manoeuvres):
        vx = rng.uniform(12.0, 30.0) + 2.0 * np.sin(2 * np.pi * rng.uniform(0.02, 0.1) * t)
        delta = np.zeros(n_samples)
        for _ in range(3):
            delta += rng.uniform(0.005, 0.03) * np.sin(
                2 * np.pi * rng.uniform(0.1, 1.0) * t + rng.uniform(0, 2 * np.pi)
            )
        yaw_rate = vx * delta / (2.9 + 0.002 * vx**2)
        ay = vx * yaw_rate
        ax = np.gradient(vx, DT)
        # first-order lag of the steering: beta depends on the recent past, not only the present
        lagged = np.zeros(n_samples)
        alpha = DT / 0.15
        for k in range(1, n_samples):
            lagged[k] = lagged[k - 1] + alpha * (delta[k] - lagged[k - 1])
        beta = 0.3 * lagged - 0.004 * np.tanh(ay / 5.0) * np.abs(ay)
        frame = pd.DataFrame(
            {"t": t, "vx": vx, "ax": ax, "ay": ay, "yaw_rate": yaw_rate, "delta": delta}
        )
        if tyre_forces:
            for column in WHEEL_FORCES:
                axis = column[1]
                base = {"x": 200.0 * ax, "y": 450.0 * ay, "z": 4500.0 + 120.0 * ay}[axis]
                frame[column] = base + rng.normal(0.0, 20.0, n_samples)
        frame[REFERENCE] = beta + rng.normal(0.0, 1e-4, n_samples)
        frames.append(frame)
    return frames
