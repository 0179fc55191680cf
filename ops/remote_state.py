"""Whether the DVC remote holds anything, for ops/retrain.sh: the pull is skipped only on an
empty remote (a first run against it), never because a pull failed.

    python ops/remote_state.py

prints one line, `<state> <detail>`, state one of `empty`, `data` (the remote holds files),
`none` (no default remote configured), and exits 0; or, when the remote cannot be listed (no
bucket, no access, no dvc-s3), prints why and exits 2. Any other exit is a crash of this
script, never a state.

The remote is the repository's default, opened through DVC with all of its config (endpoint,
region, profile, credentials), the way `dvc pull` opens it.
"""

from __future__ import annotations

import sys

UNREADABLE_EXIT = 2


def remote_state(root: str | None = None) -> tuple[str | None, str]:
    """The default remote's state ("empty", "data", "none"; None when it cannot be listed) and
    its URL or why it cannot be listed, for the DVC project at `root` (default: the one the
    working directory is in)."""
    from dvc.config import NoRemoteError
    from dvc.repo import Repo

    try:
        remote = Repo(root).cloud.get_remote()
    except NoRemoteError:
        return "none", "no default DVC remote"
    try:
        fs, path = remote.fs, remote.path
        url = fs.unstrip_protocol(path)
        if fs.exists(path):
            return ("data" if any(True for _ in fs.find(path)) else "empty"), url
        # an object store has no folders: an empty prefix does not exist. Its bucket (or the
        # local folder's parent) must list, or the remote is misconfigured, not empty.
        parent = fs.parent(path)
        if parent and parent != path:
            fs.ls(parent)
            return "empty", url
        return None, f"{url} does not exist"
    except Exception as err:  # whatever the storage says is the reason: the caller prints it
        return None, f"{type(err).__name__}: {err}"


if __name__ == "__main__":
    state, detail = remote_state()
    if state is None:
        print(detail)
        sys.exit(UNREADABLE_EXIT)
    print(state, detail)
