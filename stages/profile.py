"""Apply a params profile: `python -m stages.profile tiny` deep-merges profiles/tiny.yaml over
params.yaml (in place), so `dvc repro` then runs that profile and dvc.lock records it."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import yaml

from stages.common import PARAMS_FILE, deep_merge, load_params


def apply_profile(name_or_path: str, params_file: Path = PARAMS_FILE) -> dict[str, Any]:
    path = Path(name_or_path)
    if not path.exists():
        path = Path("profiles") / f"{name_or_path}.yaml"
    merged = deep_merge(load_params(params_file), yaml.safe_load(path.read_text()), ("type_mix",))
    params_file.write_text(yaml.safe_dump(merged, sort_keys=False))
    return merged


if __name__ == "__main__":
    apply_profile(sys.argv[1])
