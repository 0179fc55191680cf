"""Split by manoeuvre, never by sample, stratified by manoeuvre type and ESC setting.

Per type, the test and validation counts are the rounded shares of that type's manoeuvres, so a
type mix of about ten times the paper's test composition reproduces that composition exactly.
Within a type, the ESC-on and ESC-off runs are interleaved before drawing, so each subset gets
both settings in proportion.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd


@dataclass(frozen=True)
class SplitConfig:
    train: float = 0.75
    val: float = 0.15
    test: float = 0.10

    def __post_init__(self) -> None:
        if (
            min(self.train, self.val, self.test) < 0
            or abs(self.train + self.val + self.test - 1) > 1e-9
        ):
            raise ValueError(f"split fractions must be non-negative and sum to 1: {self}")


def _round_half_up(x: float) -> int:
    return int(np.floor(x + 0.5))


def split_manoeuvres(manifest: pd.DataFrame, cfg: SplitConfig, seed: int) -> dict[str, list[str]]:
    """{"train", "val", "test"}: sorted manoeuvre ids, disjoint, covering the manifest."""
    rng = np.random.default_rng(seed)
    out: dict[str, list[str]] = {"train": [], "val": [], "test": []}
    for _, group in manifest.sort_values("manoeuvre_id").groupby("type", sort=True):
        strata = []
        for _, esc_group in group.groupby(group["esc"].astype(str), sort=True):
            ids = list(esc_group["manoeuvre_id"])
            rng.shuffle(ids)
            strata.append(ids)
        # interleave the ESC strata, longest first, so any prefix is balanced
        strata.sort(key=len, reverse=True)
        order = [ids[i] for i in range(max(map(len, strata))) for ids in strata if i < len(ids)]
        n = len(order)
        n_test = _round_half_up(cfg.test * n)
        n_val = _round_half_up(cfg.val * n)
        if n >= 3 and cfg.train > 0:
            # a type with few runs still trains on at least one
            n_val = min(n_val, n - n_test - 1)
        out["test"] += order[:n_test]
        out["val"] += order[n_test : n_test + n_val]
        out["train"] += order[n_test + n_val :]
    return {k: sorted(v) for k, v in out.items()}
