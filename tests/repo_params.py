"""The repository's params.yaml sections for tests that run a stage in a scratch folder.

Settings are read strictly (every key present, no unknown one), so a test takes the real
section and overrides only what it sizes down."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import yaml

REPO = Path(__file__).resolve().parents[1]


def repo_params() -> dict[str, Any]:
    return yaml.safe_load((REPO / "params.yaml").read_text())


def repo_section(section: str, **overrides: Any) -> dict[str, Any]:
    """A deep copy of params.yaml's `section` with top-level keys replaced by `overrides`."""
    return {**copy.deepcopy(repo_params()[section]), **overrides}
