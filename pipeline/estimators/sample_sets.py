"""The training data of the sideslip networks as tensors, and the batches cut from them.

All manoeuvres of a subset live in one tensor. Each manoeuvre is padded at its start with
``max_window - 1`` copies of its first sample (what ``predict`` does on a new log), so the
window ending at any sample is a slice of that tensor that never crosses into the previous
manoeuvre. A batch of windows is one gather from ``x.unfold(0, window, 1)``, a strided view:
no per-sample Python, no DataLoader. A sequence LSTM's epoch is a chunk plan (``plan_chunks``):
whole manoeuvres laid into parallel lanes and cut into chunks.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd
import torch

from pipeline.estimators.networks import NetworkSpec, fit_normalisation, frame_inputs, normalise
from pipeline.schema import REFERENCE


@dataclass
class SampleSet:
    """One subset's samples as tensors: padded inputs, standardised targets, window ends."""

    x: torch.Tensor  # (rows incl. padding, F) normalised inputs
    y: torch.Tensor  # (n,) standardised beta
    ends: torch.Tensor  # (n,) row of x holding each sample (its window's last row)
    max_window: int
    window: int = 1
    # (M, 2) first and end row of x of each manoeuvre's own samples (no padding): what the
    # sequence mode runs through; kept by strided(), which only thins the scored samples.
    # (K, 3) after pieces(): (row the run starts from, first row written, end row)
    segments: torch.Tensor | None = None

    def __len__(self) -> int:
        return int(self.y.numel())

    def with_window(self, window: int) -> SampleSet:
        if not 1 <= window <= self.max_window:
            raise ValueError(f"window {window} outside 1..{self.max_window} of this sample set")
        return SampleSet(self.x, self.y, self.ends, self.max_window, window, self.segments)

    def strided(self, stride: int) -> SampleSet:
        """Every stride-th sample (a cheaper, deterministic validation loss)."""
        if stride <= 1:
            return self
        keep = slice(None, None, stride)
        return SampleSet(
            self.x, self.y[keep], self.ends[keep], self.max_window, self.window, self.segments
        )

    def pieces(self, length: int, burn_in: int) -> SampleSet:
        """The sequence mode's runs cut into pieces of `length` rows, each started `burn_in`
        rows early from a zero state (the manoeuvre's first piece at its start), only its own
        rows written: the steps run in sequence drop from the longest manoeuvre (8649 rows
        in the simulated set) to length + burn_in, at the price of the state forgetting
        everything older than burn_in rows (a cheaper, approximate validation loss)."""
        if self.segments is None or self.segments.shape[1] != 2:
            raise ValueError("pieces() needs a sample set's whole-manoeuvre segments")
        rows = []
        for first, end in self.segments.tolist():
            for start in range(first, end, length):
                rows.append((max(first, start - burn_in), start, min(end, start + length)))
        table = torch.tensor(rows, dtype=torch.int64, device=self.segments.device)
        return SampleSet(self.x, self.y, self.ends, self.max_window, self.window, table)

    def inputs(self, index: torch.Tensor) -> torch.Tensor:
        """(B, F) rows for window 1, else (B, window, F) windows, gathered in one indexing op."""
        rows = self.ends[index]
        if self.window == 1:
            return self.x[rows]
        view = self.x.unfold(0, self.window, 1)  # (rows - window + 1, F, window), no copy
        return view[rows - (self.window - 1)].transpose(1, 2)

    def to(self, device: torch.device | str) -> SampleSet:
        return SampleSet(
            self.x.to(device),
            self.y.to(device),
            self.ends.to(device),
            self.max_window,
            self.window,
            None if self.segments is None else self.segments.to(device),
        )


def build_samples(
    frames: Sequence[pd.DataFrame],
    spec: NetworkSpec,
    max_window: int | None = None,
    sources: Sequence[str] | None = None,
) -> SampleSet:
    """Tensors of low-passed frames, normalised with the spec's (training) ranges."""
    max_window = max(max_window or spec.window, spec.window)
    pad = max_window - 1
    xs, ys, ends, segments = [], [], [], []
    offset = 0
    for k, frame in enumerate(frames):
        source = sources[k] if sources else f"manoeuvre {k}"
        x = normalise(frame_inputs(frame, spec.inputs, source), spec)
        beta = frame[REFERENCE].to_numpy(dtype=np.float64)
        if np.isnan(beta).any():
            raise ValueError(f"{source}: beta has NaN samples; the split must be cleaned")
        if pad:
            x = np.concatenate([np.repeat(x[:1], pad, axis=0), x])
        xs.append(x)
        ys.append(((beta - spec.y_mean) / spec.y_std).astype(np.float32))
        ends.append(offset + pad + np.arange(len(beta)))
        segments.append((offset + pad, offset + len(x)))
        offset += len(x)
    return SampleSet(
        torch.from_numpy(np.concatenate(xs)),
        torch.from_numpy(np.concatenate(ys)),
        torch.from_numpy(np.concatenate(ends)),
        max_window,
        spec.window,
        torch.tensor(segments, dtype=torch.int64).reshape(-1, 2),
    )


def fit_spec(spec: NetworkSpec, train_frames: Sequence[pd.DataFrame]) -> NetworkSpec:
    """A copy of `spec` with the normalisation fitted on the training frames only."""
    x_min, x_max, y_mean, y_std = fit_normalisation(
        train_frames, spec.inputs, mirror=spec.antisymmetric
    )
    out = copy.deepcopy(spec)
    out.x_min, out.x_max, out.y_mean, out.y_std = x_min, x_max, y_mean, y_std
    return out


@dataclass
class ChunkPlan:
    """One epoch of sequence training: T optimiser steps over `lanes` parallel streams of
    chunk_len rows each. A lane runs through whole manoeuvres one after the other, carrying
    its (h, c) from chunk to chunk (truncated BPTT) and resetting it where a manoeuvre starts
    (`fresh`), so no chunk crosses manoeuvres; `mask` marks the rows that carry a loss: real
    samples at least `warmup` samples after the state's reset."""

    rows: torch.Tensor  # (T, lanes, chunk_len) rows of x
    mask: torch.Tensor  # (T, lanes, chunk_len) bool
    fresh: torch.Tensor  # (T, lanes) bool

    @property
    def targets(self) -> torch.Tensor:
        return self.mask.sum(dim=(1, 2))


def lanes_for(batch_size: int, chunk_len: int) -> int:
    """Parallel streams of a sequence batch: about batch_size targets per optimiser step."""
    return max(1, int(round(batch_size / chunk_len)))


def plan_chunks(
    segments: torch.Tensor, chunk_len: int, warmup: int, lanes: int, generator: torch.Generator
) -> ChunkPlan:
    """Manoeuvres in a seeded random order, each to the least-filled lane, cut into chunks."""
    seg = segments.cpu().numpy()
    order = torch.randperm(len(seg), generator=generator).numpy()
    lane_chunks: list[list[tuple[int, int, int, int]]] = [[] for _ in range(lanes)]
    for m in order:
        first, end = int(seg[m, 0]), int(seg[m, 1])
        length = end - first
        lane = min(range(lanes), key=lambda k: len(lane_chunks[k]))
        for j in range(0, length, chunk_len):
            lane_chunks[lane].append((first + j, end, j, length))
    steps = max(len(c) for c in lane_chunks)
    # a dummy chunk (row 0, no loss, fresh) pads the shorter lanes
    table = np.zeros((steps, lanes, 4), dtype=np.int64)
    table[..., 1] = 1
    for lane, chunks in enumerate(lane_chunks):
        if chunks:
            table[: len(chunks), lane] = chunks
    start, end, pos0, length = (torch.from_numpy(table[..., i]) for i in range(4))
    ar = torch.arange(chunk_len)
    rows = torch.minimum(start[..., None] + ar, end[..., None] - 1)
    pos = pos0[..., None] + ar
    mask = (pos < length[..., None]) & (pos >= warmup)
    return ChunkPlan(rows, mask, pos0 == 0)
