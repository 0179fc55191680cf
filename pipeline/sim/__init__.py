"""The synthetic proving ground: a double-track vehicle with Magic Formula tyres, drivers for
the paper's manoeuvre types, ESC, sensor models and vendor-style MDF4 logs.

Entry points: `build_catalogue`, `generate_dataset`, `simulate_manoeuvre`, `channel_map`.
"""

from pipeline.sim.catalogue import (
    ManoeuvreSpec,
    SimulateSettings,
    build_catalogue,
    dataset_metrics,
    generate_dataset,
    generate_one,
    simulate_manoeuvre,
    truth_frame,
    type_counts,
)
from pipeline.sim.vehicle import VehicleParams, understeer_gradient
from pipeline.sim.vendor import channel_map, channel_map_yaml, write_mdf4

__all__ = [
    "ManoeuvreSpec",
    "SimulateSettings",
    "VehicleParams",
    "build_catalogue",
    "channel_map",
    "channel_map_yaml",
    "dataset_metrics",
    "generate_dataset",
    "generate_one",
    "simulate_manoeuvre",
    "truth_frame",
    "type_counts",
    "understeer_gradient",
    "write_mdf4",
]
