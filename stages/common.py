"""What every stage script shares: params, logging. No maths here."""

from __future__ import annotations

import argparse
import copy
import json
import logging
import shutil
import sys
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml

from pipeline.reproducibility import configure_threads, json_default, split_wall_clock
from pipeline.schema import DataError
from pipeline.settings import SettingsError

PARAMS_FILE = Path("params.yaml")


def load_params(path: Path = PARAMS_FILE) -> dict[str, Any]:
    """params.yaml, with its process-wide setting applied: `threads` threads for torch and
    numba (every stage reads its params first, after its imports, so this reaches them all)."""
    with path.open() as handle:
        params = yaml.safe_load(handle)
    if params.get("threads") is None:
        logging.getLogger("stage").warning(
            "%s has no 'threads': torch and numba take the machine's cores, and the results "
            "are the same only on machines with as many",
            path,
        )
        return params
    try:
        configure_threads(params["threads"])
    except ValueError as err:
        raise SettingsError(f"{path}: 'threads': {err}") from None
    return params


def setup_logging(stage: str) -> logging.Logger:
    logging.basicConfig(
        level=logging.INFO, format=f"%(asctime)s {stage} %(levelname)s %(message)s", force=True
    )
    # mlflow and alembic are chatty at INFO on every SQLite open
    for noisy in ("alembic", "mlflow", "urllib3", "numba"):
        logging.getLogger(noisy).setLevel(logging.WARNING)
    return logging.getLogger(stage)


def run_stage(main: Callable[[], int | None]) -> None:
    """Run a stage's main; bad input (data or params.yaml) ends it with one clear line and
    exit code 2, not a traceback. A main that returns a non-zero code exits with it."""
    try:
        code = main()
    except (DataError, SettingsError) as err:
        logging.getLogger("stage").error("bad input: %s", err)
        sys.exit(2)
    if code:
        sys.exit(code)


def seed_of(params: Mapping[str, Any]) -> int:
    """The pipeline's seed (params.yaml `seed:`)."""
    if not isinstance(params.get("seed"), int):
        raise SettingsError(f"params.yaml: 'seed' must be an integer, got {params.get('seed')!r}")
    return int(params["seed"])


def ay_nl_of(params: Mapping[str, Any]) -> float:
    """|ay| [m/s^2] from which the _nl KPIs count (params.yaml evaluate.ay_nl): the tuning's
    cost, the search's validation KPIs, the hybrids' fusion cost and the gate read the value
    evaluate scores with, so each level optimises what the next one reports."""
    value = (params.get("evaluate") or {}).get("ay_nl")
    if isinstance(value, bool) or not isinstance(value, int | float) or not value > 0:
        raise SettingsError(f"params.yaml: 'evaluate.ay_nl' must be a number > 0, got {value!r}")
    return float(value)


def timings_path(report: str | Path) -> Path:
    """Where write_json puts a report's wall-clock figures: timings/<name> beside it (ignored by
    git; reports/tuning/ekf.json -> reports/tuning/timings/ekf.json)."""
    report = Path(report)
    return report.parent / "timings" / report.name


def _dump(path: Path, payload: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(payload, indent=2, sort_keys=False, default=json_default) + "\n")


def write_json(path: str | Path, payload: Any) -> None:
    """`payload` as JSON at `path`, its wall-clock figures (WALL_CLOCK_KEYS) at
    timings_path(path) instead, so that the same inputs write the same bytes."""
    path = Path(path)
    kept, timings = split_wall_clock(payload)
    _dump(path, kept)
    if timings is not None:
        _dump(timings_path(path), timings)


def read_timings(report: str | Path) -> dict[str, Any]:
    """The wall-clock figures write_json set aside for `report` ({} when it had none)."""
    path = timings_path(report)
    return json.loads(path.read_text()) if path.exists() else {}


def deep_merge(
    base: Mapping[str, Any], override: Mapping[str, Any] | None, replace: tuple[str, ...] = ()
) -> dict[str, Any]:
    """`override` over `base`: leaves are replaced, sub-mappings merged key by key, except the
    keys in `replace`, whose mapping is taken whole (a profile's type mix is the whole mix)."""
    out = copy.deepcopy(dict(base))
    for key, value in (override or {}).items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping) and key not in replace:
            out[key] = deep_merge(out[key], value, replace)
        else:
            out[key] = copy.deepcopy(value)
    return out


def stage_parser(
    description: str | None, paths: Mapping[str, tuple[str, str]]
) -> argparse.ArgumentParser:
    """The command line of a stage: its input and output paths (dvc.yaml passes every one;
    `paths` maps each option to its default, the path the stage writes in this project, and
    its help; parsed as a Path) and the params file."""
    parser = argparse.ArgumentParser(description=description)
    for option, (default, help_text) in paths.items():
        parser.add_argument(
            f"--{option}", type=Path, default=Path(default), help=f"{help_text} ({default})"
        )
    parser.add_argument("--params", type=Path, default=PARAMS_FILE)
    return parser


def study_parser(
    description: str | None,
    estimators: Iterable[str],
    section: str | None,
    paths: Mapping[str, tuple[str, str]],
) -> argparse.ArgumentParser:
    """The command line of a stage per estimator: the estimator, its input and output paths
    (dvc.yaml passes every one; `paths` maps each option to its default, where "{estimator}"
    stands for the estimator, and its help), the params file, and for a stage that runs an
    Optuna study (tune, search, hybrid: `section` names its params) --storage / --worker for
    processes that share one study. Parse with `parse_study_args`."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("estimator", choices=sorted(estimators))
    for option, (default, help_text) in paths.items():
        parser.add_argument(f"--{option}", default=default, help=f"{help_text} ({default})")
    parser.add_argument("--params", type=Path, default=PARAMS_FILE)
    parser.set_defaults(_paths=tuple(paths))
    if section is None:
        return parser
    parser.add_argument(
        "--storage",
        help=f"the Optuna storage URL (overrides {section}.storage), e.g. "
        "postgresql://user@host/db for processes on several machines sharing one study",
    )
    parser.add_argument(
        "--worker",
        action="store_true",
        help="join the study, work until it holds its budget, and exit without writing the "
        "stage outputs (the `dvc repro` run of the stage does that)",
    )
    return parser


def parse_study_args(
    parser: argparse.ArgumentParser,
    argv: list[str] | None = None,
    **fields: Callable[[str], str],
) -> argparse.Namespace:
    """The parsed command line, every path a Path with its estimator filled in, and any other
    placeholder from `fields` (name -> its value for the estimator, e.g. causal's {kind})."""
    args = parser.parse_args(argv)
    values = {"estimator": args.estimator, **{k: f(args.estimator) for k, f in fields.items()}}
    for option in args._paths:
        key = option.replace("-", "_")
        setattr(args, key, Path(str(getattr(args, key)).format(**values)))
    return args


def write_not_applicable(
    stage: str,
    name: str,
    reason: str,
    model: Path,
    report: Path,
    study: Path | None,
    log: logging.Logger,
) -> int:
    """A stage whose estimator cannot be built on this data (a tyre variant without wheel
    forces) still writes every output dvc.yaml declares, each saying why, so `dvc repro`
    succeeds and a second one is a no-op; its MLflow run is tagged `not_applicable`. `model`
    is the model file (a filter, *.json) or folder; `study` the study's journal file (*.log,
    left empty: a study without trials) or folder, None for a stage without one. Exit
    code 0."""
    from pipeline import tracking
    from pipeline.estimators.catalogue import NOT_APPLICABLE_FILE

    log.warning("%s: %s", name, reason)
    blob = json.dumps({"estimator": name, "not_applicable": reason}, indent=2) + "\n"
    for path in (model, study) if study is not None else (model,):
        if path.is_dir():
            shutil.rmtree(path)
        elif path.exists():
            path.unlink()
        if path.suffix == ".json":
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(blob)
        elif path.suffix == ".log":
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text("")
        else:
            path.mkdir(parents=True)
            (path / NOT_APPLICABLE_FILE).write_text(blob)
    report.parent.mkdir(parents=True, exist_ok=True)
    report.write_text(blob)
    with tracking.stage_run(stage, {"estimator": name}, estimator=name):
        tracking.set_tag("not_applicable", reason)
    return 0


def not_applicable_here(
    stage: str,
    name: str,
    subsets: Mapping[str, Sequence[Any]],
    args: argparse.Namespace,
    log: logging.Logger,
) -> int | None:
    """The one check of a study stage before its work: None when `name` can be built on these
    subsets (frames per subset), else its outputs (args.model, args.report, args.study) say why
    it cannot (write_not_applicable) and the stage's exit code is returned. The catalogue says
    which estimators need the wheel forces."""
    from pipeline.estimators.catalogue import entry
    from pipeline.schema import tyre_forces_missing

    if not entry(name).needs_tyre_forces:
        return None
    reason = tyre_forces_missing(subsets)
    if reason is None:
        return None
    return write_not_applicable(stage, name, reason, args.model, args.report, args.study, log)
