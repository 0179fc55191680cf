"""findings.md's statement of what its numbers rest on (`budget_lines`): the data, the search
budget and seeds, the test sets' sizes, and whether a wall-clock cap fired (`wall_clock_caps`).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any


def wall_clock_caps(models_dir: str | Path, names: Sequence[str]) -> dict[str, list[str]]:
    """Per network or hybrid of `names` under `models_dir` (both protocols' folders), the
    wall-clock safety caps that stopped its search or its seeds, as the specs of its networks
    record them (pipeline.tuning.search.WALL_CLOCK_CAPPED); only those where one fired."""
    out: dict[str, list[str]] = {}
    root = Path(models_dir)
    for name in names:
        for suffix, base in (("", root), (" (causal)", root / "causal")):
            for folder in (base / "networks" / name, base / "hybrids" / name):
                caps = [
                    cap
                    for spec in sorted(folder.rglob("spec.json"))
                    if folder.is_dir()
                    for cap in json.loads(spec.read_text())
                    .get("training", {})
                    .get("wall_clock_capped")
                    or []
                ]
                if caps:
                    out[f"{name}{suffix}"] = sorted(set(caps))
    return out


def budget_lines(
    params: Mapping[str, Any],
    n_test: int,
    n_powered: int,
    capped: Mapping[str, Sequence[str]] | None = None,
) -> tuple[str, ...]:
    """findings.md's statement of what its numbers rest on: the data source, the search
    budget and seeds, the test set sizes (params: the whole params.yaml)."""
    data = params.get("data") or {}
    simulated = list(data.get("simulate") or [])
    source = (
        f"simulated campaign(s) {', '.join(simulated)} (pipeline/sim), read from {data.get('log_dir')}"
        if simulated
        else f"the logs in {data.get('log_dir')}"
    )
    search = params.get("search") or {}
    budget = (search.get("budgets") or {}).get(search.get("budget")) or {}
    kinds = [
        f"{kind} {b.get('n_trials')} trials"
        + (f" or {b['timeout_s']:g} s" if b.get("timeout_s") else "")
        + f", the champion retrained with {b.get('seeds')} seeds"
        for kind, b in budget.items()
        if isinstance(b, dict)
    ]
    causal_seeds = (params.get("causal") or {}).get("seeds")
    lines = [
        f"data: {source}",
        f"network search budget: '{search.get('budget')}' (params.yaml search.budgets)"
        + (f": {'; '.join(kinds)}" if kinds else ""),
        "deployable (causal) protocol: each champion configuration retrained on causally "
        "low-passed inputs with "
        + (f"{causal_seeds} seeds" if causal_seeds else "as many seeds as its search")
        + " (params.yaml causal.seeds), the best on val shipped",
        f"seed: {params.get('seed')}",
        f"test set: {n_test} manoeuvres"
        + (f"; powered test campaign: {n_powered} manoeuvres" if n_powered else ""),
        "reproducibility: "
        + (
            "NOT reproducible on another machine, a wall-clock cap ended "
            + "; ".join(f"{name}: {', '.join(caps)}" for name, caps in sorted(capped.items()))
            if capped
            else "every budget ran on its counts alone (no wall-clock cap fired), so the same "
            "commit and params give these numbers on any x86-64-v3 machine (README)"
        ),
    ]
    return tuple(lines)
