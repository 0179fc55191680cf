"""split: data/clean manifest -> data/split.json (manoeuvre ids per subset).

By manoeuvre, stratified by type and ESC, seeded (params.yaml `split:` and `seed`).

    python -m stages.split --clean data/clean --out data/split.json [--params params.yaml]
"""

from __future__ import annotations

from pipeline import tracking
from pipeline.io.canonical import read_manifest
from pipeline.schema import DataError
from pipeline.settings import from_params, to_params
from pipeline.split import SplitConfig, split_manoeuvres
from stages.common import load_params, run_stage, seed_of, setup_logging, stage_parser, write_json

PATHS = {
    "clean": ("data/clean", "the cleaned dataset (its manifest)"),
    "out": ("data/split.json", "the manoeuvre ids per subset"),
}


def main(argv: list[str] | None = None) -> int:
    args = stage_parser(__doc__, PATHS).parse_args(argv)
    log = setup_logging("split")
    params = load_params(args.params)
    cfg = from_params(SplitConfig, params.get("split"), "split")
    seed = seed_of(params)
    manifest = read_manifest(args.clean)
    if manifest.empty:
        raise DataError(str(args.clean), None, "no manoeuvres to split (the clean stage kept none)")
    split = split_manoeuvres(manifest, cfg, seed=seed)
    # tuning needs a validation set and evaluate a test set wherever the fractions ask for one
    empty = [k for k, v in split.items() if not v and getattr(cfg, k, 0) > 0]
    if empty:
        raise DataError(
            str(args.clean),
            None,
            f"only {len(manifest)} manoeuvres: the {' and '.join(empty)} set would be empty "
            f"(a split needs at least 3)",
        )
    write_json(args.out, split)
    types = manifest.set_index("manoeuvre_id")["type"]
    composition = {k: types.loc[v].value_counts().sort_index().to_dict() for k, v in split.items()}
    for subset, ids in split.items():
        log.info("%s: %d manoeuvres %s", subset, len(ids), composition[subset])
    with tracking.stage_run("split", params={**to_params(cfg), "seed": seed}, inputs=[args.clean]):
        tracking.log_metrics({f"n_{k}": len(v) for k, v in split.items()})
        tracking.log_artifact(args.out)
    return 0


if __name__ == "__main__":
    run_stage(main)
