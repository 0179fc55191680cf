"""Where Optuna studies live, and what lets several workers share one.

- A path (or None: the stage's default path) is a JournalStorage file: safe for several
  processes on one machine, the embedded default.
- A URL ('postgresql://...', 'sqlite:///...') is an RDBStorage with heartbeats: any number of
  worker processes on any number of machines join the same study. A worker that dies stops
  beating; after the grace period the next worker to look fails its trial and the retry
  callback enqueues the same parameters again, so the evaluation is redone, once.
"""

from __future__ import annotations

import random
import threading
import time
from pathlib import Path
from types import TracebackType

HEARTBEAT_INTERVAL_S = 5
GRACE_PERIOD_S = 20


def make_storage(
    storage: str | Path | None,
    default_path: str | Path,
    heartbeat_interval: int = HEARTBEAT_INTERVAL_S,
    grace_period: int = GRACE_PERIOD_S,
):
    import optuna
    from optuna.storages import JournalStorage, RetryHeartbeatStaleTrialCallback
    from optuna.storages.journal import JournalFileBackend

    if storage is not None and "://" in str(storage) and not str(storage).startswith("journal://"):
        import sqlalchemy.exc

        # workers that start together on an empty database race to create Optuna's schema;
        # the losers find it made on their next try
        for attempt in range(5):
            try:
                return optuna.storages.RDBStorage(
                    str(storage),
                    heartbeat_interval=heartbeat_interval,
                    grace_period=grace_period,
                    heartbeat_stale_trial_callback=RetryHeartbeatStaleTrialCallback(max_retry=3),
                )
            except (sqlalchemy.exc.IntegrityError, sqlalchemy.exc.ProgrammingError):
                if attempt == 4:
                    raise
                time.sleep(0.5 + random.random())
    path = Path(str(storage).removeprefix("journal://") if storage is not None else default_path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return JournalStorage(JournalFileBackend(str(path)))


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
