"""The user's logger of a campaign (pipeline.sim.campaign): its channels and channel map, the
sampling of the sensor groups onto its grid, and its dropouts.

The logger: every acquisition group of `sensors.measure` (own clock, jitter) is sampled by
linear interpolation onto one uniform grid at `rate_hz` (point sampling, as the simulator's
sensors do, without anti-aliasing); the logger's time starts at zero. Channels (SI value =
unit factor * raw, ISO 8855 signs throughout, so the map needs no sign flips or scales):

    Time [s], Speed [km/h], AccX, AccY [m/s^2], YawRate [deg/s],
    SteeringWheelAngle [deg] (not mapped), RoadWheelAngle [deg] (= steering wheel / ratio),
    BetaOptical [deg], and where the car carries wheel force transducers
    FxFL, FyFL, FzFL, ..., FzRR [N] (wheel frame).
"""

from __future__ import annotations

import numpy as np

from pipeline.schema import WHEELS
from pipeline.sim import sensors
from pipeline.sim.campaign_cars import HATCHBACK
from pipeline.sim.vehicle import VehicleParams

TIME_CHANNEL = "Time"
# canonical column -> (channel, unit) of the user's logger
CHANNELS: dict[str, tuple[str, str]] = {
    "vx": ("Speed", "km/h"),
    "ax": ("AccX", "m/s^2"),
    "ay": ("AccY", "m/s^2"),
    "yaw_rate": ("YawRate", "deg/s"),
    "delta": ("RoadWheelAngle", "deg"),
}
FORCE_CHANNELS: dict[str, tuple[str, str]] = {
    f"f{axis}_{wheel}": (f"F{axis}{wheel.upper()}", "N")
    for wheel in WHEELS
    for axis in ("x", "y", "z")
}
BETA_CHANNEL = ("beta", ("BetaOptical", "deg"))
EXTRA_CHANNELS = ("SteeringWheelAngle",)  # logged, not mapped


def channel_map(forces: bool = True) -> dict:
    """The user's channel map, in the format pipeline.io.channel_map parses."""
    channels = {c: {"channel": ch, "unit": u} for c, (ch, u) in CHANNELS.items()}
    if forces:
        channels.update({c: {"channel": ch, "unit": u} for c, (ch, u) in FORCE_CHANNELS.items()})
    column, (ch, unit) = BETA_CHANNEL
    channels[column] = {"channel": ch, "unit": unit}
    return {"time": {"channel": TIME_CHANNEL, "unit": "s"}, "channels": channels}


def channel_map_yaml(forces: bool = True, vehicle: VehicleParams = HATCHBACK) -> str:
    cmap = channel_map(forces)
    lines = [
        "# Channel map of a campaign written by pipeline.sim.campaign (a user's own logs).",
        "# SI = sign * scale * unit_to_SI(raw); the logger writes ISO 8855 signs.",
        f"time: {{channel: {TIME_CHANNEL}, unit: s}}",
        "channels:",
    ]
    comments = {
        "delta": f"   # the logger divides the steering wheel angle by {vehicle.steering_ratio:g}",
        "beta": "   # optical sensor, at the CG",
    }
    for column, spec in cmap["channels"].items():
        fields = ", ".join(f"{k}: {v}" for k, v in spec.items())
        lines.append(f"  {column + ':':10s}{{{fields}}}" + comments.get(column, ""))
    return "\n".join(lines) + "\n"


def logger_table(
    groups: dict[str, dict[str, tuple[np.ndarray, np.ndarray, str]]],
    grid: np.ndarray,
    steering_ratio: float,
    forces: bool,
) -> dict[str, np.ndarray]:
    """The user's channels on the logger grid (model time), in the user's units."""

    def at(group: str, channel: str) -> np.ndarray:
        t, values, _ = groups[group][channel]
        return np.interp(grid, t, values)

    steer_wheel = at("vehicle_can", "SteerWhlAng")
    table = {
        "Speed": at("vehicle_can", "VehSpd"),
        "AccX": at("vehicle_can", "IMU_AccX") * sensors.G_STANDARD,
        "AccY": at("vehicle_can", "IMU_AccY") * sensors.G_STANDARD,
        "YawRate": -at("vehicle_can", "IMU_YawRate"),  # ISO: positive anticlockwise
        "SteeringWheelAngle": steer_wheel,
        "RoadWheelAngle": steer_wheel / steering_ratio,
        "BetaOptical": at("optical", "Corrsys_Beta"),
    }
    if forces:
        for column, (channel, _) in FORCE_CHANNELS.items():
            axis, wheel = column[1], column[3:]
            table[channel] = np.round(at("wft", f"WFT_{wheel.upper()}_F{axis}") * 1000.0)
    return table


def logger_grid(
    groups: dict, rate_hz: float, max_duration_s: float | None, truth: dict
) -> np.ndarray:
    """Logger instants (model time) that every group covers, cropped around the peak |ay|."""
    start = max(float(ch[0][0]) for g in groups.values() for ch in g.values())
    end = min(float(ch[0][-1]) for g in groups.values() for ch in g.values())
    if max_duration_s is not None and end - start > max_duration_s:
        t, ay = truth["t"], np.abs(truth["ay"])
        t_peak = float(t[int(np.argmax(ay))])
        start = float(np.clip(t_peak - 0.5 * max_duration_s, start, end - max_duration_s))
        end = start + max_duration_s
    k0 = int(np.ceil(start * rate_hz - 1e-9))
    k1 = int(np.floor(end * rate_hz + 1e-9))
    return np.arange(k0, k1 + 1) / rate_hz


def drop_out(
    table: dict[str, np.ndarray], n: int, rng: np.random.Generator
) -> tuple[dict[str, np.ndarray], list[list[float]]]:
    """The table without the rows of `n` logger dropouts of 10-100 ms each (none in the first
    and last second), and the dropouts' [start, end] in log time."""
    t = table[TIME_CHANNEL]
    if n <= 0 or t[-1] - t[0] < 4.0:
        return table, []
    starts = np.sort(rng.uniform(t[0] + 1.0, t[-1] - 1.1, n))
    holes = [[float(a), float(a + rng.uniform(0.01, 0.1))] for a in starts]
    keep = np.ones(t.size, bool)
    for a, b in holes:
        keep &= ~((t > a) & (t < b))
    return {k: v[keep] for k, v in table.items()}, holes
