"""Benchmark of the simulate stage: the full default catalogue, MDF4 writing included.

Figures:
- simulate_s: wall time of the whole 216-manoeuvre catalogue (params.yaml defaults), target
  <= 60 s on the 2-core machine;
- simulate_realtime_factor: simulated seconds per wall second for that run;
- simulate_integration_serial_s: the integration alone (no sensors, no files) of the same
  catalogue on one core, and simulate_io_share = 1 - integration / (2 cores x wall): how much
  of the stage is sensor sampling and MDF4/Parquet writing rather than physics.
Each repeat (default 3) runs both; the timings are the medians with their min and max.
"""

from __future__ import annotations

import json
import tempfile
import time

import yaml

from bench.measure import REPEATS, Figure, plain, repeat
from pipeline.sim import build_catalogue, generate_dataset
from pipeline.sim.catalogue import simulate_manoeuvre, warm_up


def _specs() -> list:
    with open("params.yaml") as handle:
        params = yaml.safe_load(handle)
    sim = params["simulate"]
    return build_catalogue(
        sim["n_manoeuvres"], sim["type_mix"], sim["esc_on_fraction"],
        sim["mu_mean"], sim["mu_spread"], params["seed"],
    )  # fmt: skip


def run(repeats: int = REPEATS) -> dict[str, Figure | float]:
    specs = _specs()
    warm_up()
    simulated: list[float] = []

    def once() -> dict[str, float]:
        with tempfile.TemporaryDirectory() as out:
            start = time.perf_counter()
            summary = generate_dataset(specs, out, n_workers=2, progress=False)
            wall = time.perf_counter() - start
        start = time.perf_counter()
        for spec in specs:
            simulate_manoeuvre(spec)
        serial = time.perf_counter() - start
        simulated.append(float(summary["duration_s"].sum()))
        # the share from this repeat's own two timings, so it is per repeat like a ratio
        return {"wall": wall, "serial": serial, "io_share": 1.0 - serial / (2.0 * wall)}

    out = repeat(once, repeats)
    driving = simulated[0]  # the same catalogue every repeat
    return {
        "simulate_s": out["wall"],
        "simulate_realtime_factor": out["wall"].map(lambda s: driving / s),
        "simulate_integration_serial_s": out["serial"],
        "simulate_io_share": out["io_share"],
        "simulated_duration_s": driving,
    }


if __name__ == "__main__":
    print(json.dumps(plain(run()), indent=2))
