"""Where Optuna studies live, what lets several workers share one, and what names a study.

- A path (or None: the caller's default path) is a JournalStorage file: safe for several
  processes on one machine, the embedded default.
- A URL ('postgresql://...', 'sqlite:///...') is an RDBStorage with heartbeats: any number of
  worker processes on any number of machines join the same study. A worker that dies stops
  beating; after the grace period the next worker to look fails its trial and the retry
  callback enqueues the same parameters again, so the evaluation is redone, once.
- A study is named by a digest of everything its evaluations depend on (`study_name`): the
  same settings and data resume it, anything else starts a fresh one.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import random
import threading
import time
from collections.abc import Mapping
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import pandas as pd


def make_storage(
    storage: str | Path | None,
    default_path: str | Path,
    heartbeat_interval: int | None = None,
    grace_period: int | None = None,
):
    """The Optuna storage of `storage` (a URL, a path, journal://path, or None for the journal
    file `default_path`). An RDB storage beats every `heartbeat_interval` seconds and takes a
    worker silent for `grace_period` seconds for dead; without them (a process that only reads
    the study) it has no heartbeat."""
    import optuna
    from optuna.storages import JournalStorage, RetryHeartbeatStaleTrialCallback
    from optuna.storages.journal import JournalFileBackend

    if storage is not None and "://" in str(storage) and not str(storage).startswith("journal://"):
        import sqlalchemy.exc

        # workers that start together on an empty database race to create Optuna's schema;
        # the losers find it made on their next try
        for attempt in range(5):
            try:
                beats = heartbeat_interval is not None
                return optuna.storages.RDBStorage(
                    str(storage),
                    heartbeat_interval=heartbeat_interval,
                    grace_period=grace_period,
                    heartbeat_stale_trial_callback=(
                        RetryHeartbeatStaleTrialCallback(max_retry=3) if beats else None
                    ),
                )
            except (sqlalchemy.exc.IntegrityError, sqlalchemy.exc.ProgrammingError):
                if attempt == 4:
                    raise
                time.sleep(0.5 + random.random())
    path = Path(str(storage).removeprefix("journal://") if storage is not None else default_path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return JournalStorage(JournalFileBackend(str(path)))


def storage_kind(storage: str | Path | None) -> str:
    """'journal' for a journal file, else the URL's scheme (no host, user or password)."""
    text = str(storage) if storage is not None else ""
    return (
        text.split("://")[0] if "://" in text and not text.startswith("journal://") else "journal"
    )


def digest(value: Any) -> str:
    """A stable digest (hex md5) of settings and data: mappings (key order does not matter),
    sequences, dataclasses, numpy arrays, DataFrames (columns, index and values) and JSON
    scalars."""
    h = hashlib.md5()
    _feed(h, value)
    return h.hexdigest()


def _feed(h, value: Any) -> None:
    if isinstance(value, pd.DataFrame):
        h.update(b"frame" + json.dumps([str(c) for c in value.columns]).encode())
        h.update(pd.util.hash_pandas_object(value, index=True).to_numpy().tobytes())
    elif isinstance(value, np.ndarray):
        h.update(f"array{value.dtype}{value.shape}".encode())
        h.update(np.ascontiguousarray(value).tobytes())
    elif dataclasses.is_dataclass(value) and not isinstance(value, type):
        _feed(h, {f.name: getattr(value, f.name) for f in dataclasses.fields(value)})
    elif isinstance(value, Mapping):
        h.update(b"{")
        for key in sorted(value, key=str):
            _feed(h, str(key))
            _feed(h, value[key])
        h.update(b"}")
    elif isinstance(value, list | tuple):
        h.update(b"[")
        for item in value:
            _feed(h, item)
        h.update(b"]")
    else:
        h.update(json.dumps(value, default=str).encode())


def study_name(prefix: str, identity: Any) -> str:
    """`prefix`-<12 hex digits of `identity`>: the study of what its evaluations depend on
    (settings, seed, the data itself). Workers on other machines that hold the same data and
    settings reach the same name."""
    return f"{prefix}-{digest(identity)[:12]}"


def is_shared(storage) -> bool:
    """True for a storage with heartbeats (an RDB storage, also as the study's cached
    wrapper), whose dead workers' trials the heartbeat finds."""
    interval = getattr(storage, "get_heartbeat_interval", None)
    return interval is not None and interval() is not None


class Heartbeat:
    """Beats for one trial while it is evaluated (ask/tell has no heartbeat of its own)."""

    def __init__(self, storage, trial_id: int) -> None:
        self._storage = storage
        self._trial_id = trial_id
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def __enter__(self) -> Heartbeat:
        if is_shared(self._storage):
            interval = self._storage.get_heartbeat_interval()
            self._storage.record_heartbeat(self._trial_id)

            def beat() -> None:
                while not self._stop.wait(interval):
                    self._storage.record_heartbeat(self._trial_id)

            self._thread = threading.Thread(target=beat, daemon=True)
            self._thread.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
