"""search@<estimator>: Bayesian hyper-parameter search of one network (ffnn, ffnn_tyre, rnn,
rnn_tyre), trained on the train ids of the low-passed data, selected on the val ids; the test
set is never read. The best trial's configuration is trained with the budget's seeds and the
best of them on val shipped, its MC-dropout uncertainty calibrated on the val ids too
(pipeline.tuning.search says how). Writes the shipped network (--model, its spec holding the
validation KPIs, every seed's network under seeds/<k>/) and the report (--report), keeps the
trials' networks in the artifact store (search.artifacts: the --study folder or S3), and logs
an MLflow parent run with one nested run per trial, every seed's validation KPIs and the model.

    python -m stages.search ffnn [--data data/filtered ...] [--storage URL] [--worker]
"""

from __future__ import annotations

import dataclasses

from pipeline import tracking
from pipeline.estimators.networks import VARIANTS
from pipeline.io.canonical import read_dataset, read_manifest, read_split
from pipeline.settings import from_params
from pipeline.signal import LowPass
from pipeline.tuning.search import SearchSettings, model_example, search_network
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
    "data": ("data/filtered", "the low-passed manoeuvres (the filter stage's output)"),
    "split": ("data/split.json", "the train/val/test manoeuvre ids"),
    "model": ("models/networks/{estimator}", "the best network's folder"),
    "report": ("reports/search/{estimator}.json", "the search report"),
    "study": ("studies/search/{estimator}", "the study's folder: journal and artifacts/"),
}


def main(argv: list[str] | None = None) -> int:
    args = parse_study_args(study_parser(__doc__, VARIANTS, "search", PATHS), argv)
    name = args.estimator
    log = setup_logging(f"search@{name}")
    params = load_params(args.params)
    settings = from_params(SearchSettings, params.get("search"), "search")
    if args.storage:
        settings = dataclasses.replace(settings, storage=args.storage)
    seed = seed_of(params)
    lowpass = from_params(LowPass, params.get("filter"), "filter")

    split = read_split(args.split)
    train = [m.data for m in read_dataset(args.data, split["train"])]
    val = [m.data for m in read_dataset(args.data, split["val"])]
    if (
        code := not_applicable_here("search", name, {"train": train, "val": val}, args, log)
    ) is not None:
        return code

    run_params = {"estimator": name, "seed": seed, "filter": lowpass.to_dict()}
    run_params |= tracking.settings_params(settings, drop=("budgets",))  # only the one in use
    run_params["budget"] = {
        "name": settings.budget,
        **dataclasses.asdict(settings.budget_for(name)),
    }
    with tracking.stage_run("search", run_params, [args.split, args.data], estimator=name):
        tracking.log_split(read_manifest(args.data), split, str(args.data))
        search = search_network(
            name,
            train,
            val,
            lowpass,
            settings,
            seed,
            args.study,
            ay_nl_of(params),
            tracker=tracking.TrialRuns(name),
            worker=args.worker,
        )
        if search is None:  # a worker: the run that writes the outputs takes the best
            return 0
        search.save(args.model)
        # a wall-clock cap that fired makes this run unreproducible: say so where runs are compared
        tracking.set_tag("wall_clock_capped", "; ".join(search.wall_clock_capped()) or "no")
        tracking.log_metrics(search.metrics())
        tracking.log_params({f"best.{k}": v for k, v in search.study.best_params.items()})
        example, output = model_example(search.network, val[0])
        tracking.log_torch_model(name, search.network.module, example, output, args.model)
    write_json(args.report, search.report())
    return 0


if __name__ == "__main__":
    run_stage(main)
