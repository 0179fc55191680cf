"""causal@<estimator>: a network (ffnn, ffnn_tyre, rnn, rnn_tyre) or hybrid (hybrid,
hybrid_tyre) rebuilt for the deployable protocol: the champion configuration of its search
retrained with `causal.seeds` seeds on the train ids of the cleaned data low-passed causally,
the best on val shipped and its std recalibrated on val (pipeline.tuning.causal says how and
what a hybrid keeps). The test set is never read. Writes the causal estimator (--model, a
folder evaluate reads beside the zero-phase models) and its report (--report).

    python -m stages.causal rnn [--clean data/clean ...]
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

from pipeline import tracking
from pipeline.estimators.catalogue import NotApplicableError
from pipeline.estimators.hybrids import COMBINATIONS, UKFInformedNetwork, save_hybrid
from pipeline.estimators.networks import VARIANTS, load_network
from pipeline.estimators.registry import load_estimator
from pipeline.io.canonical import read_dataset, read_manifest, read_split
from pipeline.settings import from_params
from pipeline.signal import LowPass
from pipeline.tuning.causal import (
    causal_frames,
    causal_hybrid,
    causal_lowpass,
    retrain_causal,
    ukf_informed_frames,
)
from pipeline.tuning.search import SearchSettings
from stages.common import (
    PARAMS_FILE,
    ay_nl_of,
    load_params,
    run_stage,
    seed_of,
    setup_logging,
    split_wall_clock,
    write_json,
    write_not_applicable,
)

PATHS = {
    "clean": "data/clean",
    "split": "data/split.json",
    "models": "models",  # the zero-phase estimators: what the causal one is rebuilt from
    "search-report": "reports/search/{estimator}.json",
    "hybrid-report": "reports/hybrid/{estimator}.json",
    "causal-networks": "models/causal/networks",  # a network-informed UKF's pseudo network
    "model": "models/causal/{kind}/{estimator}",
    "report": "reports/causal/{estimator}.json",
}


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("estimator", choices=sorted([*VARIANTS, *COMBINATIONS]))
    for option, default in PATHS.items():
        parser.add_argument(f"--{option}", default=default)
    parser.add_argument("--params", type=Path, default=PARAMS_FILE)
    args = parser.parse_args(argv)
    kind = "hybrids" if args.estimator in COMBINATIONS else "networks"
    for option in PATHS:
        key = option.replace("-", "_")
        value = str(getattr(args, key)).format(estimator=args.estimator, kind=kind)
        setattr(args, key, Path(value))
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    name = args.estimator
    log = setup_logging(f"causal@{name}")
    params = load_params(args.params)
    search = from_params(SearchSettings, params.get("search"), "search")
    lowpass = causal_lowpass(from_params(LowPass, params.get("filter"), "filter"))
    seeds = (params.get("causal") or {}).get("seeds") or search.budget_for(name).seeds
    seed = seed_of(params)

    try:
        zero_phase = load_estimator(name, args.models)
    except NotApplicableError as err:  # a tyre variant on data without wheel forces
        return write_not_applicable(
            "causal",
            name,
            str(err),
            args.model,
            args.report,
            None,
            log,
        )

    split = read_split(args.split)
    clean = {k: read_dataset(args.clean, split[k]) for k in ("train", "val")}
    hybrid = name in COMBINATIONS
    if hybrid and not isinstance(zero_phase, UKFInformedNetwork):
        pseudo = zero_phase.network.spec.name
        network = load_network(args.causal_networks / pseudo)
        estimator = causal_hybrid(zero_phase, network)
        report = {
            "estimator": name,
            "protocol": "causal",
            "candidate": zero_phase.candidate,
            "pseudo_network": pseudo,
            "fusion": "the zero-phase hybrid's tuned noise and std calibration (not re-tuned)",
        }
        metrics: dict[str, float] = {}
    else:
        if hybrid:
            best = json.loads(args.hybrid_report.read_text())["ukf_informed_network"]["params"]
            train, val = (
                ukf_informed_frames(
                    [m.data for m in clean[k]],
                    zero_phase,
                    lowpass,
                    [m.manoeuvre_id for m in clean[k]],
                )
                for k in ("train", "val")
            )
        else:
            best = json.loads(args.search_report.read_text())["best"]["params"]
            train, val = (
                causal_frames([m.data for m in clean[k]], lowpass) for k in ("train", "val")
            )
        retrained = retrain_causal(
            name, best, train, val, lowpass, search, seed, int(seeds), ay_nl_of(params)
        )
        network = retrained.network
        estimator = causal_hybrid(zero_phase, network) if hybrid else network
        report = retrained.report()
        metrics = retrained.metrics()

    if args.model.exists():
        shutil.rmtree(args.model)
    if hybrid:
        # the model folder is DVC-tracked: its selection without the wall-clock figures, which
        # write_json sets aside for the report (reports/causal/timings/)
        selection, _ = split_wall_clock(report)
        save_hybrid(
            name, {estimator.candidate: estimator}, estimator.candidate, args.model, selection
        )
    else:
        retrained.save(args.model)
    write_json(args.report, report)
    run_params = {"estimator": name, "seed": seed, "seeds": seeds, "filter": lowpass.to_dict()}
    with tracking.stage_run("causal", run_params, [args.split, args.clean], estimator=name):
        tracking.log_split(read_manifest(args.clean), split, str(args.clean))
        tracking.set_tag("protocol", "causal")
        if metrics:
            tracking.log_metrics(metrics)
        tracking.log_artifact(args.report, "report")
    log.info("%s: causal %s -> %s", name, "hybrid" if hybrid else "network", args.model)
    return 0


if __name__ == "__main__":
    run_stage(main)
