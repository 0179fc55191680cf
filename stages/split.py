"""split: data/clean manifest -> data/split.json (manoeuvre ids per subset)."""

from __future__ import annotations

from pathlib import Path

from pipeline import tracking
from pipeline.io.canonical import read_manifest
from pipeline.schema import DataError
from pipeline.split import SplitConfig, split_manoeuvres
from stages.common import load_params, run_stage, setup_logging, write_json

IN_DIR = Path("data/clean")
OUT = Path("data/split.json")


def main() -> None:
    log = setup_logging("split")
    params = load_params()
    manifest = read_manifest(IN_DIR)
    cfg = SplitConfig(**params["split"])
    if manifest.empty:
        raise DataError(str(IN_DIR), None, "no manoeuvres to split (the clean stage kept none)")
    split = split_manoeuvres(manifest, cfg, seed=int(params["seed"]))
    # tuning needs a validation set and evaluate a test set wherever the fractions ask for one
    empty = [k for k, v in split.items() if not v and getattr(cfg, k) > 0]
    if empty:
        raise DataError(
            str(IN_DIR),
            None,
            f"only {len(manifest)} manoeuvres: the {' and '.join(empty)} set would be empty "
            f"(a split needs at least 3)",
        )
    write_json(OUT, split)
    types = manifest.set_index("manoeuvre_id")["type"]
    composition = {k: types.loc[v].value_counts().sort_index().to_dict() for k, v in split.items()}
    for subset, ids in split.items():
        log.info("%s: %d manoeuvres %s", subset, len(ids), composition[subset])
    with tracking.stage_run(
        "split", params={**params["split"], "seed": params["seed"]}, inputs=[IN_DIR]
    ):
        tracking.log_metrics({f"n_{k}": len(v) for k, v in split.items()})
        tracking.log_artifact(OUT)


if __name__ == "__main__":
    run_stage(main)
