"""Where the tracking store is and how to reach it: the tracking URI, mlflow imported lazily
and pointed at it, the probe that tells an outage, and the pipeline's one experiment.
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Iterator
from pathlib import Path

EXPERIMENT = "sideslip-pipeline"
DEFAULT_TRACKING_URI = "sqlite:///mlflow.db"


def tracking_uri() -> str:
    """MLFLOW_TRACKING_URI when set (a team server), else the SQLite file in the repository."""
    return os.environ.get("MLFLOW_TRACKING_URI", DEFAULT_TRACKING_URI)


def _mlflow():
    # imported lazily: mlflow takes seconds to import and pure library users never need it
    import mlflow

    mlflow.set_tracking_uri(tracking_uri())
    return mlflow


def probe(timeout_s: float = 5.0) -> str | None:
    """None when the tracking store can be reached (a local one always; a server that answers
    at all, whatever the status: a login page is not an outage), else why not."""
    uri = tracking_uri()
    if not uri.startswith(("http://", "https://")):
        return None
    import urllib.error
    import urllib.request

    try:
        urllib.request.urlopen(uri.rstrip("/") + "/health", timeout=timeout_s).close()
    except urllib.error.HTTPError:
        return None
    except (OSError, ValueError) as err:
        return f"the tracking server {uri} does not answer ({err})"
    return None


@contextlib.contextmanager
def _sqlite_init_lock() -> Iterator[None]:
    """Held while a process first opens a SQLite tracking store: MLflow creates its schema on
    first use, and tuning workers that start together on a new mlflow.db would otherwise run
    the same migrations at once ("table ... already exists")."""
    uri = tracking_uri()
    if not uri.startswith("sqlite:///"):
        yield
        return
    import fcntl

    db = Path(uri.removeprefix("sqlite:///"))
    db.parent.mkdir(parents=True, exist_ok=True)
    with open(db.with_name(db.name + ".init-lock"), "a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def experiment_id() -> str:
    """The pipeline's experiment, created on first use. Workers that start together against a
    new server race to create it; the loser reads the winner's, rather than falling back to
    the Default experiment."""
    mlflow = _mlflow()
    with _sqlite_init_lock():
        mlflow.get_experiment_by_name(EXPERIMENT)  # creates a new store's schema, one at a time
    for _ in range(5):
        experiment = mlflow.get_experiment_by_name(EXPERIMENT)
        if experiment is not None:
            return experiment.experiment_id
        try:
            return mlflow.create_experiment(EXPERIMENT)
        except Exception:  # RESOURCE_ALREADY_EXISTS from the race, or a transient error
            time.sleep(0.2)
    raise RuntimeError(
        f"cannot create or find the MLflow experiment '{EXPERIMENT}' at {tracking_uri()}"
    )
