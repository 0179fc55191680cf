"""tune@<estimator>: two-stage Bayesian optimisation of one filter (ekf, ekf_tyre, ukf,
ukf_tyre) on the training set, selection on the validation set; the test set is never read
(pipeline.tuning.tune says how). The study is persisted (the --study journal file, or the
`tune.storage` URL), so a rerun after kill -9 resumes. Writes the tuned filter (--model) and
the report (--report); logs an MLflow parent run with one nested run per evaluation.

    python -m stages.tune ukf_tyre [--data data/clean ...] [--storage URL] [--worker]
"""

from __future__ import annotations

import dataclasses
import json
import time

from pipeline import tracking
from pipeline.estimators.filter_config import KINDS
from pipeline.estimators.filters import save_filter
from pipeline.io.canonical import read_frames, read_manifest, read_split
from pipeline.schema import DataError
from pipeline.settings import from_params
from pipeline.tuning.tune import tune_filter
from pipeline.tuning.tune_settings import TuneSettings
from pipeline.vehicle import Vehicle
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
    "data": ("data/clean", "the cleaned manoeuvres"),
    "split": ("data/split.json", "the train/val/test manoeuvre ids"),
    "vehicle": ("models/vehicle.json", "the identified vehicle and tyre"),
    "model": ("models/filters/{estimator}.json", "the tuned filter"),
    "report": ("reports/tuning/{estimator}.json", "the tuning report"),
    "study": ("studies/tune/{estimator}.log", "the study's journal file (default storage)"),
}


def main(argv: list[str] | None = None) -> int:
    args = parse_study_args(study_parser(__doc__, KINDS, "tune", PATHS), argv)
    name = args.estimator
    log = setup_logging(f"tune@{name}")
    started = time.perf_counter()
    params = load_params(args.params)
    settings = from_params(TuneSettings, params.get("tune"), "tune")
    if args.storage:
        settings = dataclasses.replace(settings, storage=args.storage)
    seed = seed_of(params)

    split = read_split(args.split)
    train = read_frames(args.data, split["train"])
    val = read_frames(args.data, split["val"])
    subsets = {"train": [*train.values()], "val": [*val.values()]}
    if (code := not_applicable_here("tune", name, subsets, args, log)) is not None:
        return code
    if not args.vehicle.exists():
        raise DataError(str(args.vehicle), None, "no identified tyre (run the identify stage)")
    vehicle_blob = json.loads(args.vehicle.read_text())
    vehicle = Vehicle.from_dict(vehicle_blob["vehicle"])
    inputs = [args.data, args.split, args.vehicle]
    run_params = tracking.settings_params(settings, drop=("bounds",))
    # open before the study, so each evaluation is a nested run while it runs; a worker's
    # evaluations nest under its own run, and the `study` tag joins them to the others
    run_name = f"tune@{name} worker" if args.worker else None
    tracker = tracking.TrialRuns(name) if settings.log_trials else None
    with tracking.stage_run("tune", run_params, inputs, name, run_name) as run:
        tracking.log_split(read_manifest(args.data), split, str(args.data))
        if args.worker:
            tracking.set_tag("worker", "true")
        tuning = tune_filter(
            name, train, val, vehicle, settings, seed, args.study, ay_nl_of(params),
            worker=args.worker, tracker=tracker,
        )  # fmt: skip
        if tuning is None:  # a worker: the run that writes the outputs chooses
            return 0
        provenance = {
            **tuning.provenance(),
            "vehicle_source": str(args.vehicle),
            "identification": vehicle_blob.get("identification", {}).get("method"),
        }
        save_filter(tuning.config, args.model, provenance)
        write_json(args.report, tuning.report())
        files = {"model": args.model, "report": args.report}
        tracking.log_tuning(tuning, name, seed, files, tracker)
        log.info("%s: MLflow run %s", name, run.info.run_id)
    log.info("%s: done in %.1f s -> %s", name, time.perf_counter() - started, args.model)
    return 0


if __name__ == "__main__":
    run_stage(main)
