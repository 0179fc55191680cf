"""The README's commands: `make run` must run dvc's `python -m stages.X` with the project's
interpreter, not whatever python comes first on the user's PATH."""

from __future__ import annotations

import subprocess
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_make_puts_the_venv_first_on_path():
    proc = subprocess.run(
        [
            "make",
            "-s",
            "-C",
            str(REPO),
            "--eval",
            "which-python: ; @command -v python",
            "which-python",
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    assert Path(proc.stdout.strip()) == REPO / ".venv" / "bin" / "python"


def test_every_install_uses_the_constraints_file():
    makefile = (REPO / "Makefile").read_text()
    installs = [line for line in makefile.splitlines() if "pip install" in line]
    assert installs and all(
        "-c constraints.txt" in line for line in installs if "--upgrade pip" not in line
    )
    assert "torch==2.13.0" in (REPO / "constraints.txt").read_text().splitlines()
