"""A search's tensors (Samples): the base spec fitted on the training frames and the training
and validation sample sets, built once per antisymmetric flag and shared by the trials and
the champion's seeds."""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import pandas as pd
import torch

from pipeline.estimators.networks import NetworkSpec, paper_spec, variant
from pipeline.estimators.sample_sets import SampleSet, build_samples, fit_spec
from pipeline.signal import LowPass
from pipeline.tuning.search.settings import SearchBudget, SearchSpace

log = logging.getLogger(__name__)

# a sequence LSTM's per-epoch validation with val_stride > 1 runs the manoeuvres in pieces of
# this many samples, each from a zero state 2 s earlier (SampleSet.pieces): the longest
# validation manoeuvre (86 s) made one validation ~70 % of a sequence trial's epoch. It runs
# every row (a scored sample needs the rows before it), so it costs 0.2-0.5 s on the default
# data whatever the stride; scoring one piece in k instead (tried) was 4x cheaper but missed
# the short events that make the errors: val MSE 0.03 against 0.14 over every row (issue 14)
VAL_PIECE = 1000
VAL_BURN_IN = 200


@dataclass
class Samples:
    """A search's tensors: per antisymmetric flag, the base spec (normalisation fitted on
    train; mirror-consistent for the antisymmetric network) and the train and val sets. The
    antisymmetric ones are built on first use."""

    frames: tuple[Sequence[pd.DataFrame], Sequence[pd.DataFrame]]
    lowpass: LowPass
    val_stride: int
    max_window: int
    device: torch.device | str
    name: str
    built: dict[bool, tuple[NetworkSpec, SampleSet, SampleSet]] = field(default_factory=dict)

    def get(self, antisymmetric: bool = False) -> tuple[NetworkSpec, SampleSet, SampleSet]:
        if antisymmetric not in self.built:
            train_frames, val_frames = self.frames
            spec = replace(paper_spec(self.name, self.lowpass), antisymmetric=antisymmetric)
            base = fit_spec(spec, train_frames)
            train = build_samples(train_frames, base, self.max_window).to(self.device)
            val = build_samples(val_frames, base, self.max_window).strided(self.val_stride)
            if self.val_stride > 1 and base.kind == "lstm":
                val = val.pieces(VAL_PIECE, VAL_BURN_IN)  # a window model ignores them
            self.built[antisymmetric] = (base, train, val.to(self.device))
            log.info(
                "%s: %d training samples, %d validation samples%s",
                self.name,
                len(train),
                len(self.built[antisymmetric][2]),
                " (mirror-consistent normalisation)" if antisymmetric else "",
            )
        return self.built[antisymmetric]


def prepare_samples(
    name: str,
    train_frames: Sequence[pd.DataFrame],
    val_frames: Sequence[pd.DataFrame],
    lowpass: LowPass,
    budget: SearchBudget,
    space: SearchSpace,
    device: torch.device | str,
) -> Samples:
    max_window = max(space.windows) if variant(name).kind == "lstm" else 1
    samples = Samples(
        (train_frames, val_frames), lowpass, budget.val_stride, max_window, device, name
    )
    samples.get(False)
    return samples
