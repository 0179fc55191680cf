"""The files of a user's campaign logs (pipeline.sim.campaign): one logger table written as
CSV, Parquet or MAT (v5 flat or in device structs, v7.3 as HDF5), byte for byte the same for
the same table."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.sim.campaign_logger import TIME_CHANNEL

FORMATS = ("csv", "mat", "parquet")
# MAT-file header text (116 bytes): fixed, so that the same seed gives the same bytes
_MAT_HEADER = b"MATLAB 5.0 MAT-file, written by pipeline.sim.campaign"


# a test bench's MATLAB layout (mat_layout="nested"): the channels in the structs of the
# devices that logged them, the time one level deeper; the channel map's bare names resolve
# to these paths (pipeline.io.readers.resolve_channel)
_NESTED = {
    "INS": ("AccX", "AccY", "YawRate"),
    "vehicleCAN": ("Speed", "SteeringWheelAngle", "RoadWheelAngle"),
    "optical": ("BetaOptical",),
}
MAT_LAYOUTS = ("flat", "nested", "nested_v73")


def _nest(table: dict[str, np.ndarray]) -> dict[str, dict]:
    placed = {name for names in _NESTED.values() for name in names}
    tree: dict[str, dict] = {"logger": {"clock": {TIME_CHANNEL: table[TIME_CHANNEL]}}}
    for device, names in _NESTED.items():
        tree[device] = {n: table[n] for n in names if n in table}
    wft = {n: v for n, v in table.items() if n != TIME_CHANNEL and n not in placed}
    if wft:
        tree["WFT"] = wft
    return tree


def _write_mat_v73(path: Path, tree: dict[str, dict]) -> None:
    """MATLAB v7.3: HDF5 with each struct a group (MATLAB stores vectors as 1 x n)."""
    import h5py

    def write(group: h5py.Group, node: dict) -> None:
        for key, value in node.items():
            if isinstance(value, dict):
                write(group.create_group(key), value)
            else:
                group.create_dataset(key, data=np.asarray(value, float)[None, :])

    with h5py.File(path, "w", track_order=True) as handle:
        write(handle, tree)


def write_table(
    path: Path, table: dict[str, np.ndarray], fmt: str, mat_layout: str = "flat"
) -> None:
    if fmt == "csv":
        pd.DataFrame(table).to_csv(path, index=False, float_format="%.7g")
    elif fmt == "parquet":
        pd.DataFrame(table).to_parquet(path, index=False)
    elif fmt == "mat" and mat_layout == "nested_v73":
        _write_mat_v73(path, _nest(table))
    elif fmt == "mat":
        from scipy.io import savemat

        buffer = io.BytesIO()
        content = _nest(table) if mat_layout == "nested" else table
        savemat(buffer, content, format="5", oned_as="column", do_compression=True)
        raw = bytearray(buffer.getvalue())
        raw[:116] = _MAT_HEADER.ljust(116, b" ")  # scipy stamps the creation time here
        path.write_bytes(bytes(raw))
    else:
        raise ValueError(f"unknown log format '{fmt}'; known: {FORMATS}")
