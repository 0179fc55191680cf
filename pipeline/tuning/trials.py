"""Where a search reports its trials while they run: a protocol the library calls and a stage
implements (pipeline.tracking.TrialRuns logs each trial as a nested MLflow run). Library code
never imports MLflow; with no tracker the trials are reported nowhere (NullTracker)."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any, Protocol


class TrialTracker(Protocol):
    """One trial (a filter-tuning evaluation or a network-search trial) from its start to its
    end, so its record carries the real start and end times."""

    def trial(
        self, number: int, params: dict[str, Any], study: str = ""
    ) -> contextlib.AbstractContextManager:
        """Context around trial `number` of `study`, open while it runs."""
        ...

    def epoch(self, epoch: int, train_loss: float, val_loss: float) -> None: ...

    def end(
        self, state: str, value: float | None, attrs: dict[str, Any], step: int | None = None
    ) -> None:
        """The trial's state and result, inside its context; `step` orders the results of
        one study (the evaluation's rank in a tuning stage)."""
        ...


class NullTracker:
    @contextlib.contextmanager
    def trial(self, number: int, params: dict[str, Any], study: str = "") -> Iterator[None]:
        yield

    def epoch(self, epoch: int, train_loss: float, val_loss: float) -> None:
        pass

    def end(
        self, state: str, value: float | None, attrs: dict[str, Any], step: int | None = None
    ) -> None:
        pass
