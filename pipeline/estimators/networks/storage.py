"""A trained network's folder: spec.json and weights.pt (the state dict), written and read."""

from __future__ import annotations

import json
from pathlib import Path

import torch

from pipeline.estimators.catalogue import NOT_APPLICABLE_FILE, NotApplicableError
from pipeline.estimators.networks.inference import TrainedNetwork
from pipeline.estimators.networks.spec import NetworkSpec, build_module

SPEC_FILE = "spec.json"
WEIGHTS_FILE = "weights.pt"


def save_network(network: TrainedNetwork, path: str | Path) -> Path:
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu() for k, v in network.module.state_dict().items()}
    torch.save(state, path / WEIGHTS_FILE)
    save_spec(network.spec, path)
    return path


def save_spec(spec: NetworkSpec, path: str | Path) -> Path:
    """Write (or overwrite) only the spec.json of a network folder; the weights stay as they are."""
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    with (path / SPEC_FILE).open("w") as handle:
        json.dump(spec.to_dict(), handle, indent=2)
    return path / SPEC_FILE


def load_network(path: str | Path, device: str | torch.device = "cpu") -> TrainedNetwork:
    """A trained network from its folder (spec.json + weights.pt)."""
    path = Path(path)
    spec_path = path / SPEC_FILE
    marker = path / NOT_APPLICABLE_FILE
    if marker.exists() and not spec_path.exists():
        reason = json.loads(marker.read_text()).get("not_applicable")
        raise NotApplicableError(f"{path}: this network was not trained: {reason}")
    if not spec_path.exists():
        raise FileNotFoundError(f"{spec_path}: not a trained network folder")
    with spec_path.open() as handle:
        spec = NetworkSpec.from_dict(json.load(handle))
    module = build_module(spec)
    module.load_state_dict(torch.load(path / WEIGHTS_FILE, map_location="cpu", weights_only=True))
    return TrainedNetwork(spec, module.to(device))
