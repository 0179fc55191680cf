"""filter: data/clean -> data/filtered, the networks' inputs low-passed (paper section 4.1).

The reference beta is copied unfiltered: the KPIs are always computed against the raw reference.
Reads the cleaned dataset (--clean) and params.yaml `filter:`; writes the filtered dataset
(--out) and the filter's spec with its group delay (--report).

    python -m stages.filter --clean data/clean --out data/filtered --report reports/filter.json \
        [--params params.yaml]
"""

from __future__ import annotations

from tqdm import tqdm

from pipeline import tracking
from pipeline.io.canonical import content_hash, read_frames, read_manifest, write_dataset
from pipeline.schema import DataError
from pipeline.settings import from_params, to_params
from pipeline.signal import LowPass, lowpass_frame
from stages.common import load_params, run_stage, setup_logging, stage_parser, write_json

PATHS = {
    "clean": ("data/clean", "the cleaned dataset"),
    "out": ("data/filtered", "the filtered dataset"),
    "report": ("reports/filter.json", "the filter and its group delay"),
}


def main(argv: list[str] | None = None) -> int:
    args = stage_parser(__doc__, PATHS).parse_args(argv)
    log = setup_logging("filter")
    spec = from_params(LowPass, load_params(args.params).get("filter"), "filter")
    manifest = read_manifest(args.clean)
    if manifest.empty:
        raise DataError(
            str(args.clean), None, "no manoeuvres to filter (the clean stage kept none)"
        )
    frames = {
        i: lowpass_frame(f, spec)
        for i, f in tqdm(read_frames(args.clean).items(), desc="filter", disable=None)
    }
    manifest["content_hash"] = [content_hash(frames[i]) for i in manifest["manoeuvre_id"]]
    write_dataset(args.out, manifest, frames)
    write_json(args.report, {**spec.to_dict(), "group_delay_s": spec.group_delay_s})
    log.info(
        "%s FIR low-pass, %d taps, cut-off %.1f Hz, group delay %.3f s, on %d manoeuvres",
        spec.mode, spec.numtaps, spec.cutoff_hz, spec.group_delay_s, len(frames),
    )  # fmt: skip
    with tracking.stage_run("filter", params=to_params(spec), inputs=[args.clean]):
        tracking.log_metrics({"group_delay_s": spec.group_delay_s, "n_manoeuvres": len(frames)})
    return 0


if __name__ == "__main__":
    run_stage(main)
