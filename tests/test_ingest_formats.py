"""Every format yields the same canonical data as the manoeuvre it was written from."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.io.channel_map import load_channel_map
from pipeline.io.logs import read_log
from pipeline.schema import ALL_COLUMNS
from tests import logfactory


@pytest.mark.parametrize(
    "fmt,suffix",
    [
        ("parquet", ".parquet"),
        ("csv", ".csv"),
        ("mat5", ".mat"),
        ("mat73", ".mat"),
        ("mf4", ".mf4"),
    ],
)
def test_format_round_trip(tmp_path, fmt, suffix):
    truth = logfactory.canonical_manoeuvre()
    path = logfactory.write_log(truth, tmp_path / f"run{suffix}", fmt)
    channel_map = load_channel_map(logfactory.write_channel_map(tmp_path / "map.yaml"))
    frame = read_log(path, channel_map)
    assert list(frame.columns) == [c for c in ALL_COLUMNS if c in frame.columns]
    assert set(frame.columns) == set(truth.columns)
    assert len(frame) == len(truth)
    for column in truth.columns:
        np.testing.assert_allclose(
            frame[column], truth[column], rtol=1e-9, atol=1e-12, err_msg=column
        )


def test_sign_and_scale_are_applied(tmp_path):
    truth = logfactory.canonical_manoeuvre(n=300)
    path = logfactory.write_log(truth, tmp_path / "run.parquet", "parquet")
    vendor = logfactory.to_vendor(truth)
    # the vendor's yaw rate is clockwise-positive and the steering is at the wheel: the map undoes both
    assert np.sign(vendor["IMU_YawRate"].iloc[10]) == -np.sign(truth["yaw_rate"].iloc[10])
    frame = read_log(path, load_channel_map(logfactory.write_channel_map(tmp_path / "map.yaml")))
    np.testing.assert_allclose(frame["yaw_rate"], truth["yaw_rate"], rtol=1e-12)
    np.testing.assert_allclose(frame["delta"], truth["delta"], rtol=1e-12)


def test_mdf4_mixed_rates_and_jitter_resample_to_100hz(tmp_path):
    truth = logfactory.canonical_manoeuvre(n=1000)
    vendor = logfactory.to_vendor(truth)
    path = logfactory.write_mdf4(
        vendor, tmp_path / "run.mf4", wft_rate_hz=200.0, jitter_s=0.002, seed=3
    )
    frame = read_log(path, load_channel_map(logfactory.write_channel_map(tmp_path / "map.yaml")))
    np.testing.assert_allclose(np.diff(frame["t"]), 0.01, atol=1e-12)
    inner = slice(20, len(frame) - 20)  # the resampler's edges are allowed to settle
    for column, scale in (("ay", 6.0), ("yaw_rate", 0.3), ("fy_fl", 1500.0), ("fz_rr", 4500.0)):
        expected = np.interp(frame["t"], truth["t"], truth[column])[inner]
        error = np.max(np.abs(frame[column].to_numpy()[inner] - expected))
        assert error < 0.01 * scale, (column, error)


def _nested_log(path, truth, fmt: str) -> None:
    """A test bench's MAT file: the INS channels in OxTSData, the CAN ones in vehicleData, a
    second `ax` in vehicleData.can (so the bare name is ambiguous), the time one level deeper."""
    vendor = logfactory.to_vendor(truth)
    ins = {k: vendor[k].to_numpy() for k in vendor.columns if k.startswith(("IMU", "Corrsys"))}
    can = {k: vendor[k].to_numpy() for k in vendor.columns if k in ("VehSpd", "SteerWhlAng")}
    wft = {k: vendor[k].to_numpy() for k in vendor.columns if k.startswith("WFT")}
    tree = {
        "OxTSData": {**ins, "ax": vendor["IMU_AccX"].to_numpy(), "clock": {"t_s": vendor["Time"]}},
        "vehicleData": {**can, "can": {"ax": np.zeros(len(vendor))}, "wft": wft},
    }
    if fmt == "mat5":
        from scipy.io import savemat

        savemat(path, tree)
        return
    import h5py

    def write(group, node) -> None:
        for key, value in node.items():
            if isinstance(value, dict):
                write(group.create_group(key), value)
            else:
                group.create_dataset(key, data=np.asarray(value)[None, :])

    with h5py.File(path, "w") as handle:
        write(handle, tree)


@pytest.mark.parametrize("fmt", ["mat5", "mat73"])
def test_nested_mat_structs_are_read_by_path_at_any_depth(tmp_path, fmt):
    import yaml

    from pipeline.io.channel_map import parse_channel_map
    from pipeline.schema import DataError

    truth = logfactory.canonical_manoeuvre()
    path = tmp_path / "run.mat"
    _nested_log(path, truth, fmt)
    raw = logfactory.channel_map_dict(time_name="OxTSData.clock.t_s")
    # full paths, a shorter path suffix and a bare name that only one struct holds
    raw["channels"]["vx"]["channel"] = "vehicleData.VehSpd"
    raw["channels"]["ax"]["channel"] = "OxTSData.ax"
    raw["channels"]["fx_fl"]["channel"] = "wft.WFT_FL_Fx"
    frame = read_log(path, parse_channel_map(raw))
    for column in truth.columns:
        np.testing.assert_allclose(frame[column], truth[column], rtol=1e-9, atol=1e-12)

    # `ax` alone is two variables: an error that names both, not a silent pick
    raw["channels"]["ax"]["channel"] = "ax"
    with pytest.raises(DataError, match="ambiguous") as err:
        read_log(path, parse_channel_map(raw))
    assert "OxTSData.ax" in str(err.value) and "vehicleData.can.ax" in str(err.value)
    # a misspelt path: the error offers what the file does hold
    raw["channels"]["ax"]["channel"] = "OxTSData.accX"
    with pytest.raises(DataError, match="required channel missing") as err:
        read_log(path, parse_channel_map(yaml.safe_load(yaml.safe_dump(raw))))
    assert "closest names in the file: " in str(err.value) and "OxTSData." in str(err.value)


def test_mdf4_channel_groups_address_a_name_that_two_groups_hold(tmp_path):
    """A logger's MDF4: the INS group and the CAN group both hold `IMU_AccX` (the CAN's a
    different signal). `<group>.<channel>` picks one; the bare name is an error naming both;
    a name that one group alone holds still reads bare."""
    from asammdf import MDF, Signal

    from pipeline.io.channel_map import parse_channel_map
    from pipeline.schema import DataError

    truth = logfactory.canonical_manoeuvre(n=400)
    vendor = logfactory.to_vendor(truth)
    units = {name: unit for name, unit, _, _ in logfactory.VENDOR.values()}
    t = vendor["Time"].to_numpy()
    mdf = MDF(version="4.10")
    ins = [Signal(vendor[c].to_numpy(), t, name=c, unit=units[c]) for c in vendor if c != "Time"]
    mdf.append(ins, acq_name="INS")
    can_ax = Signal(np.full(t.size, 0.5), t, name="IMU_AccX", unit=units["IMU_AccX"])
    mdf.append([can_ax], acq_name="CAN")
    path = tmp_path / "run.mf4"
    mdf.save(path, overwrite=True)
    mdf.close()

    raw = logfactory.channel_map_dict()
    raw["channels"]["ax"]["channel"] = "INS.IMU_AccX"
    frame = read_log(path, parse_channel_map(raw))
    for column in ("ax", "ay", "yaw_rate", "fy_fl"):
        np.testing.assert_allclose(frame[column], truth[column], rtol=1e-9, atol=1e-9)
    raw["channels"]["ax"]["channel"] = "CAN.IMU_AccX"
    can = read_log(path, parse_channel_map(raw))["ax"].to_numpy()
    assert np.ptp(can) < 1e-9 and not np.allclose(can, truth["ax"])  # the CAN's constant
    raw["channels"]["ax"]["channel"] = "IMU_AccX"
    with pytest.raises(DataError, match="ambiguous") as err:
        read_log(path, parse_channel_map(raw))
    assert "CAN.IMU_AccX" in str(err.value) and "INS.IMU_AccX" in str(err.value)


def test_a_missing_channel_of_any_format_lists_the_closest_names(tmp_path):
    from pipeline.schema import DataError

    truth = logfactory.canonical_manoeuvre(n=300)
    path = logfactory.write_log(truth, tmp_path / "run.csv", "csv")
    raw = logfactory.channel_map_dict()
    raw["channels"]["yaw_rate"]["channel"] = "IMU_YawRte"
    from pipeline.io.channel_map import parse_channel_map

    with pytest.raises(DataError, match="closest names in the file: IMU_YawRate"):
        read_log(path, parse_channel_map(raw))
    raw["channels"]["yaw_rate"]["channel"] = "zzz"
    with pytest.raises(DataError, match=r"the file holds \d+ channels, e\.g\. "):
        read_log(path, parse_channel_map(raw))
