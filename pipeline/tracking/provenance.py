"""What a run records of the pipeline's state: stable digests of params and of files, the git
commit, and params as the dotted keys MLflow's params view shows well.
"""

from __future__ import annotations

import hashlib
import json
import subprocess
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any


def params_digest(params: Mapping[str, Any]) -> str:
    """A stable digest of a params mapping (key order does not matter)."""
    blob = json.dumps(params, sort_keys=True, default=str).encode()
    return hashlib.md5(blob).hexdigest()


def files_digest(paths: Iterable[str | Path]) -> str:
    """A digest of the content of files and folders (recursively, in sorted order)."""
    digest = hashlib.md5()
    for root in sorted(Path(p) for p in paths):
        files = sorted(root.rglob("*")) if root.is_dir() else [root]
        for path in files:
            if path.is_file():
                digest.update(str(path.relative_to(root.parent)).encode())
                with path.open("rb") as handle:
                    for chunk in iter(lambda: handle.read(1 << 20), b""):
                        digest.update(chunk)
    return digest.hexdigest()


def git_commit() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True, timeout=10
        )
        return out.stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def flatten(params: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested params as dotted keys, the form MLflow's params view shows well."""
    flat: dict[str, Any] = {}
    for key, value in params.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(flatten(value, f"{name}."))
        else:
            flat[name] = value
    return flat


def short_commit() -> str:
    return git_commit()[:7]


def settings_params(settings: Any, drop: Iterable[str] = ()) -> dict[str, Any]:
    """A settings dataclass as run params, without its `storage` (workers reach one database
    by different URLs, and a URL may hold a password, which has no place here) and `drop`."""
    from pipeline.settings import to_params

    skip = {"storage", *drop}
    return {k: v for k, v in to_params(settings).items() if k not in skip}
