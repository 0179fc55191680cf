"""The torch process settings: deterministic kernels, the thread count, the device."""

from __future__ import annotations

import os

import torch


def configure_torch(threads: int | None = None, deterministic: bool = True) -> int:
    """Deterministic kernels and `threads` torch threads (None: the count the process has,
    which a stage sets from params.yaml `threads`); returns the thread count. Call once per
    process before training."""
    if threads is not None:
        torch.set_num_threads(int(threads))
    torch.use_deterministic_algorithms(deterministic, warn_only=True)
    if torch.cuda.is_available():
        torch.backends.cudnn.benchmark = False
        # cuBLAS needs a fixed workspace for deterministic GEMMs
        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
    return int(torch.get_num_threads())


def default_device() -> torch.device:
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")
