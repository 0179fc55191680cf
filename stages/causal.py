"""causal@<estimator>: a network (ffnn, ffnn_tyre, rnn, rnn_tyre) or hybrid (hybrid,
hybrid_tyre) rebuilt for the deployable protocol: the champion configuration of its search
retrained with `causal.seeds` seeds on the train ids of the cleaned data low-passed causally,
the best on val shipped and its std recalibrated on val (pipeline.tuning.causal says how and
what a hybrid keeps). The test set is never read. Writes the causal estimator (--model, a
folder evaluate reads beside the zero-phase models) and its report (--report).

    python -m stages.causal rnn [--clean data/clean ...]
"""

from __future__ import annotations

import json

from pipeline import tracking
from pipeline.estimators.catalogue import NotApplicableError
from pipeline.estimators.hybrids import COMBINATIONS, NetworkInformedFilter
from pipeline.estimators.networks import VARIANTS, load_network
from pipeline.estimators.registry import load_estimator
from pipeline.io.canonical import read_dataset, read_manifest, read_split
from pipeline.settings import from_params
from pipeline.signal import LowPass
from pipeline.tuning.causal import CausalSettings, build_causal, causal_lowpass, champion_params
from pipeline.tuning.search import SearchSettings
from stages.common import (
    ay_nl_of,
    load_params,
    parse_study_args,
    run_stage,
    seed_of,
    setup_logging,
    study_parser,
    write_json,
    write_not_applicable,
)

PATHS = {
    "clean": ("data/clean", "the cleaned manoeuvres"),
    "split": ("data/split.json", "the train/val/test manoeuvre ids"),
    "models": ("models", "the zero-phase estimators: what the causal one is rebuilt from"),
    "search-report": ("reports/search/{estimator}.json", "a network's search report"),
    "hybrid-report": ("reports/hybrid/{estimator}.json", "a hybrid's report"),
    "causal-networks": ("models/causal/networks", "a network-informed UKF's pseudo network"),
    "model": ("models/causal/{kind}/{estimator}", "the causal estimator"),
    "report": ("reports/causal/{estimator}.json", "its report"),
}


def kind_of(name: str) -> str:
    return "hybrids" if name in COMBINATIONS else "networks"


def main(argv: list[str] | None = None) -> int:
    parser = study_parser(__doc__, [*VARIANTS, *COMBINATIONS], None, PATHS)
    args = parse_study_args(parser, argv, kind=kind_of)
    name = args.estimator
    log = setup_logging(f"causal@{name}")
    params = load_params(args.params)
    search = from_params(SearchSettings, params.get("search"), "search")
    lowpass = causal_lowpass(from_params(LowPass, params.get("filter"), "filter"))
    seeds = from_params(CausalSettings, params.get("causal"), "causal").seeds_for(search, name)
    seed = seed_of(params)

    try:
        zero_phase = load_estimator(name, args.models)
    except NotApplicableError as err:  # a tyre variant on data without wheel forces
        return write_not_applicable("causal", name, str(err), args.model, args.report, None, log)

    split = read_split(args.split)
    clean = {k: read_dataset(args.clean, split[k]) for k in ("train", "val")}
    hybrid = name in COMBINATIONS
    if isinstance(zero_phase, NetworkInformedFilter):
        pseudo, champion = load_network(args.causal_networks / zero_phase.network.spec.name), None
    else:
        report = args.hybrid_report if hybrid else args.search_report
        pseudo, champion = None, champion_params(json.loads(report.read_text()), hybrid)
    build = build_causal(
        name, zero_phase, clean["train"], clean["val"], lowpass, search, seed, seeds,
        ay_nl_of(params), champion, pseudo,
    )  # fmt: skip
    build.save(args.model)
    write_json(args.report, build.report)
    run_params = {"estimator": name, "seed": seed, "seeds": seeds, "filter": lowpass.to_dict()}
    with tracking.stage_run("causal", run_params, [args.split, args.clean], estimator=name):
        tracking.log_split(read_manifest(args.clean), split, str(args.clean))
        tracking.set_tag("protocol", "causal")
        if build.metrics:
            tracking.log_metrics(build.metrics)
        tracking.log_artifact(args.report, "report")
    log.info("%s: causal %s -> %s", name, "hybrid" if hybrid else "network", args.model)
    return 0


if __name__ == "__main__":
    run_stage(main)
