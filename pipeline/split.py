"""Split by manoeuvre, never by sample, stratified by manoeuvre type and ESC setting.

Per type, the test and validation counts are the rounded shares of that type's manoeuvres, so a
type mix of about ten times the paper's test composition reproduces that composition exactly.
Within a type, the ESC-on and ESC-off runs are interleaved before drawing, so each subset gets
both settings in proportion. The segments that clean cut from one manoeuvre at its holes are
drawn as that one manoeuvre (pipeline.clean.segment_origin) and land in one subset together.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from pipeline.clean import segment_origin
from pipeline.schema import POWERED_TEST
from pipeline.settings import SettingsError


@dataclass(frozen=True)
class SplitConfig:
    """The subsets' shares of each type's manoeuvres; params.yaml `split:` (read with
    pipeline.settings.from_params)."""

    train: float
    val: float
    test: float

    def __post_init__(self) -> None:
        if (
            min(self.train, self.val, self.test) < 0
            or abs(self.train + self.val + self.test - 1) > 1e-9
        ):
            raise SettingsError(f"split fractions must be non-negative and sum to 1: {self}")


def _round_half_up(x: float) -> int:
    return int(np.floor(x + 0.5))


def _esc_stratum(value: object) -> str:
    """The ESC stratum of a manifest value; a missing setting (None or NaN) is a stratum of its
    own, not dropped (pandas' groupby drops NaN keys)."""
    return "None" if pd.isna(value) else str(bool(value))


def _counts(n: int, cfg: SplitConfig) -> tuple[int, int]:
    """Test and validation counts of a type with n manoeuvres: the rounded shares."""
    n_test = _round_half_up(cfg.test * n)
    n_val = _round_half_up(cfg.val * n)
    if n >= 3 and cfg.train > 0:
        # a type with few runs still trains on at least one
        n_val = min(n_val, n - n_test - 1)
    return n_test, n_val


def _fill_empty_subsets(plan: list[list], cfg: SplitConfig) -> None:
    """A small campaign (each type's share rounding to zero) still gets a validation and a test
    manoeuvre wherever its fractions ask for them: one moves from the largest training part, so
    long as that leaves training one. In place on [order, n_test, n_val] entries."""
    for index, fraction in ((1, cfg.test), (2, cfg.val)):
        if fraction <= 0 or any(entry[index] for entry in plan):
            continue
        entry = max(plan, key=lambda e: len(e[0]) - e[1] - e[2])
        if len(entry[0]) - entry[1] - entry[2] >= 2:
            entry[index] += 1


def split_manoeuvres(manifest: pd.DataFrame, cfg: SplitConfig, seed: int) -> dict[str, list[str]]:
    """{"train", "val", "test"}: sorted manoeuvre ids, disjoint, covering the manifest; and
    "powered_test" when the manifest marks some manoeuvres as that set (held out whole, for
    evaluate only: they are taken out before the draw, so the other subsets are what the
    manifest without them gives)."""
    held_out = (
        manifest["set"].fillna("").eq(POWERED_TEST)
        if "set" in manifest.columns
        else pd.Series(False, index=manifest.index)
    )
    powered = sorted(manifest.loc[held_out, "manoeuvre_id"])
    manifest = manifest.loc[~held_out]
    # one row per manoeuvre: a split one's segments are drawn together as their origin
    origin = manifest["manoeuvre_id"].map(segment_origin)
    segments = manifest["manoeuvre_id"].groupby(origin, sort=False).agg(list).to_dict()
    manifest = manifest.loc[~origin.duplicated()].assign(manoeuvre_id=origin[~origin.duplicated()])
    rng = np.random.default_rng(seed)
    plan: list[list] = []  # per type: [order, n_test, n_val]
    manifest = manifest.sort_values("manoeuvre_id")
    for _, group in manifest.groupby("type", sort=True, dropna=False):
        strata = []
        for _, esc_group in group.groupby(group["esc"].map(_esc_stratum), sort=True):
            ids = list(esc_group["manoeuvre_id"])
            rng.shuffle(ids)
            strata.append(ids)
        # interleave the ESC strata, longest first, so any prefix is balanced
        strata.sort(key=len, reverse=True)
        order = [ids[i] for i in range(max(map(len, strata))) for ids in strata if i < len(ids)]
        plan.append([order, *_counts(len(order), cfg)])
    _fill_empty_subsets(plan, cfg)
    out: dict[str, list[str]] = {"train": [], "val": [], "test": []}
    for order, n_test, n_val in plan:
        for subset, ids in (
            ("test", order[:n_test]),
            ("val", order[n_test : n_test + n_val]),
            ("train", order[n_test + n_val :]),
        ):
            out[subset] += [segment for i in ids for segment in segments[i]]
    split = {k: sorted(v) for k, v in out.items()}
    if powered:
        split[POWERED_TEST] = powered
    return split
