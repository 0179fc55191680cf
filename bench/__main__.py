"""make bench: run every bench/bench_*.py and merge their figures into reports/bench.json.

    python -m bench [--repeats N] [bench_filters ...]
    python -m bench bench_repro --a CLONE_A --b CLONE_B
    python -m bench bench_retrain --a CLONE
    python -m bench --drop-legacy

Each figure in bench.json is one line: {"value", "min", "max", "repeats"} for a timing (the
median of its repeats), {"value"} for a figure recorded once, then "measured_at" (UTC, when its
bench module started), "commit" and "dirty" (the checkout's state when `python -m bench`
started) and "load_1min". A figure from an earlier run that this run did not produce is kept with
its own provenance, so one script can be rerun alone without losing the others, and a reader
sees which figures are older. Figures from before provenance say "commit": "unknown"; a run of
every default module (no names), or --drop-legacy, removes them: none of them can say when it
was measured, and what a module still measures it has just measured again.
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import json
import logging
import time
from pathlib import Path

from bench import measure

OUT = Path("reports/bench.json")
# run only when named: they measure finished clones of the project (bench_repro compares two,
# bench_retrain runs a no-change retrain from one)
EXPLICIT_ONLY = ("bench_repro", "bench_retrain")


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m bench", description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", help="bench modules (default: all but bench_repro)")
    parser.add_argument(
        "--repeats",
        type=int,
        default=None,
        help=f"repeats of every timing figure (default: each module's own, {measure.REPEATS}; "
        "bench_filters 7; bench_pipeline and bench_byod 1, a whole repro each)",
    )
    parser.add_argument(
        "--a", type=Path, help="bench_repro: the first finished clone; bench_retrain: the clone"
    )
    parser.add_argument("--b", type=Path, help="bench_repro: the second finished clone")
    parser.add_argument(
        "--drop-legacy",
        action="store_true",
        help='remove the figures without provenance ("commit": "unknown"): alone, it runs '
        "nothing; a run of every default module (no names) implies it",
    )
    return parser


def default_scripts() -> list[str]:
    """What `python -m bench` runs without names: every bench_*.py but EXPLICIT_ONLY."""
    return sorted(
        p.stem for p in Path(__file__).parent.glob("bench_*.py") if p.stem not in EXPLICIT_ONLY
    )


def _kwargs(run, args: argparse.Namespace) -> dict:
    """The options this module's run() takes."""
    accepted = inspect.signature(run).parameters
    given = {"repeats": args.repeats, "a": args.a, "b": args.b}
    return {k: v for k, v in given.items() if k in accepted and v is not None}


def main(argv: list[str] | None = None) -> None:
    parser = _parser()
    args = parser.parse_args(argv)
    if args.repeats is not None and args.repeats < 1:
        parser.error("--repeats must be >= 1")
    if "bench_repro" in args.names and (args.a is None or args.b is None):
        parser.error("bench_repro needs --a and --b, the two clones to compare")
    if "bench_retrain" in args.names and args.a is None:
        parser.error("bench_retrain needs --a, a finished clone with its results committed")
    logging.basicConfig(level=logging.INFO, format="%(asctime)s bench %(message)s")
    # --drop-legacy alone runs nothing: it only tidies bench.json
    scripts = args.names or ([] if args.drop_legacy else default_scripts())
    # the code measured is the checkout's when the run starts (before bench.json changes)
    commit, dirty = measure.git_state()
    figures = json.loads(OUT.read_text()) if OUT.exists() else {}
    for name in scripts:
        run = importlib.import_module(f"bench.{name}").run
        measured_at, load = measure.utc_now(), measure.load_1min()
        start = time.perf_counter()
        logging.info("running %s (commit %s%s)", name, commit, ", dirty" if dirty else "")
        result = run(**_kwargs(run, args))
        values = {k: (v.value if isinstance(v, measure.Figure) else v) for k, v in result.items()}
        logging.info("%s done in %.1f s: %s", name, time.perf_counter() - start, values)
        new = {k: measure.entry(v, measured_at, commit, dirty, load) for k, v in result.items()}
        figures = measure.merge(figures, new)
        OUT.parent.mkdir(parents=True, exist_ok=True)
        OUT.write_text(measure.dumps(figures))
    if args.drop_legacy or not args.names:
        figures, dropped = measure.drop_legacy(figures)
        if dropped:
            logging.info("dropped %d figures without provenance: %s", len(dropped), dropped)
        OUT.parent.mkdir(parents=True, exist_ok=True)
        OUT.write_text(measure.dumps(figures))


if __name__ == "__main__":
    main()
