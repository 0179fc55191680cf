"""hybrid@<name>: the hybrid estimators (hybrid: IMU only, hybrid_tyre: with tyre forces),
built from the tuned UKF of the same measurement set (--filters) and its searched networks
(--networks), chosen on the val ids; the test set is never read (pipeline.tuning.hybrid says
how). Writes the hybrid (--model) and the report (--report); logs an MLflow parent run with one
nested run per search trial.

    python -m stages.hybrid hybrid [--clean data/clean ...] [--storage URL] [--worker]
"""

from __future__ import annotations

import dataclasses

from pipeline import tracking
from pipeline.estimators.filters import load_filter
from pipeline.estimators.hybrids import COMBINATIONS, hybrid_variant
from pipeline.io.canonical import read_dataset, read_manifest, read_split
from pipeline.schema import DataError
from pipeline.settings import from_params
from pipeline.signal import LowPass
from pipeline.tuning.hybrid import HybridSettings, build_hybrid, searched_networks
from pipeline.tuning.search import SearchSettings
from stages.common import (
    ay_nl_of,
    load_params,
    not_applicable_here,
    parse_study_args,
    run_stage,
    seed_of,
    setup_logging,
    study_parser,
    write_json,
)

PATHS = {
    "clean": ("data/clean", "the cleaned manoeuvres (what the UKF reads)"),
    "filtered": ("data/filtered", "the low-passed manoeuvres (what the networks read)"),
    "split": ("data/split.json", "the train/val/test manoeuvre ids"),
    "filters": ("models/filters", "the tuned filters"),
    "networks": ("models/networks", "the searched networks"),
    "model": ("models/hybrids/{estimator}", "the hybrid's folder"),
    "report": ("reports/hybrid/{estimator}.json", "the hybrid report"),
    "study": ("studies/hybrid/{estimator}", "the studies' folder"),
}


def main(argv: list[str] | None = None) -> int:
    args = parse_study_args(study_parser(__doc__, COMBINATIONS, "hybrid", PATHS), argv)
    name = args.estimator
    combo = hybrid_variant(name)
    log = setup_logging(f"hybrid@{name}")
    params = load_params(args.params)
    settings = from_params(HybridSettings, params.get("hybrid"), "hybrid")
    if args.storage:
        settings = dataclasses.replace(settings, storage=args.storage)
    search = from_params(SearchSettings, params.get("search"), "search")
    seed = seed_of(params)
    lowpass = from_params(LowPass, params.get("filter"), "filter")

    split = read_split(args.split)
    clean = {k: read_dataset(args.clean, split[k]) for k in ("train", "val")}
    subsets = {k: [m.data for m in v] for k, v in clean.items()}
    if (code := not_applicable_here("hybrid", name, subsets, args, log)) is not None:
        return code
    filter_path = args.filters / f"{combo.filter_name}.json"
    if not filter_path.exists():
        raise DataError(
            str(filter_path), None, f"no tuned {combo.filter_name} (run its tune stage)"
        )
    # a worker trains the UKF-informed network only
    networks = {} if args.worker else searched_networks(args.networks, combo.networks)
    filtered = {k: read_dataset(args.filtered, split[k]) for k in ("train", "val")}

    budget = {"name": search.budget, **dataclasses.asdict(search.budget_for(name))}
    run_params = {"estimator": name, "seed": seed, "filter": lowpass.to_dict()}
    run_params |= {"ukf": combo.filter_name, "budget": budget, "sampler": search.sampler}
    run_params |= tracking.settings_params(settings)
    with tracking.stage_run("hybrid", run_params, [args.split, args.clean], estimator=name):
        tracking.log_split(read_manifest(args.clean), split, str(args.clean))
        hybrid = build_hybrid(
            name, clean["train"], clean["val"], filtered["train"], filtered["val"],
            load_filter(filter_path), networks, lowpass, settings, search, seed, args.study,
            ay_nl_of(params), tracker=tracking.TrialRuns(name), worker=args.worker,
        )  # fmt: skip
        if hybrid is None:  # a worker: the run that writes the outputs builds the hybrid
            return 0
        hybrid.save(args.model)
        tracking.set_tag("hybrid_choice", hybrid.choice)
        tracking.log_metrics(hybrid.metrics())
        tracking.log_params({f"fusion.{k}": v for k, v in hybrid.fusion.best.params.items()})
        tracking.log_artifacts(args.model, f"{name}_hybrid")
    write_json(args.report, hybrid.report())
    return 0


if __name__ == "__main__":
    run_stage(main)
