"""One log file as a canonical 100 Hz frame: the vendor readers (pipeline.io.readers), then
the resampling onto the uniform grid (pipeline.io.resample). Their docstrings give the method:
`repairs` is the readers', `max_gap_s` and the grid the resampling's.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from pipeline.clean import CleanConfig
from pipeline.io.channel_map import ChannelMap
from pipeline.io.readers import read_raw_channels
from pipeline.io.resample import to_canonical
from pipeline.schema import SAMPLE_RATE_HZ


def read_log(
    path: str | Path,
    channel_map: ChannelMap,
    rate_hz: float = SAMPLE_RATE_HZ,
    despike: CleanConfig | None = None,
    max_gap_s: float = CleanConfig.max_gap_s,
    repairs: list[str] | None = None,
) -> pd.DataFrame:
    """One log file as a canonical frame at `rate_hz`, time starting at zero (see the module
    docstrings of pipeline.io.resample for `max_gap_s`, pipeline.io.readers for `repairs`)."""
    raw = read_raw_channels(path, channel_map, repairs)
    return to_canonical(raw, channel_map, str(path), rate_hz, despike, max_gap_s)
