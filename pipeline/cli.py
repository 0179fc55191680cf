"""The `sideslip` command line.

sideslip predict --estimator ukf_tyre --log run12.mf4 --channel-map map.yaml --out beta.parquet
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence
from pathlib import Path

import yaml

from pipeline.clean import CleanConfig
from pipeline.compensation import CompensationConfig
from pipeline.estimators.registry import ESTIMATORS
from pipeline.schema import DataError
from pipeline.settings import SettingsError, from_params


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sideslip", description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)
    predict = commands.add_parser(
        "predict",
        help="run a trained estimator on a log and write its sideslip estimate",
        description="Run a trained estimator on one log (Parquet, CSV, MAT or MDF4) mapped by "
        "a channel map; write t, beta_hat, beta_std [rad] (and beta where the log has it).",
    )
    predict.add_argument("--estimator", required=True, choices=ESTIMATORS)
    predict.add_argument("--log", required=True, help="the log file")
    predict.add_argument("--channel-map", required=True, help="channel map YAML")
    predict.add_argument("--out", required=True, help="output .parquet or .csv")
    predict.add_argument("--models", default="models", help="trained models folder")
    predict.add_argument(
        "--vx-min",
        type=float,
        default=CleanConfig.vx_min,
        help="samples at or below this speed [m/s] are cut, as in training (default %(default)s)",
    )
    predict.add_argument(
        "--params",
        default="params.yaml",
        help="the project's params.yaml, whose `compensate:` the models were trained with and "
        "the log is compensated by (default %(default)s; a missing file: no compensation)",
    )
    return parser


def compensation_from(path: str) -> CompensationConfig | None:
    """params.yaml's `compensate:` at `path`, or None where there is no such file."""
    if not Path(path).exists():
        return None
    with open(path) as f:
        section = (yaml.safe_load(f) or {}).get("compensate")
    return None if section is None else from_params(CompensationConfig, section, "compensate")


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(message)s")
    for noisy in ("numba", "matplotlib"):
        logging.getLogger(noisy).setLevel(logging.WARNING)
    # imported here: torch and numba take seconds, `sideslip --help` should not
    from pipeline.predict import ModelUnavailable, output_format, predict_log, write_prediction

    try:
        output_format(args.out)
        result = predict_log(
            args.estimator,
            args.log,
            args.channel_map,
            args.models,
            CleanConfig(vx_min=args.vx_min),
            compensation=compensation_from(args.params),
        )
        path = write_prediction(result.frame, args.out)
    except (DataError, FileNotFoundError, ModelUnavailable, SettingsError) as err:
        print(f"sideslip predict: error: {err}", file=sys.stderr)
        return 2
    print(f"{path}: {len(result.frame)} samples of beta_hat from {args.estimator}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
