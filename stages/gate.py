"""The regression gate command (not a DVC stage: it judges a finished `dvc repro`).

    python -m stages.gate --baseline main            # a git revision's reports/metrics.json
    python -m stages.gate --baseline old/metrics.json

Exit code 1 with a readable table when any KPI of any estimator worsens beyond the tolerance
in params.yaml (`gate:`); 0 otherwise. The table is also written to reports/gate.md.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

from pipeline.gate import Tolerance, compare, markdown_table
from pipeline.schema import DataError
from pipeline.settings import from_params
from stages.common import load_params, run_stage, setup_logging

METRICS = Path("reports/metrics.json")
OUT = Path("reports/gate.md")


def load_baseline(ref: str, metrics_path: Path = METRICS) -> dict:
    path = Path(ref)
    if path.is_file():
        return json.loads(path.read_text())
    proc = subprocess.run(
        ["git", "show", f"{ref}:{metrics_path.as_posix()}"], capture_output=True, text=True
    )
    if proc.returncode != 0:
        raise DataError(
            ref,
            None,
            f"neither a file nor a git revision with {metrics_path}: {proc.stderr.strip()}",
        )
    return json.loads(proc.stdout)


def main() -> None:
    log = setup_logging("gate")
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--baseline", required=True, help="a metrics JSON file or a git revision")
    parser.add_argument("--metrics", default=str(METRICS), help="the metrics to judge")
    args = parser.parse_args()
    tolerance = from_params(Tolerance, load_params().get("gate"), "gate")
    current_path = Path(args.metrics)
    if not current_path.exists():
        raise DataError(str(current_path), None, "no metrics to judge: run dvc repro first")
    rows = compare(json.loads(current_path.read_text()), load_baseline(args.baseline), tolerance)
    table = markdown_table(rows)
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(f"# Regression gate against {args.baseline}\n\n{table}\n")
    print(table)
    regressed = [r for r in rows if r.regressed]
    if regressed:
        log.error(
            "%d KPI(s) worse than the baseline beyond tolerance %s", len(regressed), tolerance
        )
        sys.exit(1)
    log.info("no KPI worse than the baseline beyond tolerance %s", tolerance)


if __name__ == "__main__":
    run_stage(main)
