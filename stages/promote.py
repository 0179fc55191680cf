"""Move `champion` to the challengers of the evaluation whose reports are checked out (not a
DVC stage: the merge workflow, .github/workflows/promote.yml, runs it when a retrain's pull
request lands on main), or roll one registered model's champion back to a version.

    python -m stages.promote                                   # after the merge
    python -m stages.promote --rollback sideslip-imu-causal 3  # champion back to version 3

The evaluation is found by the digest of its git-tracked reports (pipeline.results.
reports_digest), so the checkout needs no DVC outputs; each registered model's challenger is
the version log_results chose on validation. Exit code 1 when no version of that evaluation
is registered (log_results did not log to this tracking server).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from pipeline import results, tracking
from stages.common import run_stage, setup_logging


def main(argv: list[str] | None = None) -> int:
    log = setup_logging("promote")
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--reports", type=Path, default=Path("reports"))
    parser.add_argument("--rollback", nargs=2, metavar=("MODEL", "VERSION"))
    args = parser.parse_args(argv)
    if args.rollback:
        model, version = args.rollback
        tracking.set_alias(model, tracking.CHAMPION, version)
        log.info("%s@%s -> version %s", model, tracking.CHAMPION, version)
        return 0
    digest = results.reports_digest(args.reports)
    moved = tracking.promote(digest, results.registered_model_names())
    if not moved:
        log.error(
            "no registered version for the reports in %s (digest %s) on %s: did log_results of "
            "that run log to this tracking server?",
            args.reports,
            digest[:12],
            tracking.tracking_uri(),
        )
        return 1
    for model, version in sorted(moved.items()):
        log.info("%s@%s -> version %s", model, tracking.CHAMPION, version)
    return 0


if __name__ == "__main__":
    run_stage(main)
