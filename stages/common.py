"""What every stage script shares: params, logging. No maths here."""

from __future__ import annotations

import json
import logging
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import yaml

from pipeline.schema import DataError

PARAMS_FILE = Path("params.yaml")


def load_params(path: Path = PARAMS_FILE) -> dict[str, Any]:
    with path.open() as handle:
        return yaml.safe_load(handle)


def setup_logging(stage: str) -> logging.Logger:
    logging.basicConfig(
        level=logging.INFO, format=f"%(asctime)s {stage} %(levelname)s %(message)s", force=True
    )
    # mlflow and alembic are chatty at INFO on every SQLite open
    for noisy in ("alembic", "mlflow", "urllib3", "numba"):
        logging.getLogger(noisy).setLevel(logging.WARNING)
    return logging.getLogger(stage)


def run_stage(main: Callable[[], None]) -> None:
    """Run a stage's main; bad input ends it with one clear line, not a traceback."""
    try:
        main()
    except DataError as err:
        logging.getLogger("stage").error("bad input: %s", err)
        sys.exit(2)


def write_json(path: str | Path, payload: Any) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(payload, indent=2, sort_keys=False, default=_json_default) + "\n")


def _json_default(value: Any) -> Any:
    if hasattr(value, "item"):  # numpy scalars
        return value.item()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serialisable: {type(value)}")
