"""The canonical dataset on disk: one Parquet file per manoeuvre plus a manifest."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable
from pathlib import Path

import pandas as pd

from pipeline.schema import (
    MANIFEST_COLUMNS,
    POWERED_TEST,
    TRUTH_COLUMNS,
    DataError,
    Manoeuvre,
    without_truth,
)

MANIFEST = "manifest.parquet"


def content_hash(frame: pd.DataFrame) -> str:
    """A digest of a manoeuvre's signals, independent of how the file was written. The
    simulator's truth is no signal: a manoeuvre hashes the same with or without it."""
    digest = hashlib.md5()
    for column in (c for c in frame.columns if c not in TRUTH_COLUMNS):
        digest.update(column.encode())
        digest.update(frame[column].to_numpy(dtype="float64").tobytes())
    return digest.hexdigest()


def write_dataset(
    out_dir: str | Path, manifest: pd.DataFrame, frames: dict[str, pd.DataFrame]
) -> None:
    """Write frames as <manoeuvre_id>.parquet and the manifest, replacing what was there."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for old in out.glob("*.parquet"):
        old.unlink()
    for manoeuvre_id, frame in frames.items():
        frame.to_parquet(out / f"{manoeuvre_id}.parquet", index=False)
    manifest = manifest.loc[:, [c for c in MANIFEST_COLUMNS if c in manifest.columns]]
    manifest.to_parquet(out / MANIFEST, index=False)


def read_manifest(data_dir: str | Path) -> pd.DataFrame:
    path = Path(data_dir) / MANIFEST
    if not path.exists():
        raise DataError(str(path), None, "manifest missing: run the stage that writes this folder")
    return pd.read_parquet(path)


def read_frames(
    data_dir: str | Path, ids: Iterable[str] | None = None, *, truth: bool = False
) -> dict[str, pd.DataFrame]:
    """The manoeuvres of a canonical folder, in manifest order, optionally only `ids`.

    The simulator's noise-free truth (schema.TRUTH_COLUMNS) comes only with `truth=True`,
    which the clean stage (to carry it) and evaluate (to score against it) ask for: every
    other reader, and so every estimator, tuning, training and calibration, never sees it."""
    data_dir = Path(data_dir)
    manifest = read_manifest(data_dir)
    wanted = list(manifest["manoeuvre_id"]) if ids is None else list(ids)
    known = set(manifest["manoeuvre_id"])
    missing = [i for i in wanted if i not in known]
    if missing:
        raise DataError(str(data_dir), None, f"manoeuvres not in the manifest: {missing[:5]}")
    frames = {i: pd.read_parquet(data_dir / f"{i}.parquet") for i in wanted}
    return frames if truth else {i: without_truth(f) for i, f in frames.items()}


def read_dataset(
    data_dir: str | Path, ids: Iterable[str] | None = None, *, truth: bool = False
) -> list[Manoeuvre]:
    """Manoeuvres with their metadata; the form estimators and evaluation consume (`truth`:
    as read_frames)."""
    manifest = read_manifest(data_dir).set_index("manoeuvre_id")
    frames = read_frames(data_dir, ids, truth=truth)
    out = []
    for manoeuvre_id, frame in frames.items():
        row = manifest.loc[manoeuvre_id]
        esc = None if pd.isna(row["esc"]) else bool(row["esc"])
        out.append(Manoeuvre(manoeuvre_id, str(row["type"]), esc, frame))
    return out


def read_split(path: str | Path) -> dict[str, list[str]]:
    """data/split.json: {"train": [...ids], "val": [...], "test": [...]}."""
    with Path(path).open() as handle:
        split = json.load(handle)
    for subset in ("train", "val", "test"):
        if subset not in split:
            raise DataError(str(path), None, f"subset '{subset}' missing")
    return {k: list(split[k]) for k in ("train", "val", "test")}


def read_powered_test(path: str | Path) -> list[str]:
    """data/split.json's held-out powered test set (empty when the campaign has none)."""
    with Path(path).open() as handle:
        return list(json.load(handle).get(POWERED_TEST, []))
