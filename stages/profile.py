"""Apply a params profile: `python -m stages.profile tiny` deep-merges profiles/tiny.yaml over
params.yaml (in place), so `dvc repro` then runs that profile and dvc.lock records it."""

from __future__ import annotations

import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

from stages.common import PARAMS_FILE, load_params


def deep_merge(base: Mapping[str, Any], override: Mapping[str, Any]) -> dict[str, Any]:
    """A mapping override replaces leaves and merges sub-mappings; a type_mix-like mapping is
    replaced whole when the override gives one (a profile's mix is the whole mix)."""
    out = dict(base)
    for key, value in override.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping) and key != "type_mix":
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = value
    return out


def apply_profile(name_or_path: str, params_file: Path = PARAMS_FILE) -> dict[str, Any]:
    path = Path(name_or_path)
    if not path.exists():
        path = Path("profiles") / f"{name_or_path}.yaml"
    merged = deep_merge(load_params(params_file), yaml.safe_load(path.read_text()) or {})
    params_file.write_text(yaml.safe_dump(merged, sort_keys=False))
    return merged


if __name__ == "__main__":
    apply_profile(sys.argv[1])
