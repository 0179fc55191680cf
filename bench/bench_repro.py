"""repro_max_kpi_diff_deg: do two `make run`s from fresh clones give the same KPIs?

    git clone REPO /tmp/a && make -C /tmp/a run
    git clone REPO /tmp/b && make -C /tmp/b run
    python -m bench bench_repro --a /tmp/a --b /tmp/b

Not in the default `python -m bench` set: it needs the two finished clones.

Figures (recorded once: a comparison, not a timing):
- ``repro_max_kpi_diff_deg``: the largest absolute difference (deg) between the two clones over
  every number of their KPI reports (KPI_FILES: every estimator's RMSE and ME, all and
  non-linear, of both protocols, the powered test set and every searched network's seeds, where
  a clone has the file); target 0. ``repro_max_kpi_diff_at`` names the KPI (None: all equal).
  A key in one clone and not the other (a missing estimator, file or seed) is an error that
  lists the difference: the runs did not compute the same things, so no difference is defined.
- ``repro_label_diffs``: the non-KPI values (a seed number) that differ ({} when none).
- ``repro_md5``: the md5 of each clone's HASHED reports and whether they are byte-identical.
- ``repro_clones``: each clone's folder, commit and dirty flag (measure.git_state).
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bench.measure import git_state

KPI_FILES = (
    "reports/metrics.json",
    "reports/causal_eval/metrics.json",
    "reports/metrics_powered.json",
    "reports/seeds.json",
)
HASHED = ("reports/metrics.json", "reports/findings.md", "reports/causal_eval/findings.md")
SHOWN = 20  # keys listed in a key-set error; the rest are counted


class KeyMismatch(ValueError):
    """The two clones' KPI reports do not have the same keys."""


@dataclass(frozen=True)
class KpiDiff:
    max_diff_deg: float
    at: str | None  # the key of the largest difference; None when every KPI is equal
    compared: int  # KPIs compared
    label_diffs: dict[str, tuple[Any, Any]]  # non-KPI leaves (seed numbers) that differ


def flatten(blob: Any, prefix: str) -> dict[str, Any]:
    """The leaves of a JSON document by path: {"reports/metrics.json:ekf/rmse": 0.18, ...}."""
    if isinstance(blob, Mapping):
        items = blob.items()
    elif isinstance(blob, list):
        items = enumerate(blob)
    else:
        return {prefix: blob}
    sep = ":" if ":" not in prefix else "/"
    out: dict[str, Any] = {}
    for key, value in items:
        out |= flatten(value, f"{prefix}{sep}{key}")
    return out


def read_kpis(root: Path) -> dict[str, Any]:
    """Every leaf of the KPI_FILES that exist under ``root``."""
    out: dict[str, Any] = {}
    for name in KPI_FILES:
        path = root / name
        if path.exists():
            out |= flatten(json.loads(path.read_text()), name)
    return out


def _abs_diff(x: float, y: float) -> float:
    if math.isnan(x) and math.isnan(y):
        return 0.0  # the same undefined KPI in both runs (e.g. no non-linear samples)
    if math.isnan(x) or math.isnan(y):
        return math.inf  # defined in one run only: not reproduced
    return abs(x - y)


def _listing(keys: set[str]) -> str:
    shown = sorted(keys)[:SHOWN]
    more = f" and {len(keys) - SHOWN} more" if len(keys) > SHOWN else ""
    return ", ".join(shown) + more


def kpi_diff(a: Mapping[str, Any], b: Mapping[str, Any]) -> KpiDiff:
    """The largest absolute difference between two flattened KPI sets. The floats are KPIs
    (deg); any other leaf (an int seed number, a string) is a label, compared for equality.
    Raises KeyMismatch, naming the keys, when the two sets have different keys."""
    only_a, only_b = set(a) - set(b), set(b) - set(a)
    if only_a or only_b:
        parts = [f"only in a ({len(only_a)}): {_listing(only_a)}" if only_a else ""]
        parts.append(f"only in b ({len(only_b)}): {_listing(only_b)}" if only_b else "")
        raise KeyMismatch("the KPI keys differ: " + "; ".join(p for p in parts if p))
    worst, at, compared = 0.0, None, 0
    labels: dict[str, tuple[Any, Any]] = {}
    for key in sorted(a):
        x, y = a[key], b[key]
        if isinstance(x, float) and isinstance(y, float):
            compared += 1
            diff = _abs_diff(x, y)
            if diff > worst:
                worst, at = diff, key
        elif x != y:
            labels[key] = (x, y)
    return KpiDiff(worst, at, compared, labels)


def md5(path: Path) -> str | None:
    return hashlib.md5(path.read_bytes()).hexdigest() if path.exists() else None


def compare(a: Path, b: Path) -> dict[str, Any]:
    """The figures of two finished clones (module docstring). Raises KeyMismatch."""
    diff = kpi_diff(read_kpis(a), read_kpis(b))
    if diff.compared == 0:
        raise FileNotFoundError(f"no KPI reports ({', '.join(KPI_FILES)}) under {a} and {b}")
    hashes = {}
    for name in HASHED:
        ha, hb = md5(a / name), md5(b / name)
        hashes[name] = {"a": ha, "b": hb, "identical": ha is not None and ha == hb}
    clones = {}
    for side, root in (("a", a), ("b", b)):
        commit, dirty = git_state(root)
        clones[side] = {"path": str(root.resolve()), "commit": commit, "dirty": dirty}
    figures: dict[str, Any] = {
        "repro_max_kpi_diff_deg": diff.max_diff_deg,
        "repro_max_kpi_diff_at": diff.at,
        "repro_kpis_compared": float(diff.compared),
        "repro_md5": hashes,
        "repro_clones": clones,
        # always written, empty when none: a merge would otherwise keep an older comparison's
        "repro_label_diffs": {k: list(v) for k, v in diff.label_diffs.items()},
    }
    return figures


def run(a: Path, b: Path) -> dict[str, Any]:
    return compare(Path(a), Path(b))
