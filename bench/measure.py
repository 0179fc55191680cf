"""Repeats and provenance of the figures in reports/bench.json.

A timing on this shared two-core machine is noisy (filter_parallel_speedup read 1.31 to 1.75 in
three runs of bench_filters), so a timing figure is the median of repeats with their min and
max. bench.json is merged from partial runs (``python -m bench bench_filters``), so every figure
carries when, at which commit and under which load it was measured: a reader sees which
figures are stale.

A bench module's ``run()`` returns ``{name: Figure | value}``: a ``Figure`` for a timing
(seconds, throughputs, speedups, step latencies), a plain value (count, cost, note) for a
figure recorded once.
"""

from __future__ import annotations

import json
import math
import os
import statistics
import subprocess
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

REPEATS = 3
REPO = Path(__file__).resolve().parents[1]
UNKNOWN = "unknown"
# what `python -m bench` itself writes: a rerun after an uncommitted bench.json is not "dirty"
OWN_OUTPUTS = ("reports/bench.json", "reports/tuning_benchmark.png")
# the order of an entry's keys in bench.json: the figure first, then where it comes from
KEYS = ("value", "min", "max", "repeats", "measured_at", "commit", "dirty", "load_1min")


def load_1min() -> float:
    return os.getloadavg()[0]


@dataclass(frozen=True)
class Figure:
    """A timing figure: the median of its per-repeat samples. ``load_1min`` is the highest
    1-minute load average seen before a repeat (None: not sampled, the bench run's own)."""

    value: float
    samples: tuple[float, ...]
    load_1min: float | None = None

    @classmethod
    def of(cls, samples: Iterable[float], load: float | None = None) -> Figure:
        values = tuple(float(s) for s in samples)
        if not values:
            raise ValueError("a figure needs at least one sample")
        return cls(statistics.median(values), values, load)

    @property
    def min(self) -> float:
        return min(self.samples)

    @property
    def max(self) -> float:
        return max(self.samples)

    @property
    def repeats(self) -> int:
        return len(self.samples)

    def map(self, fn: Callable[[float], float]) -> Figure:
        """The figure of fn(sample) per repeat (a unit change, a throughput from seconds): the
        median of the mapped samples, so a decreasing fn still gets its min and max right."""
        return Figure.of((fn(s) for s in self.samples), self.load_1min)


def ratio(a: Figure, b: Figure) -> Figure:
    """a / b per repeat, then the median: a speedup against a baseline timed in the same
    repeat, so that a change in the machine's other load hits both sides of each ratio."""
    if a.repeats != b.repeats:
        raise ValueError(f"ratio of {a.repeats} against {b.repeats} repeats")
    loads = [x for x in (a.load_1min, b.load_1min) if x is not None]
    return Figure.of(
        (x / y for x, y in zip(a.samples, b.samples, strict=True)), max(loads, default=None)
    )


def repeat(
    fn: Callable[[], Mapping[str, float]],
    repeats: int,
    load: Callable[[], float] = load_1min,
) -> dict[str, Figure]:
    """Run ``fn`` ``repeats`` times; each call returns its samples by name (several timings
    interleaved in one repeat, e.g. one and two threads); one Figure per name."""
    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, not {repeats}")
    samples: dict[str, list[float]] = {}
    loads = []
    for _ in range(repeats):
        loads.append(load())
        for name, value in fn().items():
            samples.setdefault(name, []).append(value)
    return {name: Figure.of(values, max(loads)) for name, values in samples.items()}


def timed(
    fn: Callable[[], object],
    repeats: int,
    clock: Callable[[], float] = time.perf_counter,
    load: Callable[[], float] = load_1min,
) -> Figure:
    """Wall seconds of ``fn()``, median of ``repeats`` calls with their min and max."""

    def once() -> dict[str, float]:
        start = clock()
        fn()
        return {"s": clock() - start}

    return repeat(once, repeats, load)["s"]


def git_state(repo: Path = REPO) -> tuple[str, bool | None]:
    """(short commit, dirty) of the checkout: dirty when a tracked file other than the bench's
    own outputs differs from the commit. ("unknown", None) outside a git checkout."""
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            cwd=repo,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        status = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no", "--", "."]
            + [f":(exclude){p}" for p in OWN_OUTPUTS],
            cwd=repo,
            capture_output=True,
            text=True,
            check=True,
        ).stdout
    except (OSError, subprocess.CalledProcessError):
        return UNKNOWN, None
    return commit, bool(status.strip())


def utc_now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def _sig(x: float) -> float:
    """A timing to 4 significant digits: its repeats spread far wider than that, and a person
    reads 127.4 more easily than 127.42376800088095."""
    return float(f"{x:.4g}") if math.isfinite(x) else x


def entry(
    figure: Any, measured_at: str, commit: str, dirty: bool | None, load: float | None
) -> dict[str, Any]:
    """One bench.json entry: a Figure's median, min, max (4 significant digits) and repeats,
    or a plain value recorded once (no min, max, repeats; as it came), with its provenance.
    ``load`` stands in where the Figure sampled none."""
    out: dict[str, Any]
    if isinstance(figure, Figure):
        out = {k: _sig(getattr(figure, k)) for k in ("value", "min", "max")}
        out["repeats"] = figure.repeats
        load = figure.load_1min if figure.load_1min is not None else load
    else:
        out = {"value": figure}
    out |= {"measured_at": measured_at, "commit": commit, "dirty": dirty}
    if load is not None:
        out["load_1min"] = round(load, 2)
    return out


def is_entry(value: Any) -> bool:
    return isinstance(value, dict) and "value" in value and "commit" in value


def legacy(value: Any) -> dict[str, Any]:
    """A figure written before bench.json had provenance: nobody recorded when or at which
    commit it was measured, so it says so instead of borrowing the current one."""
    return {"value": value, "measured_at": UNKNOWN, "commit": UNKNOWN}


def merge(old: Mapping[str, Any], new: Mapping[str, dict[str, Any]]) -> dict[str, Any]:
    """bench.json after a run: the new entries replace theirs, every other figure is kept with
    its own provenance (an old flat figure becomes a legacy entry)."""
    merged = {k: (v if is_entry(v) else legacy(v)) for k, v in old.items()}
    merged.update(new)
    return dict(sorted(merged.items()))


def drop_legacy(figures: Mapping[str, Any]) -> tuple[dict[str, Any], list[str]]:
    """bench.json less its legacy figures (no record of when or at which commit they were
    measured), and their names: after every default module has run, a legacy figure left is
    one that no module measures any more."""
    legacy_names = [k for k, v in figures.items() if not is_entry(v) or v["commit"] == UNKNOWN]
    return {k: v for k, v in figures.items() if k not in legacy_names}, legacy_names


def _ordered(e: Mapping[str, Any]) -> dict[str, Any]:
    return {k: e[k] for k in KEYS if k in e} | {k: v for k, v in e.items() if k not in KEYS}


def dumps(figures: Mapping[str, Mapping[str, Any]]) -> str:
    """bench.json's text: one figure a line (its value first), so a person reads a figure and
    its provenance together, and a partial rerun's diff touches only its own figures' lines."""
    lines = [f"  {json.dumps(k)}: {json.dumps(_ordered(v))}" for k, v in figures.items()]
    return "{\n" + ",\n".join(lines) + "\n}\n"


def plain(figures: Mapping[str, Any]) -> dict[str, Any]:
    """A run's figures as JSON-able values (a Figure: median, min, max, repeats) for a bench
    module's own ``__main__``."""
    return {
        k: (
            {"value": v.value, "min": v.min, "max": v.max, "repeats": v.repeats}
            if isinstance(v, Figure)
            else v
        )
        for k, v in figures.items()
    }
