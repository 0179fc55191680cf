"""filter: data/clean -> data/filtered, the networks' inputs low-passed (paper section 4.1).

The reference beta is copied unfiltered: the KPIs are always computed against the raw reference.
"""

from __future__ import annotations

from pathlib import Path

from tqdm import tqdm

from pipeline import tracking
from pipeline.io.canonical import content_hash, read_frames, read_manifest, write_dataset
from pipeline.schema import DataError
from pipeline.signal import LowPass, lowpass_frame
from stages.common import load_params, run_stage, setup_logging, write_json

IN_DIR = Path("data/clean")
OUT_DIR = Path("data/filtered")
REPORT = Path("reports/filter.json")


def main() -> None:
    log = setup_logging("filter")
    params = load_params()
    spec = LowPass(**params["filter"])
    manifest = read_manifest(IN_DIR)
    if manifest.empty:
        raise DataError(str(IN_DIR), None, "no manoeuvres to filter (the clean stage kept none)")
    frames = {
        i: lowpass_frame(f, spec) for i, f in tqdm(read_frames(IN_DIR).items(), desc="filter")
    }
    manifest["content_hash"] = [content_hash(frames[i]) for i in manifest["manoeuvre_id"]]
    write_dataset(OUT_DIR, manifest, frames)
    write_json(REPORT, {**spec.to_dict(), "group_delay_s": spec.group_delay_s})
    log.info(
        "%s FIR low-pass, %d taps, cut-off %.1f Hz, group delay %.3f s, on %d manoeuvres",
        spec.mode,
        spec.numtaps,
        spec.cutoff_hz,
        spec.group_delay_s,
        len(frames),
    )
    with tracking.stage_run("filter", params=params["filter"], inputs=[IN_DIR]):
        tracking.log_metrics({"group_delay_s": spec.group_delay_s, "n_manoeuvres": len(frames)})


if __name__ == "__main__":
    run_stage(main)
