"""Which stages a scheduled retrain has to run, told before anything is pulled (ops/retrain.sh).

    python ops/changed_stages.py

prints, one per line, the stages whose command, code, params or data source changed since
dvc.lock (`dvc status`), and exits 0; no line: nothing changed, the week has nothing to run.

A fresh runner holds no data, so `dvc status` reports every output and every input that another
stage writes as "deleted" or "not in cache", and a folder dep that holds several stages' outputs
(hybrid's models/filters) as "modified" (git keeps DVC's .gitignore in it): when none of the
outputs inside it is there, that is missing data too. Missing data is not a change and is not
counted. A real change shows where it starts (a modified code file or param, a refreshed data
source); the stages after it follow from the DAG. `always_changed` (log_results, which only
logs) is not counted either. `dvc repro --dry --allow-missing` cannot tell this on a fresh
clone: a stage whose dep is a folder holding several stages' outputs (hybrid's models/filters)
is not matched to them, so the dry run calls it changed and then fails hashing its missing
inputs.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterable, Mapping
from typing import Any

MISSING = ("deleted", "not in cache")


def _real(changes: Mapping[str, Any], missing: Callable[[str], bool]) -> bool:
    """A changed-deps or changed-outs entry that is more than missing data: a param's change
    is a mapping of the params that changed, a file's a word."""
    return any(
        isinstance(state, Mapping) or (state not in MISSING and not missing(path))
        for path, state in changes.items()
    )


def changed_stages(
    status: Mapping[str, Iterable[Any]], missing: Callable[[str], bool] = lambda path: False
) -> list[str]:
    """The stages of a `dvc status` result (Repo.status()) with a real change; `missing(path)`
    says whether a "modified" folder is only other stages' outputs that are not there."""
    out = []
    for stage, entries in status.items():
        for entry in entries:
            if entry == "always changed":
                continue
            if isinstance(entry, str) or any(
                key == "changed command" or (isinstance(value, Mapping) and _real(value, missing))
                for key, value in entry.items()
            ):
                out.append(stage)
                break
    return out


def outputs_missing(outs: Iterable[str], exists: Callable[[str], bool]) -> Callable[[str], bool]:
    """missing(path): `path` holds stage outputs (`outs`, paths relative to the project) and
    none of them exists."""
    outs = [str(o).rstrip("/") for o in outs]

    def missing(path: str) -> bool:
        inside = [o for o in outs if o.startswith(path.rstrip("/") + "/")]
        return bool(inside) and not any(exists(o) for o in inside)

    return missing


if __name__ == "__main__":
    import os

    from dvc.repo import Repo

    repo = Repo()
    outs = [os.path.relpath(out.fs_path, repo.root_dir) for out in repo.index.outs]
    print("\n".join(changed_stages(repo.status(), outputs_missing(outs, os.path.exists))))
    sys.exit(0)
