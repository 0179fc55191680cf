"""The paper's configuration in the search's parameter names, the check that a search space
(params.yaml search.space, settings.SearchSpace) holds it, what a trial samples from the
space, and how a trial's parameters become a NetworkSpec and a TrainConfig."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import optuna

from pipeline.estimators.networks import (
    PAPER_DROPOUT,
    PAPER_HIDDEN,
    PAPER_WINDOW,
    NetworkSpec,
    variant,
)
from pipeline.estimators.training import PAPER_FFNN, PAPER_LSTM, TrainConfig
from pipeline.tuning.search.settings import SearchBudget, SearchSpace

# the paper trial's sequence-mode training (the paper has none): the spec's default chunk and
# the space's smallest batch, 5 lanes of it per step: the most optimiser steps for the budget's
# targets per epoch (2048 gave 5 steps an epoch of 10k targets), closest to the paper's 256
PAPER_SEQUENCE = {"chunk_len": 200, "seq_batch_size": 1024}


def paper_params(name: str, lstm_mode: str = "window") -> dict[str, Any]:
    """The paper's configuration of `name` in the search's parameter names; an LSTM in
    `lstm_mode` (the paper's is window; sequence trains the same network statefully)."""
    hidden = PAPER_HIDDEN[name]
    base = PAPER_FFNN if variant(name).kind == "ffnn" else PAPER_LSTM
    params: dict[str, Any] = {"n_layers": len(hidden)}
    params.update({f"units_l{i}": units for i, units in enumerate(hidden)})
    params.update({"dropout": PAPER_DROPOUT, "lr": base.lr, "antisymmetric": False})
    if variant(name).kind == "lstm" and lstm_mode == "sequence":
        return {**params, "lstm_mode": "sequence", **PAPER_SEQUENCE}
    if variant(name).kind == "lstm":
        params.update(lstm_mode="window", window=PAPER_WINDOW)
    params["batch_size"] = base.batch_size
    return params


def check_space(name: str, space: SearchSpace, lstm_mode: str = "window") -> None:
    """The paper's trial (an LSTM's in `lstm_mode`) must be inside the space, or enqueueing
    it would sample elsewhere."""
    p = paper_params(name, lstm_mode)
    inside = (
        1 <= p["n_layers"] <= space.max_layers
        and all(space.units[0] <= p[f"units_l{i}"] <= space.units[1] for i in range(p["n_layers"]))
        and space.dropout[0] <= p["dropout"] <= space.dropout[1]
        and space.lr[0] <= p["lr"] <= space.lr[1]
        and ("batch_size" not in p or p["batch_size"] in space.batch_sizes)
        and p["antisymmetric"] in space.antisymmetric
        and ("lstm_mode" not in p or p["lstm_mode"] in space.lstm_modes)
        and ("window" not in p or p["window"] in space.windows)
        and ("chunk_len" not in p or p["chunk_len"] in space.chunk_lens)
        and ("seq_batch_size" not in p or p["seq_batch_size"] in space.seq_batch_sizes)
    )
    if not inside:
        raise ValueError(f"search space for '{name}' excludes the paper's configuration {p}")


def suggest(trial: optuna.Trial, name: str, space: SearchSpace) -> dict[str, Any]:
    params: dict[str, Any] = {"n_layers": trial.suggest_int("n_layers", 1, space.max_layers)}
    for i in range(params["n_layers"]):
        params[f"units_l{i}"] = trial.suggest_int(f"units_l{i}", *space.units, log=True)
    params["dropout"] = trial.suggest_float("dropout", *space.dropout)
    params["lr"] = trial.suggest_float("lr", *space.lr, log=True)
    params["antisymmetric"] = trial.suggest_categorical("antisymmetric", list(space.antisymmetric))
    mode = "window"
    if variant(name).kind == "lstm":
        mode = params["lstm_mode"] = trial.suggest_categorical("lstm_mode", list(space.lstm_modes))
    if mode == "sequence":
        # its own names: a categorical keeps one set of choices per name in a study
        params["chunk_len"] = trial.suggest_categorical("chunk_len", list(space.chunk_lens))
        params["seq_batch_size"] = trial.suggest_categorical(
            "seq_batch_size", list(space.seq_batch_sizes)
        )
    else:
        if variant(name).kind == "lstm":
            params["window"] = trial.suggest_categorical("window", list(space.windows))
        params["batch_size"] = trial.suggest_categorical("batch_size", list(space.batch_sizes))
    return params


def trial_config(
    base: NetworkSpec, params: dict[str, Any], budget: SearchBudget, seed: int
) -> tuple[NetworkSpec, TrainConfig]:
    """The network spec and training config of one trial's parameters."""
    hidden = [int(params[f"units_l{i}"]) for i in range(int(params["n_layers"]))]
    spec = replace(
        base,
        hidden=hidden,
        dropout=float(params["dropout"]),
        window=int(params.get("window", 1)),
        training={},
        # networks.NetworkSpec's training/prior fields, where the trial searches them
        **{
            k: params[k]
            for k in ("lstm_mode", "chunk_len", "warmup", "antisymmetric")
            if k in params
        },
    )
    if spec.kind == "lstm" and "lstm_mode" not in params:  # a study from before the modes
        spec = replace(spec, lstm_mode="window")
    paper = PAPER_FFNN if base.kind == "ffnn" else PAPER_LSTM
    config = replace(
        paper,
        lr=float(params["lr"]),
        # a sequence LSTM's batch: about this many targets per optimiser step
        batch_size=int(params.get("seq_batch_size") or params["batch_size"]),
        patience=budget.patience or paper.patience,
        max_epochs=budget.max_epochs,
        epoch_samples=budget.epoch_samples,
        seed=seed,
    )
    return spec, config
